"use strict";
/* A small WebGL2 viewer for a labelled triangle mesh (toothseg review).

   The mesh is drawn as non-indexed triangles: face f is vertices 3f..3f+2, so the vertex shader
   knows its face from gl_VertexID and reads the face's label and confidence from two textures
   (an edit uploads the labels again, nothing else). Faces are flat-shaded by a headlight from
   screen-space derivatives, coloured by label (toothseg.fdi's palette), the other teeth greyed
   while one is selected, low-confidence faces darkened and hatched. A second pass draws face id + 1 into an
   R32UI buffer: picking a face, or the faces under a brush circle, reads it back. showNumbers() writes each
   tooth's FDI number on it (as toothseg.render does): HTML labels over the canvas at the area-weighted
   centroid of the tooth's faces, moved with the camera, hidden while the tooth faces away. */

const VERTEX_SHADER = `#version 300 es
in vec3 a_pos;
uniform mat4 u_view;
uniform mat4 u_proj;
uniform highp usampler2D u_labels;
uniform highp sampler2D u_conf;
uniform int u_width;
out vec3 v_eye;
flat out uint v_label;
flat out float v_conf;
flat out uint v_id;
void main() {
  int f = gl_VertexID / 3;
  ivec2 t = ivec2(f % u_width, f / u_width);
  v_label = texelFetch(u_labels, t, 0).r;
  v_conf = texelFetch(u_conf, t, 0).r;
  v_id = uint(f + 1);
  vec4 eye = u_view * vec4(a_pos, 1.0);
  v_eye = eye.xyz;
  gl_Position = u_proj * eye;
}`;

const COLOUR_SHADER = `#version 300 es
precision highp float;
in vec3 v_eye;
flat in uint v_label;
flat in float v_conf;
uniform vec3 u_palette[64];
uniform int u_selected;
uniform float u_low;
out vec4 colour;
void main() {
  vec3 n = normalize(cross(dFdx(v_eye), dFdy(v_eye)));
  float shade = 0.3 + 0.7 * max(dot(n, normalize(vec3(-0.35, 0.45, 1.0))), 0.0);
  vec3 c = u_palette[min(v_label, 63u)];
  if (int(v_label) == u_selected) c = mix(c, vec3(1.0), 0.2);
  else if (u_selected >= 0) c = mix(c, vec3(dot(c, vec3(0.3, 0.59, 0.11))), 0.6) * 0.8;  // the others greyed
  if (v_conf < u_low) c *= mod(gl_FragCoord.x + gl_FragCoord.y, 8.0) < 3.0 ? 0.25 : 0.7;
  colour = vec4(c * shade, 1.0);
}`;

const ID_SHADER = `#version 300 es
precision highp float;
flat in uint v_id;
out uint id;
void main() { id = v_id; }`;

const FOV = (30 * Math.PI) / 180;

function compile(gl, vertexSource, fragmentSource) {
  const program = gl.createProgram();
  for (const [type, source] of [[gl.VERTEX_SHADER, vertexSource], [gl.FRAGMENT_SHADER, fragmentSource]]) {
    const shader = gl.createShader(type);
    gl.shaderSource(shader, source);
    gl.compileShader(shader);
    if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(shader));
    gl.attachShader(program, shader);
  }
  gl.bindAttribLocation(program, 0, "a_pos");
  gl.linkProgram(program);
  if (!gl.getProgramParameter(program, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(program));
  return program;
}

class MeshView {
  /* canvas: the WebGL canvas; mesh: {vertices Float32Array (V*3), faces Int32Array (F*3),
     labels Uint8Array (F), confidence Uint8Array (F, x255), palette [[r,g,b]], view 3x3 rows}. */
  constructor(canvas, mesh, lowConfidence = 0.5) {
    const gl = canvas.getContext("webgl2", { antialias: true, preserveDrawingBuffer: true });
    if (!gl) throw new Error("this browser has no WebGL2");
    this.gl = gl;
    this.canvas = canvas;
    this.nFaces = mesh.faces.length / 3;
    this.selected = -1;
    this.low = lowConfidence;
    this.idDirty = true;
    this.pending = false;
    this.numbers = null;  // {layer, teeth} while the FDI numbers are shown

    const { vertices, faces } = mesh;
    const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (let i = 0; i < vertices.length; i++) {
      const k = i % 3;
      if (vertices[i] < lo[k]) lo[k] = vertices[i];
      if (vertices[i] > hi[k]) hi[k] = vertices[i];
    }
    this.centre = lo.map((l, k) => (l + hi[k]) / 2);
    this.radius = Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) / 2 || 1;
    const positions = new Float32Array(faces.length * 3);  // non-indexed, centred
    for (let i = 0; i < faces.length; i++) {
      const v = 3 * faces[i];
      positions[3 * i] = vertices[v] - this.centre[0];
      positions[3 * i + 1] = vertices[v + 1] - this.centre[1];
      positions[3 * i + 2] = vertices[v + 2] - this.centre[2];
    }
    this.positions = positions;
    this.vao = gl.createVertexArray();
    gl.bindVertexArray(this.vao);
    gl.bindBuffer(gl.ARRAY_BUFFER, gl.createBuffer());
    gl.bufferData(gl.ARRAY_BUFFER, positions, gl.STATIC_DRAW);
    gl.enableVertexAttribArray(0);
    gl.vertexAttribPointer(0, 3, gl.FLOAT, false, 0, 0);

    this.width = Math.min(4096, gl.getParameter(gl.MAX_TEXTURE_SIZE));
    this.height = Math.ceil(this.nFaces / this.width) || 1;
    this.labels = mesh.labels;
    this.labelTexture = this._texture(gl.R8UI, gl.RED_INTEGER, mesh.labels);
    this.confTexture = this._texture(gl.R8, gl.RED, mesh.confidence);

    this.colourProgram = compile(gl, VERTEX_SHADER, COLOUR_SHADER);
    this.idProgram = compile(gl, VERTEX_SHADER, ID_SHADER);
    gl.useProgram(this.colourProgram);
    const pal = new Float32Array(64 * 3).fill(0.5);
    mesh.palette.slice(0, 64).forEach((c, i) => pal.set(c.map((x) => x / 255), 3 * i));
    gl.uniform3fv(gl.getUniformLocation(this.colourProgram, "u_palette"), pal);
    gl.uniform1f(gl.getUniformLocation(this.colourProgram, "u_low"), this.low);
    for (const program of [this.colourProgram, this.idProgram]) {
      gl.useProgram(program);
      gl.uniform1i(gl.getUniformLocation(program, "u_labels"), 0);
      gl.uniform1i(gl.getUniformLocation(program, "u_conf"), 1);
      gl.uniform1i(gl.getUniformLocation(program, "u_width"), this.width);
    }
    this.idTarget = null;
    this.home = mesh.view.map((row) => row.slice());
    this.fit = this._fit(positions);
    this.resetView();
    new ResizeObserver(() => this.redraw()).observe(canvas);
  }

  _texture(internalFormat, format, data) {
    const gl = this.gl;
    const texture = gl.createTexture();
    gl.activeTexture(internalFormat === gl.R8UI ? gl.TEXTURE0 : gl.TEXTURE1);
    gl.bindTexture(gl.TEXTURE_2D, texture);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
    gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
    const padded = new Uint8Array(this.width * this.height);
    padded.set(data);
    gl.texImage2D(gl.TEXTURE_2D, 0, internalFormat, this.width, this.height, 0, format, gl.UNSIGNED_BYTE, padded);
    return texture;
  }

  /* Show new labels (Uint8Array, one per face). */
  setLabels(labels) {
    const gl = this.gl;
    const padded = new Uint8Array(this.width * this.height);
    padded.set(labels);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, this.labelTexture);
    gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
    gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, this.width, this.height, gl.RED_INTEGER, gl.UNSIGNED_BYTE, padded);
    this.labels = labels;
    if (this.numbers) this.showNumbers(this.numbers.layer);
    this.redraw(false);
  }

  /* Per tooth (label > 0) of `labels`: the area-weighted centroid of its faces (centred frame) and their
     vector area, turned to the side the home view looks from (the winding of a scan's faces may be either). */
  _teeth(labels) {
    const p = this.positions, sums = new Map();
    for (let f = 0; f < this.nFaces; f++) {
      if (!labels[f]) continue;
      const o = 9 * f;
      const u = [p[o + 3] - p[o], p[o + 4] - p[o + 1], p[o + 5] - p[o + 2]];
      const v = [p[o + 6] - p[o], p[o + 7] - p[o + 1], p[o + 8] - p[o + 2]];
      const n = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
      const a = Math.hypot(n[0], n[1], n[2]) / 2;
      let s = sums.get(labels[f]);
      if (!s) sums.set(labels[f], (s = new Float64Array(7)));
      s[0] += a;
      for (let k = 0; k < 3; k++) {
        s[1 + k] += (a * (p[o + k] + p[o + 3 + k] + p[o + 6 + k])) / 3;
        s[4 + k] += n[k] / 2;
      }
    }
    const home = this.home[2];
    return [...sums].filter(([, s]) => s[0] > 0).sort((x, y) => x[0] - y[0]).map(([label, s]) => {
      const side = s[4] * home[0] + s[5] * home[1] + s[6] * home[2] < 0 ? -1 : 1;
      return { label, at: [s[1] / s[0], s[2] / s[0], s[3] / s[0]], normal: [side * s[4], side * s[5], side * s[6]] };
    });
  }

  /* Write each tooth's FDI number on it, in `layer` (an element over the canvas); null: no numbers. */
  showNumbers(layer) {
    if (this.numbers) this.numbers.layer.replaceChildren();
    this.numbers = layer && this.labels ? { layer, teeth: this._teeth(this.labels) } : null;
    if (!this.numbers) return;
    for (const tooth of this.numbers.teeth) {
      tooth.element = document.createElement("span");
      tooth.element.className = "fdi";
      tooth.element.textContent = tooth.label;
      layer.append(tooth.element);
    }
    this._placeNumbers();
  }

  /* Move the numbers to their teeth in the current camera (a tooth facing away hides its number). */
  _placeNumbers() {
    const { view, proj } = this._matrices(), r = this.rot;
    const w = this.canvas.clientWidth, h = this.canvas.clientHeight;
    for (const { at, normal, element } of this.numbers.teeth) {
      const e = [0, 1, 2].map((i) => view[i] * at[0] + view[4 + i] * at[1] + view[8 + i] * at[2] + view[12 + i]);
      const facing = normal[0] * r[2][0] + normal[1] * r[2][1] + normal[2] * r[2][2] > 0;
      element.hidden = !facing || e[2] >= 0;  // facing away, or behind the camera
      element.style.left = `${((1 + (proj[0] * e[0]) / -e[2]) / 2) * w}px`;
      element.style.top = `${((1 - (proj[5] * e[1]) / -e[2]) / 2) * h}px`;
    }
  }

  setSelected(label) {
    if (label === this.selected) return;
    this.selected = label;
    this.redraw(false);
  }

  /* The mesh's extent in the home view: centre and half sizes on screen, nearest depth. */
  _fit(positions) {
    const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    const step = 3 * Math.max(1, Math.floor(positions.length / 3 / 100000));
    for (let i = 0; i < positions.length; i += step) {
      for (let k = 0; k < 3; k++) {
        const r = this.home[k], d = r[0] * positions[i] + r[1] * positions[i + 1] + r[2] * positions[i + 2];
        if (d < lo[k]) lo[k] = d;
        if (d > hi[k]) hi[k] = d;
      }
    }
    return { mid: [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2], half: [(hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2], front: hi[2] };
  }

  /* --- camera: a rotation (rows: screen right, up, toward the viewer), a target, a distance --- */
  resetView() {
    this.rot = this.home.map((row) => row.slice());
    const { mid, half, front } = this.fit, t = Math.tan(FOV / 2);
    const aspect = this.canvas.clientWidth / Math.max(1, this.canvas.clientHeight) || 1;
    this.target = [0, 1, 2].map((j) => mid[0] * this.rot[0][j] + mid[1] * this.rot[1][j]);
    this.dist = front + 1.08 * Math.max(half[1] / t, half[0] / (t * aspect));
    this.redraw();
  }

  rotate(dx, dy) {
    const a = dx * 0.008, b = dy * 0.008;
    const [ca, sa, cb, sb] = [Math.cos(a), Math.sin(a), Math.cos(b), Math.sin(b)];
    const turn = [[ca, 0, sa], [sa * sb, cb, -ca * sb], [-sa * cb, sb, ca * cb]];  // about screen x by b after y by a
    this.rot = turn.map((t) => [0, 1, 2].map((j) => t[0] * this.rot[0][j] + t[1] * this.rot[1][j] + t[2] * this.rot[2][j]));
    this.redraw();
  }

  pan(dx, dy) {
    const perPixel = (2 * this.dist * Math.tan(FOV / 2)) / this.canvas.clientHeight;
    for (let j = 0; j < 3; j++) this.target[j] -= (dx * this.rot[0][j] - dy * this.rot[1][j]) * perPixel;
    this.redraw();
  }

  zoom(factor) {
    this.dist = Math.min(Math.max(this.dist * factor, this.radius * 0.05), this.radius * 20);
    this.redraw();
  }

  _matrices() {
    const r = this.rot, t = this.target;
    const view = new Float32Array(16);
    for (let i = 0; i < 3; i++) {
      for (let j = 0; j < 3; j++) view[4 * j + i] = r[i][j];
      view[12 + i] = -(r[i][0] * t[0] + r[i][1] * t[1] + r[i][2] * t[2]);
    }
    view[14] -= this.dist;
    view[15] = 1;
    const near = Math.max(this.dist - 2 * this.radius, this.dist * 0.02), far = this.dist + 2 * this.radius;
    const f = 1 / Math.tan(FOV / 2), aspect = this.canvas.width / this.canvas.height;
    const proj = new Float32Array(16);
    proj[0] = f / aspect;
    proj[5] = f;
    proj[10] = (far + near) / (near - far);
    proj[11] = -1;
    proj[14] = (2 * far * near) / (near - far);
    return { view, proj };
  }

  /* Draw in the next animation frame (camera = true: the ID buffer is stale too). */
  redraw(camera = true) {
    this.idDirty = this.idDirty || camera;
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => {
      this.pending = false;
      this.draw();
    });
  }

  _resize() {
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(this.canvas.clientWidth * dpr)), h = Math.max(1, Math.round(this.canvas.clientHeight * dpr));
    if (this.canvas.width !== w || this.canvas.height !== h) {
      this.canvas.width = w;
      this.canvas.height = h;
      this.idDirty = true;
    }
  }

  _pass(program) {
    const gl = this.gl;
    const { view, proj } = this._matrices();
    gl.useProgram(program);
    gl.uniformMatrix4fv(gl.getUniformLocation(program, "u_view"), false, view);
    gl.uniformMatrix4fv(gl.getUniformLocation(program, "u_proj"), false, proj);
    if (program === this.colourProgram) gl.uniform1i(gl.getUniformLocation(program, "u_selected"), this.selected);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, this.labelTexture);
    gl.activeTexture(gl.TEXTURE1);
    gl.bindTexture(gl.TEXTURE_2D, this.confTexture);
    gl.bindVertexArray(this.vao);
    gl.viewport(0, 0, this.canvas.width, this.canvas.height);
    gl.enable(gl.DEPTH_TEST);
    gl.drawArrays(gl.TRIANGLES, 0, 3 * this.nFaces);
  }

  draw() {
    const gl = this.gl;
    this._resize();
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.clearColor(0.96, 0.96, 0.97, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    this._pass(this.colourProgram);
    if (this.numbers) this._placeNumbers();
  }

  /* The ID buffer of the current camera, drawn again only when the camera or the canvas changed. */
  _ids() {
    const gl = this.gl;
    this._resize();
    const { width, height } = this.canvas;
    if (!this.idTarget || this.idTarget.width !== width || this.idTarget.height !== height) {
      if (this.idTarget) {
        gl.deleteFramebuffer(this.idTarget.fb);
        gl.deleteTexture(this.idTarget.colour);
        gl.deleteRenderbuffer(this.idTarget.depth);
      }
      const fb = gl.createFramebuffer(), colour = gl.createTexture(), depth = gl.createRenderbuffer();
      gl.activeTexture(gl.TEXTURE2);
      gl.bindTexture(gl.TEXTURE_2D, colour);
      gl.texStorage2D(gl.TEXTURE_2D, 1, gl.R32UI, width, height);
      gl.bindRenderbuffer(gl.RENDERBUFFER, depth);
      gl.renderbufferStorage(gl.RENDERBUFFER, gl.DEPTH_COMPONENT24, width, height);
      gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
      gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, colour, 0);
      gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.DEPTH_ATTACHMENT, gl.RENDERBUFFER, depth);
      this.idTarget = { fb, colour, depth, width, height };
      this.idDirty = true;
    }
    gl.bindFramebuffer(gl.FRAMEBUFFER, this.idTarget.fb);
    if (this.idDirty) {
      gl.clearBufferuiv(gl.COLOR, 0, new Uint32Array(4));
      gl.clear(gl.DEPTH_BUFFER_BIT);
      this._pass(this.idProgram);
      this.idDirty = false;
    }
    return this.idTarget;
  }

  /* Face ids (Int32Array) seen in the CSS-pixel rectangle (x, y, w, h), one per pixel, -1 for none; row 0 at the bottom. */
  _read(x, y, w, h) {
    const gl = this.gl;
    const target = this._ids();
    const s = this.canvas.width / this.canvas.clientWidth;
    const x0 = Math.max(0, Math.floor(x * s)), y1 = Math.min(target.height, Math.ceil(target.height - y * s));
    const x1 = Math.min(target.width, Math.ceil((x + w) * s)), y0 = Math.max(0, Math.floor(target.height - (y + h) * s));
    if (x1 <= x0 || y1 <= y0) return { ids: new Int32Array(0), w: 0, h: 0, x0, y0, s };
    const rgba = new Uint32Array((x1 - x0) * (y1 - y0) * 4);
    gl.readPixels(x0, y0, x1 - x0, y1 - y0, gl.RGBA_INTEGER, gl.UNSIGNED_INT, rgba);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    const ids = new Int32Array(rgba.length / 4);
    for (let i = 0; i < ids.length; i++) ids[i] = rgba[4 * i] - 1;
    return { ids, w: x1 - x0, h: y1 - y0, x0, y0, s };
  }

  /* The face under the CSS pixel (x, y), or -1. */
  faceAt(x, y) {
    const { ids } = this._read(x, y, 1, 1);
    return ids.length ? ids[0] : -1;
  }

  /* The visible faces within radius r (CSS pixels) of (x, y), each once. */
  facesInCircle(x, y, r) {
    const { ids, w, h, x0, y0, s } = this._read(x - r, y - r, 2 * r + 1, 2 * r + 1);
    const cx = x * s, cy = this.idTarget.height - y * s, rr = (r * s) ** 2;
    const found = new Set();
    for (let j = 0; j < h; j++) {
      for (let i = 0; i < w; i++) {
        const id = ids[j * w + i];
        if (id >= 0 && (x0 + i + 0.5 - cx) ** 2 + (y0 + j + 0.5 - cy) ** 2 <= rr) found.add(id);
      }
    }
    return Int32Array.from(found);
  }

  /* CSS-pixel centre (median) of the visible faces whose label is in `labels` (Uint8Array per face), or null. */
  locate(labels, label) {
    const { ids, w, h, s } = this._read(0, 0, this.canvas.clientWidth, this.canvas.clientHeight);
    const xs = [], ys = [];
    for (let j = 0; j < h; j++) {
      for (let i = 0; i < w; i++) {
        const id = ids[j * w + i];
        if (id >= 0 && labels[id] === label) {
          xs.push(i);
          ys.push(j);
        }
      }
    }
    if (!xs.length) return null;
    const median = (a) => a.sort((p, q) => p - q)[a.length >> 1];
    return [(median(xs) + 0.5) / s, (this.idTarget.height - median(ys) - 0.5) / s];
  }
}

window.MeshView = MeshView;
