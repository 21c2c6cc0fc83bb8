"use strict";
/* The scan page of toothseg review: loads the scan, drives the MeshView (viewer.js), sends each
   edit to the server (which applies it to the labels the page holds and answers the faces that
   changed), keeps the undo and redo stacks of those changes, and saves.

   window.review is a small hook for scripts and tests: ready, state, edit(e), save(who), undo(),
   redo(), select(label), locate(label), labelsBase64(), numbers(show). */
(() => {
  const $ = (id) => document.getElementById(id);
  const api = document.body.dataset.api;
  const state = {
    ready: false, labels: null, confidence: null, jaw: null, revision: null, names: {}, selected: -1, mode: "view",
    undo: [], redo: [], log: [], savedTop: null, busy: false, timings: {},
  };
  let view = null;

  function bytes(b64) {
    const text = atob(b64);
    const out = new Uint8Array(text.length);
    for (let i = 0; i < text.length; i++) out[i] = text.charCodeAt(i);
    return out;
  }

  function base64(u8) {
    let text = "";
    for (let i = 0; i < u8.length; i += 0x8000) text += String.fromCharCode.apply(null, u8.subarray(i, i + 0x8000));
    return btoa(text);
  }

  function status(message, kind = "") {
    const s = $("status");
    s.textContent = message;
    s.className = kind;
  }

  async function post(url, body) {
    const r = await fetch(url, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
    const answer = await r.json().catch(() => ({ error: `${r.status} ${r.statusText}` }));
    if (!r.ok) {
      const e = new Error(answer.error || `${r.status} ${r.statusText}`);
      e.status = r.status;
      throw e;
    }
    return answer;
  }

  const dirty = () => (state.undo.length ? state.undo[state.undo.length - 1] : null) !== state.savedTop;

  function refresh() {
    const present = new Set(state.labels);
    if (state.selected > 0 && !present.has(state.selected)) state.selected = -1;
    const teeth = [...present].filter((l) => l > 0).sort((a, b) => a - b);
    $("info").textContent = `${state.jaw} jaw, ${teeth.length} teeth: ${teeth.join(" ")}`;
    $("jaw-select").value = state.jaw;
    $("tooth-name").textContent = state.selected > 0 ? state.names[state.selected] : "no tooth selected: click one";
    for (const el of document.querySelectorAll("#tooth input, #tooth button")) el.disabled = state.selected <= 0;
    $("undo").disabled = !state.undo.length || state.busy;
    $("redo").disabled = !state.redo.length || state.busy;
    $("save").disabled = state.busy || !dirty();
    $("dirty").textContent = dirty() ? `unsaved changes (${state.undo.length} edits on the stack)` : "saved";
    view.setSelected(state.selected);
  }

  function select(label) {
    state.selected = label > 0 ? label : -1;
    if (state.selected > 0) {
      for (const id of ["renumber-to", "swap-with", "merge-with", "split-to"]) $(id).value = "";
      $("renumber-to").value = state.selected;
    }
    refresh();
  }

  /* Put one change's labels ("before" or "after") into the page. */
  function put(change, side) {
    const values = change[side];
    for (let i = 0; i < change.faces.length; i++) state.labels[change.faces[i]] = values[i];
    state.jaw = side === "after" ? change.jawAfter : change.jawBefore;
    view.setLabels(state.labels);
  }

  /* The label that most of the faces of tooth `label` got from a change (the selection follows a renumbered tooth). */
  function follow(change, label) {
    const count = new Map();
    for (let i = 0; i < change.faces.length; i++) {
      if (change.before[i] === label) count.set(change.after[i], (count.get(change.after[i]) || 0) + 1);
    }
    return [...count.entries()].sort((a, b) => b[1] - a[1])[0]?.[0] ?? label;
  }

  function describe(e) {
    const as = (label) => (label === 0 ? "gingiva" : label);
    const text = {
      renumber: () => `renumber ${e.tooth} \u2192 ${e.to}`, swap: () => `swap ${e.a} \u2194 ${e.b}`,
      shift: () => `shift ${e.tooth} and the teeth behind it by ${e.by > 0 ? "+" : ""}${e.by}`,
      merge: () => (e.a === 0 ? `make ${e.b} gingiva` : `merge ${e.b} into ${e.a}`), split: () => `split ${e.tooth} (new part: ${e.to})`,
      brush: () => `brush ${e.faces.length} faces as ${as(e.to)}`, jaw: () => `jaw \u2192 ${e.to}`,
    }[e.op];
    return text ? text() : JSON.stringify(e);
  }

  async function edit(e) {
    if (state.busy) throw new Error("busy: the previous edit has not been answered yet");
    state.busy = true;
    refresh();
    status(`${describe(e)}…`);
    const t0 = performance.now();
    try {
      const r = await post(`${api}/edit`, { labels: base64(state.labels), jaw: state.jaw, edit: e });
      const faces = new Int32Array(bytes(r.faces).buffer);
      const change = { edit: e, faces, before: faces.length ? Uint8Array.from(faces, (f) => state.labels[f]) : new Uint8Array(0),
                       after: bytes(r.labels), jawBefore: state.jaw, jawAfter: r.jaw };
      const seconds = ((performance.now() - t0) / 1000).toFixed(2);
      state.timings.lastEdit = { server: r.seconds, total: Number(seconds) };
      if (!faces.length && r.jaw === state.jaw) {
        status(`${describe(e)}: nothing changed`);
        return change;
      }
      put(change, "after");
      state.undo.push(change);
      state.redo = [];
      state.log.push(e);
      if (["renumber", "swap", "shift", "jaw"].includes(e.op)) state.selected = follow(change, state.selected);
      status(`${describe(e)}: ${faces.length} faces changed (${seconds} s)`);
      return change;
    } catch (err) {
      status(`${describe(e)}: ${err.message}`, "error");
      throw err;
    } finally {
      state.busy = false;
      refresh();
    }
  }

  function undo() {
    if (state.busy || !state.undo.length) return;
    const change = state.undo.pop();
    put(change, "before");
    state.redo.push(change);
    state.log.push({ op: "undo", of: change.edit });
    status(`undone: ${describe(change.edit)}`);
    refresh();
  }

  function redo() {
    if (state.busy || !state.redo.length) return;
    const change = state.redo.pop();
    put(change, "after");
    state.undo.push(change);
    state.log.push(change.edit);
    status(`redone: ${describe(change.edit)}`);
    refresh();
  }

  async function save(who = $("who").value) {
    if (state.busy) throw new Error("busy");
    state.busy = true;
    refresh();
    localStorage.setItem("toothseg-review-who", who);
    try {
      const r = await post(`${api}/save`, { labels: base64(state.labels), jaw: state.jaw, revision: state.revision,
                                             edits: state.log, who });
      state.revision = r.revision;
      state.savedTop = state.undo.length ? state.undo[state.undo.length - 1] : null;
      state.log = [];
      $("stale").hidden = true;
      status("saved");
      return r.revision;
    } catch (err) {
      if (err.status === 409) {
        $("stale").textContent = `Not saved: ${err.message} Your edits are still here; reload the page to see the saved version (and redo them).`;
        $("stale").hidden = false;
      }
      status(`save: ${err.message}`, "error");
      throw err;
    } finally {
      state.busy = false;
      refresh();
    }
  }

  const fdi = (id) => Number($(id).value);
  const attempt = (e) => edit(e).catch(() => {});  // the error is in the status line

  /* --- mouse: view mode drags rotate (right or shift: pan), a click selects; brush and split modes paint with the left button --- */
  function pointer() {
    const canvas = $("gl"), overlay = $("overlay"), cursor = $("cursor");
    const ctx = overlay.getContext("2d");
    let drag = null;
    const at = (ev) => { const r = canvas.getBoundingClientRect(); return [ev.clientX - r.left, ev.clientY - r.top]; };
    const radius = () => (state.mode === "brush" ? Number($("brush-radius").value) : 3);

    canvas.addEventListener("contextmenu", (ev) => ev.preventDefault());
    canvas.addEventListener("mousedown", (ev) => {
      const [x, y] = at(ev);
      const paint = ev.button === 0 && !ev.shiftKey && state.mode !== "view";
      drag = { x, y, x0: x, y0: y, button: ev.button, shift: ev.shiftKey, moved: false, paint, faces: new Set() };
      if (paint) {
        overlay.width = overlay.clientWidth;
        overlay.height = overlay.clientHeight;
        stroke(x, y, x, y);
      }
    });
    function stroke(xa, ya, xb, yb) {
      const r = radius(), steps = Math.max(1, Math.ceil(Math.hypot(xb - xa, yb - ya) / Math.max(1, r / 2)));
      for (let k = 1; k <= steps; k++) {
        const x = xa + ((xb - xa) * k) / steps, y = ya + ((yb - ya) * k) / steps;
        for (const f of view.facesInCircle(x, y, r)) drag.faces.add(f);
      }
      ctx.strokeStyle = state.mode === "brush" ? "rgba(20, 20, 20, 0.35)" : "rgba(200, 0, 0, 0.8)";
      ctx.lineWidth = 2 * r;
      ctx.lineCap = "round";
      ctx.beginPath();
      ctx.moveTo(xa, ya);
      ctx.lineTo(xb, yb);
      ctx.stroke();
    }
    window.addEventListener("mousemove", (ev) => {
      const [x, y] = at(ev);
      cursor.hidden = state.mode === "view";
      const r = radius();
      Object.assign(cursor.style, { left: `${x - r}px`, top: `${y - r}px`, width: `${2 * r}px`, height: `${2 * r}px` });
      if (!drag) {
        if (ev.target === canvas && !state.busy) {
          const f = view.faceAt(x, y);
          $("hover").textContent = f >= 0 ? `${state.names[state.labels[f]]}, confidence ${(state.confidence[f] / 255).toFixed(2)}` : "";
        }
        return;
      }
      if (Math.hypot(x - drag.x0, y - drag.y0) > 3) drag.moved = true;
      if (drag.paint) stroke(drag.x, drag.y, x, y);
      else if (drag.button === 2 || drag.button === 1 || drag.shift) view.pan(x - drag.x, y - drag.y);
      else view.rotate(x - drag.x, y - drag.y);
      drag.x = x;
      drag.y = y;
    });
    window.addEventListener("mouseup", (ev) => {
      if (!drag) return;
      const d = drag;
      drag = null;
      if (d.paint) {
        ctx.clearRect(0, 0, overlay.width, overlay.height);
        const faces = [...d.faces];
        if (!faces.length) return;
        if (state.mode === "brush") attempt({ op: "brush", faces, to: fdi("brush-to") });
        else splitBy(faces);
      } else if (!d.moved && d.button === 0) {
        const f = view.faceAt(d.x0, d.y0);
        select(f >= 0 ? state.labels[f] : -1);
      }
    });
    canvas.addEventListener("wheel", (ev) => {
      ev.preventDefault();
      view.zoom(Math.exp(ev.deltaY * 0.001));
    }, { passive: false });
  }

  /* Split the selected tooth (else the tooth most of the stroke is on) along the stroke's faces. */
  function splitBy(faces) {
    let tooth = state.selected;
    if (tooth <= 0) {
      const count = new Map();
      for (const f of faces) if (state.labels[f] > 0) count.set(state.labels[f], (count.get(state.labels[f]) || 0) + 1);
      tooth = [...count.entries()].sort((a, b) => b[1] - a[1])[0]?.[0] ?? -1;
    }
    if (tooth <= 0) return status("split: draw the stroke across a tooth", "error");
    if (!fdi("split-to")) return status("split: give the new tooth's number first", "error");
    attempt({ op: "split", tooth, stroke: faces.filter((f) => state.labels[f] === tooth), to: fdi("split-to") });
  }

  function setMode(mode) {
    state.mode = mode;
    for (const b of document.querySelectorAll("[data-mode]")) b.classList.toggle("on", b.dataset.mode === mode);
    $("cursor").hidden = mode === "view";
    document.body.dataset.mode = mode;
  }

  /* Each tooth's FDI number drawn on it, or not (the "FDI numbers" button, N). */
  function numbers(show) {
    view.showNumbers(show ? $("numbers") : null);
    $("show-numbers").classList.toggle("on", show);
    $("show-numbers").setAttribute("aria-pressed", String(show));
  }

  function controls() {
    for (const b of document.querySelectorAll("[data-mode]")) b.addEventListener("click", () => setMode(b.dataset.mode));
    $("renumber").addEventListener("click", () => attempt({ op: "renumber", tooth: state.selected, to: fdi("renumber-to") }));
    $("swap").addEventListener("click", () => attempt({ op: "swap", a: state.selected, b: fdi("swap-with") }));
    $("merge").addEventListener("click", () => attempt({ op: "merge", a: state.selected, b: fdi("merge-with") }));
    $("to-gingiva").addEventListener("click", () => attempt({ op: "merge", a: 0, b: state.selected }));
    $("shift-down").addEventListener("click", () => attempt({ op: "shift", tooth: state.selected, by: -1 }));
    $("shift-up").addEventListener("click", () => attempt({ op: "shift", tooth: state.selected, by: 1 }));
    $("split-mode").addEventListener("click", () => setMode("split"));
    $("brush-selected").addEventListener("click", () => { if (state.selected > 0) $("brush-to").value = state.selected; });
    $("brush-gingiva").addEventListener("click", () => { $("brush-to").value = 0; });
    $("jaw-select").addEventListener("change", () => attempt({ op: "jaw", to: $("jaw-select").value }).finally(refresh));
    $("undo").addEventListener("click", undo);
    $("redo").addEventListener("click", redo);
    $("save").addEventListener("click", () => save().catch(() => {}));
    $("reset-view").addEventListener("click", () => view.resetView());
    $("show-numbers").addEventListener("click", () => numbers(!view.numbers));
    $("who").value = localStorage.getItem("toothseg-review-who") || "";
    window.addEventListener("keydown", (ev) => {
      const typing = ["INPUT", "SELECT", "TEXTAREA"].includes(document.activeElement?.tagName);
      const key = ev.key.toLowerCase();
      if (typing && key !== "s") return;  // a field's own keys (its Ctrl-Z too); Ctrl-S still saves
      if ((ev.ctrlKey || ev.metaKey) && key === "z") {
        ev.preventDefault();
        (ev.shiftKey ? redo : undo)();
      } else if ((ev.ctrlKey || ev.metaKey) && key === "y") {
        ev.preventDefault();
        redo();
      } else if ((ev.ctrlKey || ev.metaKey) && key === "s") {
        ev.preventDefault();
        save().catch(() => {});
      } else if (!typing && !ev.ctrlKey && !ev.metaKey && !ev.altKey) {
        const modes = { v: "view", b: "brush", s: "split" };
        if (modes[key]) setMode(modes[key]);
        else if (key === "f") view.resetView();
        else if (key === "n") numbers(!view.numbers);
        else if (key === "escape") select(-1);
      }
    });
    window.addEventListener("beforeunload", (ev) => { if (dirty()) ev.preventDefault(); });
  }

  async function load() {
    const t0 = performance.now();
    status("loading…");
    const r = await fetch(api);
    const data = await r.json();
    if (!r.ok) throw new Error(data.error || r.statusText);
    const t1 = performance.now();
    const mesh = {
      vertices: new Float32Array(bytes(data.vertices).buffer), faces: new Int32Array(bytes(data.faces).buffer),
      labels: bytes(data.labels), confidence: bytes(data.confidence), palette: data.palette, view: data.view,
    };
    Object.assign(state, { labels: mesh.labels, confidence: mesh.confidence, jaw: data.jaw, revision: data.revision,
                           names: data.names });
    view = new MeshView($("gl"), mesh);
    controls();
    pointer();
    setMode("view");
    numbers(true);
    refresh();
    await new Promise((done) => requestAnimationFrame(() => requestAnimationFrame(done)));
    const t2 = performance.now();
    state.timings.load = { fetch: (t1 - t0) / 1000, build: (t2 - t1) / 1000, total: (t2 - t0) / 1000 };
    const confidence = data.scan_confidence == null ? "" : `, numbering confidence ${Number(data.scan_confidence).toFixed(3)}`;
    status(`${data.n_faces.toLocaleString("en")} faces loaded in ${state.timings.load.total.toFixed(1)} s${confidence}` +
           (data.needs_review ? " (flagged for review)" : ""));
    state.ready = true;
  }

  window.review = {
    get ready() { return state.ready; },
    state, edit, save, undo, redo, select, numbers,
    get view() { return view; },
    locate: (label) => view.locate(state.labels, label),
    labelsBase64: () => base64(state.labels),
  };
  load().catch((err) => status(`could not load the scan: ${err.message}`, "error"));
})();
