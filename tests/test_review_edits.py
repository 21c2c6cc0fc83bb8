"""Review edits (toothseg.review.edits) on synthetic arches with exact labels, and the review folder
store (toothseg.review.store)."""

from __future__ import annotations

import json
import threading
import time
from dataclasses import replace
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

import toothseg.review.store as store
from toothseg.batch import SUMMARY, Row, read_summary, write_summary
from toothseg.io import read_scan, write_ply, write_teeth3ds_json
from toothseg.io.ply import read_face_confidence
from toothseg.review.edits import EditError, apply_edit, changed_faces
from toothseg.review.store import ReviewFolder, ScanNotFound, StaleError
from toothseg.synth import make_arch


@pytest.fixture(scope="module")
def arch():
    """A lower arch (31-37, 41-47) whose neighbouring crowns touch in a crease (contact=1), so a
    merged pair of teeth is one connected region."""
    a = make_arch("lower", n_faces=16000, seed=2, contact=1.0)
    assert a.teeth == (31, 32, 33, 34, 35, 36, 37, 41, 42, 43, 44, 45, 46, 47)
    return a


def _frozen(a: np.ndarray) -> np.ndarray:
    """A read-only copy: an edit that wrote into its input would raise."""
    out = np.array(a)
    out.setflags(write=False)
    return out


def _edit(arch, edit: dict, labels: np.ndarray | None = None, jaw: str = "lower", confidence=None):
    lab = _frozen(arch.labels if labels is None else labels)
    before = lab.copy()
    new, new_jaw = apply_edit(arch.mesh, lab, jaw, edit, confidence)
    assert np.array_equal(lab, before)
    assert new is not lab and new.shape == lab.shape
    return new, new_jaw


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


# --- whole-tooth relabelling: exact maps -------------------------------------------------------

def test_renumber(arch):
    new, jaw = _edit(arch, {"op": "renumber", "tooth": 37, "to": 38})
    assert jaw == "lower"
    assert np.array_equal(new, np.where(arch.labels == 37, 38, arch.labels))
    with pytest.raises(EditError, match="already exists"):
        _edit(arch, {"op": "renumber", "tooth": 36, "to": 37})


def test_swap(arch):
    gt = arch.labels
    new, _ = _edit(arch, {"op": "swap", "a": 36, "b": 37})
    assert np.array_equal(new, np.select([gt == 36, gt == 37], [37, 36], gt))


def test_shift_moves_the_tooth_and_every_distal_one(arch):
    gt = arch.labels
    new, _ = _edit(arch, {"op": "shift", "tooth": 34, "by": 1})
    expect = np.where((gt >= 34) & (gt <= 37), gt + 1, gt)  # 34..37 -> 35..38; 31-33 and 4x unchanged
    assert np.array_equal(new, expect)
    new, _ = _edit(arch, {"op": "shift", "tooth": 44, "by": 1})
    assert np.array_equal(new, np.where((gt >= 44) & (gt <= 47), gt + 1, gt))


def test_shift_down_into_a_gap(arch):
    gt = arch.labels
    gap = np.where(gt == 33, 0, gt)  # 33 missing: 34..37 may move down one
    new, _ = _edit(arch, {"op": "shift", "tooth": 34, "by": -1}, gap)
    assert np.array_equal(new, np.where((gap >= 34) & (gap <= 37), gap - 1, gap))


@pytest.mark.parametrize("tooth, by, msg", [(34, -1, "onto 33"), (36, 2, "beyond"), (31, -1, "beyond"), (34, 0, "0")])
def test_shift_refused(arch, tooth, by, msg):
    with pytest.raises(EditError, match=msg):
        _edit(arch, {"op": "shift", "tooth": tooth, "by": by})


def test_merge(arch):
    gt = arch.labels
    new, _ = _edit(arch, {"op": "merge", "a": 36, "b": 37})
    assert np.array_equal(new, np.where(gt == 37, 36, gt))
    new, _ = _edit(arch, {"op": "merge", "a": 0, "b": 37})  # a = 0: the tooth becomes gingiva
    assert np.array_equal(new, np.where(gt == 37, 0, gt))


def test_jaw(arch):
    gt = arch.labels
    new, jaw = _edit(arch, {"op": "jaw", "to": "upper"})
    assert jaw == "upper"
    q, t = gt // 10, gt % 10
    assert np.array_equal(new, np.where(q == 3, 20 + t, np.where(q == 4, 10 + t, gt)))  # same side: 3x->2x, 4x->1x
    back, jaw = _edit(arch, {"op": "jaw", "to": "lower"}, new, jaw="upper")
    assert jaw == "lower" and np.array_equal(back, gt)
    with pytest.raises(EditError, match="already"):
        _edit(arch, {"op": "jaw", "to": "lower"})


# --- split: the sticky-teeth cut seeded by a stroke ---------------------------------------------

def _contact_stroke(arch, x: int, y: int, n: int = 10) -> np.ndarray:
    """Faces of tooth x within 1 mm of tooth y (where the two meet), n of them spread along it."""
    c, gt = arch.mesh.face_centroids, arch.labels
    fx = np.flatnonzero(gt == x)
    near = fx[cKDTree(c[gt == y]).query(c[fx])[0] < 1.0]
    assert len(near) >= n
    return near[np.linspace(0, len(near) - 1, n).astype(int)]


@pytest.mark.parametrize("x, y", [(36, 37), (37, 36), (31, 41), (34, 33)])
def test_split_two_merged_teeth(arch, x, y):
    """x and y merged into x; split by a stroke along their contact with to = y: each part matches its
    ground-truth tooth (IoU >= 0.9) and the part toward y along the arch gets y."""
    gt = arch.labels
    merged = np.where(gt == y, x, gt)
    sub, _ = arch.mesh.submesh(merged == x)
    assert connected_components(sub.face_adjacency_matrix)[0] == 1  # the cut is not just two components
    new, _ = _edit(arch, {"op": "split", "tooth": x, "stroke": _contact_stroke(arch, x, y).tolist(), "to": y}, merged)
    assert _iou(new == x, gt == x) >= 0.9
    assert _iou(new == y, gt == y) >= 0.9
    assert np.array_equal(new[merged != x], merged[merged != x])  # only the split tooth changes


def test_split_side_face_picks_the_part(arch):
    gt = arch.labels
    merged = np.where(gt == 37, 36, gt)
    side = int(np.flatnonzero(gt == 36)[0])  # a face of the mesial tooth: it gets 'to' = 37
    new, _ = _edit(arch, {"op": "split", "tooth": 36, "stroke": _contact_stroke(arch, 36, 37).tolist(),
                          "to": 37, "side_face": side}, merged)
    assert _iou(new == 37, gt == 36) >= 0.9 and _iou(new == 36, gt == 37) >= 0.9


def test_split_refused(arch):
    gt = arch.labels
    merged = np.where(gt == 37, 36, gt)
    stroke = _contact_stroke(arch, 36, 37).tolist()
    with pytest.raises(EditError, match="does not touch"):
        _edit(arch, {"op": "split", "tooth": 36, "stroke": np.flatnonzero(gt == 0)[:5].tolist(), "to": 37}, merged)
    with pytest.raises(EditError, match="already exists"):
        _edit(arch, {"op": "split", "tooth": 36, "stroke": stroke, "to": 35}, merged)
    with pytest.raises(EditError, match="not on tooth"):
        _edit(arch, {"op": "split", "tooth": 36, "stroke": stroke, "to": 37, "side_face": 0}, merged)


# --- brush: seeded binary cut on a neighbourhood of the stroke -----------------------------------

def _grow(arch, mask: np.ndarray, rings: int) -> np.ndarray:
    """``mask`` grown by ``rings`` vertex rings."""
    vf = arch.mesh.vertex_face_matrix
    for _ in range(rings):
        mask = (vf.T @ ((vf @ mask.astype(float)) > 0).astype(float)) > 0
    return mask


@pytest.mark.parametrize("direction", ["tooth into gingiva", "gingiva into tooth"])
def test_brush_snaps_back_to_the_boundary(arch, direction):
    """A stretch of 46's boundary corrupted by 3 rings (46 grown into the gingiva, or the gingiva
    into 46) within 3 mm of a point; a brush of 5 faces in the middle of it with the right label
    restores >= 90 % of the corrupted faces, and nothing beyond the brush's reach changes."""
    gt, c = arch.labels, arch.mesh.face_centroids
    if direction == "tooth into gingiva":
        strip, wrong, right = _grow(arch, gt == 46, 3) & (gt == 0), 46, 0
    else:
        strip, wrong, right = _grow(arch, gt != 46, 3) & (gt == 46), 0, 46
    centre = c[np.flatnonzero(strip)[strip.sum() // 3]]
    dist = np.linalg.norm(c - centre, axis=1)
    corrupt = strip & (dist < 3.0)
    labels = np.where(corrupt, wrong, gt)
    ci = np.flatnonzero(corrupt)
    stroke = ci[np.argsort(dist[ci])[:5]]
    new, _ = _edit(arch, {"op": "brush", "faces": stroke.tolist(), "to": right}, labels,
                   confidence=np.full(len(gt), 0.99))
    assert corrupt.sum() >= 30
    assert (new[corrupt] == right).mean() >= 0.9
    assert (new[stroke] == right).all()
    reach = cKDTree(c[stroke]).query(c)[0] > 3.0 + 1.0  # radius 3 mm + the ring of held faces
    assert np.array_equal(new[reach], labels[reach])
    assert (new[~corrupt] != gt[~corrupt]).sum() <= 0.1 * corrupt.sum()  # the rest stays where it was


def test_brush_radius_bounds_the_change(arch):
    gt, c = arch.labels, arch.mesh.face_centroids
    stroke = np.flatnonzero(gt == 46)[:3]
    new, _ = _edit(arch, {"op": "brush", "faces": stroke.tolist(), "to": 0, "radius": 1.0})
    moved = changed_faces(gt, new)
    assert set(stroke.tolist()) <= set(moved.tolist())
    assert cKDTree(c[stroke]).query(c[moved])[0].max() <= 1.0


# --- malformed edits ---------------------------------------------------------------------------

@pytest.mark.parametrize("edit, msg", [
    (["renumber"], "JSON object"),
    ({"op": "paint"}, "unknown edit op"),
    ({"tooth": 36, "to": 38}, "unknown edit op"),
    ({"op": "renumber", "tooth": 36}, "needs 'to'"),
    ({"op": "renumber", "tooth": 37, "to": 38, "colour": 1}, "does not take 'colour'"),
    ({"op": "renumber", "tooth": "37", "to": 38}, "integer"),
    ({"op": "renumber", "tooth": 37.0, "to": 38}, "integer"),
    ({"op": "renumber", "tooth": True, "to": 38}, "integer"),
    ({"op": "renumber", "tooth": 37, "to": 18}, "not an FDI number of the lower jaw"),
    ({"op": "renumber", "tooth": 38, "to": 48}, "no tooth 38"),
    ({"op": "renumber", "tooth": 37, "to": 0}, "not an FDI number"),
    ({"op": "swap", "a": 36, "b": 36}, "itself"),
    ({"op": "swap", "a": 16, "b": 36}, "lower jaw"),
    ({"op": "shift", "tooth": 34, "by": 1.0}, "integer"),
    ({"op": "merge", "a": 36, "b": 0}, "not an FDI number"),
    ({"op": "brush", "faces": [0, 1], "to": 19}, "not 0 \\(gingiva\\) or an FDI"),
    ({"op": "brush", "faces": [], "to": 0}, "non-empty list"),
    ({"op": "brush", "faces": 5, "to": 0}, "non-empty list"),
    ({"op": "brush", "faces": [1, True], "to": 0}, "integer face ids"),
    ({"op": "brush", "faces": [1, 2.0], "to": 0}, "integer face ids"),
    ({"op": "brush", "faces": [-1], "to": 0}, "out of range"),
    ({"op": "brush", "faces": [10 ** 9], "to": 0}, "out of range"),
    ({"op": "brush", "faces": [1, 10 ** 30], "to": 0}, "out of range"),
    ({"op": "split", "tooth": 36, "stroke": [1], "to": 38, "side_face": -10 ** 30}, "out of range"),
    ({"op": "renumber", "tooth": 10 ** 30, "to": 38}, "not an FDI number"),
    ({"op": "brush", "faces": [1], "to": 0, "radius": 0}, "radius"),
    ({"op": "brush", "faces": [1], "to": 0, "radius": "3"}, "radius"),
    ({"op": "brush", "faces": [1], "to": 0, "radius": True}, "radius"),
    ({"op": "split", "tooth": 36, "stroke": [1], "to": 37.5}, "integer"),
    ({"op": "split", "tooth": 36, "stroke": [1], "to": 38, "side_face": 10 ** 9}, "out of range"),
    ({"op": "jaw", "to": "middle"}, "'upper' or 'lower'"),
    ({"op": "jaw", "to": 1}, "'upper' or 'lower'"),
])
def test_malformed_edit_refused(arch, edit, msg):
    with pytest.raises(EditError, match=msg) as err:
        _edit(arch, edit)
    assert "\n" not in str(err.value)


def test_bad_arguments_are_value_errors(arch):
    with pytest.raises(ValueError, match="jaw"):
        apply_edit(arch.mesh, arch.labels, "both", {"op": "swap", "a": 36, "b": 37})
    with pytest.raises(ValueError, match="labels"):
        apply_edit(arch.mesh, arch.labels[:-1], "lower", {"op": "swap", "a": 36, "b": 37})


def test_changed_faces():
    assert changed_faces(np.array([0, 11, 11, 12]), np.array([0, 12, 11, 11])).tolist() == [1, 3]
    with pytest.raises(ValueError):
        changed_faces(np.zeros(3), np.zeros(4))


# --- the review folder (store) -----------------------------------------------------------------

def _teeth(labels: np.ndarray) -> list[int]:
    return sorted(int(t) for t in np.unique(labels[labels > 0]))


STEMS = {"a": ("upper", 0.42, True), "b": ("lower", 0.999, False), "c": ("upper", 0.97, True)}


def _write_result(folder: Path, stem: str, jaw: str, conf: float, flag: bool, seed: int) -> np.ndarray:
    """STEM.ply + STEM.json as segment_file writes them (labels, colours, confidence; Teeth3DS and
    the review keys), from a small synthetic arch; returns the labels."""
    a = make_arch(jaw, n_faces=3000, seed=seed)
    face_conf = np.random.default_rng(seed).uniform(0.3, 1.0, a.mesh.n_faces)
    write_ply(folder / f"{stem}.ply", a.mesh, a.labels, face_conf)
    review = {"needs_review": flag, "confidence": conf, "jaw_probability": 0.9,
              "tooth_confidence": {str(t): 0.8 for t in a.teeth}}
    write_teeth3ds_json(folder / f"{stem}.json", a.mesh, a.labels, jaw, stem, review)
    return a.labels


@pytest.fixture
def batch(tmp_path: Path) -> Path:
    """OUT of a batch of three scans (a and c flagged; a with a picture) and its summary."""
    out, inp = tmp_path / "out", tmp_path / "in"
    out.mkdir()
    inp.mkdir()
    rows = {}
    for seed, (stem, (jaw, conf, flag)) in enumerate(STEMS.items()):
        labels = _write_result(out, stem, jaw, conf, flag, seed)
        (inp / f"{stem}.stl").write_bytes(b"solid")
        outputs = (f"{stem}.ply", f"{stem}.json") + ((f"{stem}.png",) if stem == "a" else ())
        rows[str(inp / f"{stem}.stl")] = Row(inp / f"{stem}.stl", "ok", jaw, tuple(_teeth(labels)), conf, flag,
                                             outputs=outputs, input_stamp="1:1", settings="jaw=auto")
    (out / "a.png").write_bytes(b"\x89PNG")
    rows[str(inp / "bad.stl")] = Row(inp / "bad.stl", "error", error="bad.stl: the file is empty")
    write_summary(out / SUMMARY, rows)
    return out


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _fix(scan) -> np.ndarray:
    """A correction: the scan's highest-numbered tooth renumbered one position up."""
    t = max(_teeth(scan.labels))
    return np.where(scan.labels == t, t + 1, scan.labels)


def test_scans_rows_and_order(batch):
    rows = ReviewFolder(batch).scans()
    assert [r["stem"] for r in rows] == ["a", "c", "b"]  # flagged first, then by confidence
    a = rows[0]
    assert a["jaw"] == "upper" and a["n_teeth"] == len(a["teeth"]) == 14 and a["confidence"] == 0.42
    assert a["needs_review"] is True and a["reviewed"] is False and a["thumbnail"] == "a.png"
    assert rows[1]["thumbnail"] is None


def test_load_round_trip_and_nothing_written(batch):
    before = _snapshot(batch)
    scan = ReviewFolder(batch).load("b")
    truth = read_scan(batch / "b.ply")
    assert np.array_equal(scan.labels, truth.face_labels) and scan.mesh.n_faces == truth.mesh.n_faces
    np.testing.assert_allclose(scan.confidence, read_face_confidence(batch / "b.ply"))
    assert (scan.jaw, scan.needs_review, scan.scan_confidence, scan.reviewed) == ("lower", False, 0.999, False)
    assert isinstance(scan.revision, str) and scan.revision == ReviewFolder(batch).load("b").revision
    ReviewFolder(batch).scans()
    assert _snapshot(batch) == before


def test_save_writes_the_documented_files(batch):
    before = _snapshot(batch)
    folder = ReviewFolder(batch)
    scan = folder.load("a")
    fixed = _fix(scan)
    edits = [{"op": "renumber", "tooth": int(max(_teeth(scan.labels))), "to": int(max(_teeth(fixed)))}]
    rev = folder.save("a", fixed, "upper", scan.revision, edits, who="tester")
    after = _snapshot(batch)
    changed = {k for k in after if before.get(k) != after[k]}
    assert changed == {"a.ply", "a.json", "a.auto.ply", "a.auto.json", "a.edits.json", SUMMARY}
    assert after["a.auto.ply"] == before["a.ply"] and after["a.auto.json"] == before["a.json"]

    back = folder.load("a")
    assert rev != scan.revision and back.revision == rev and back.reviewed and back.jaw == "upper"
    assert np.array_equal(back.labels, fixed)
    moved = fixed != scan.labels
    np.testing.assert_allclose(back.confidence[moved], 1.0)
    np.testing.assert_allclose(back.confidence[~moved], scan.confidence[~moved])
    doc = json.loads((batch / "a.json").read_text())
    assert doc["reviewed"] is True and doc["reviewed_by"] == "tester" and doc["needs_review"] is True
    assert doc["face_labels"] == fixed.tolist() and doc["jaw"] == "upper"
    assert doc["tooth_confidence"][str(max(_teeth(fixed)))] == 1.0 and doc["tooth_confidence"]["11"] == 0.8
    log = json.loads((batch / "a.edits.json").read_text())
    assert len(log) == 1 and log[0]["who"] == "tester" and log[0]["edits"] == edits and log[0]["revision"] == rev
    assert log[0]["base_revision"] == scan.revision and datetime.fromisoformat(log[0]["when"]).utcoffset().total_seconds() == 0
    rows = {r.path.stem: r for r in read_summary(batch / SUMMARY).values()}
    assert rows["a"].reviewed and not rows["b"].reviewed and rows["a"].teeth == tuple(_teeth(fixed))
    assert rows["bad"].status == "error"
    assert next(r for r in folder.scans() if r["stem"] == "a")["reviewed"] is True

    # a second save: the originals stay the automatic result, the log grows
    rev2 = folder.save("a", scan.labels, "upper", rev, [{"op": "swap", "a": 11, "b": 21}], who="second")
    final = _snapshot(batch)
    assert final["a.auto.ply"] == before["a.ply"] and final["a.auto.json"] == before["a.json"]
    assert len(json.loads(final["a.edits.json"])) == 2 and rev2 not in (rev, scan.revision)
    assert not [k for k in final if k.endswith(".part")]


def test_stale_save_refused_and_nothing_lost(batch):
    one, two = ReviewFolder(batch), ReviewFolder(batch)
    tab1, tab2 = one.load("c"), two.load("c")
    assert tab1.revision == tab2.revision
    fixed = _fix(tab1)
    one.save("c", fixed, "upper", tab1.revision, [{"op": "shift"}], who="one")
    saved = _snapshot(batch)
    with pytest.raises(StaleError, match="saved by someone else"):
        two.save("c", tab2.labels, "upper", tab2.revision, [], who="two")
    assert _snapshot(batch) == saved
    assert np.array_equal(one.load("c").labels, fixed)


def test_concurrent_saves_from_one_revision(batch, monkeypatch):
    """Eight threads save from the same revision at once: exactly one succeeds (the time between
    the stale check and the writes is stretched, so that an unlocked save would let several in)."""
    folder = ReviewFolder(batch)
    scan = folder.load("b")
    slow_read = store.read_face_confidence
    monkeypatch.setattr(store, "read_face_confidence", lambda p: (time.sleep(0.05), slow_read(p))[1])
    results: list[str] = []

    def save(i: int) -> None:
        try:
            folder.save("b", np.where(scan.labels == 31, 38 - i % 2, scan.labels), "lower", scan.revision, [], f"t{i}")
            results.append("ok")
        except StaleError:
            results.append("stale")

    threads = [threading.Thread(target=save, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(results) == ["ok"] + ["stale"] * 7
    assert len(json.loads((batch / "b.edits.json").read_text())) == 1


def test_failed_save_changes_nothing(batch, monkeypatch):
    folder = ReviewFolder(batch)
    scan = folder.load("a")
    before = _snapshot(batch)

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr("toothseg.review.store.write_teeth3ds_json", broken)
    with pytest.raises(OSError):
        folder.save("a", _fix(scan), "upper", scan.revision, [])
    after = _snapshot(batch)
    assert {k: v for k, v in after.items() if ".auto." not in k} == before  # only the originals' copies
    assert folder.load("a").revision == scan.revision  # so the same save can be retried


@pytest.mark.parametrize("labels, jaw, msg", [
    (lambda s: s.labels[:-1], "upper", "values for"),
    (lambda s: np.where(s.labels == 11, 41, s.labels), "upper", "not of the upper jaw"),
    (lambda s: np.where(s.labels == 11, 19, s.labels), "upper", "FDI numbers"),
    (lambda s: s.labels.astype(float), "upper", "FDI numbers"),
    (lambda s: s.labels, "both", "jaw"),
])
def test_save_refuses_bad_labels(batch, labels, jaw, msg):
    folder = ReviewFolder(batch)
    scan = folder.load("a")
    before = _snapshot(batch)
    with pytest.raises(EditError, match=msg):
        folder.save("a", labels(scan), jaw, scan.revision, [])
    assert _snapshot(batch) == before


@pytest.mark.parametrize("stem", ["nope", "../out/a", "a/../a", "/etc/passwd", "", ".", "a.auto", "summary", "bad",
                                  "outside", None, 3])
def test_unknown_and_traversal_stems(batch, stem):
    outside = batch.parent / "elsewhere"
    outside.mkdir()
    _write_result(outside, "outside", "upper", 0.5, True, 9)
    for ext in (".ply", ".json"):
        (batch / f"outside{ext}").symlink_to(outside / f"outside{ext}")
    rows = read_summary(batch / SUMMARY)
    rows["x"] = Row(Path("x"), "ok", outputs=("outside.ply", "outside.json", "../elsewhere/outside.ply"))
    write_summary(batch / SUMMARY, rows)
    folder = ReviewFolder(batch)
    assert "outside" not in [r["stem"] for r in folder.scans()]
    with pytest.raises(ScanNotFound):
        folder.load(stem)
    with pytest.raises(ScanNotFound):
        folder.save(stem, np.zeros(3, dtype=int), "upper", "r", [])


def test_folder_without_summary(tmp_path):
    labels = _write_result(tmp_path, "one", "lower", 0.6, True, 4)
    folder = ReviewFolder(tmp_path)
    (row,) = folder.scans()
    assert row["stem"] == "one" and row["teeth"] == _teeth(labels) and row["needs_review"] and not row["reviewed"]
    scan = folder.load("one")
    folder.save("one", np.where(labels == 31, 0, labels), "lower", scan.revision, [{"op": "merge", "a": 0, "b": 31}])
    assert not (tmp_path / SUMMARY).exists()
    assert sorted(r["stem"] for r in folder.scans()) == ["one"]  # the .auto copy is not a scan
    assert folder.scans()[0]["reviewed"] and 31 not in folder.scans()[0]["teeth"]


def test_summary_reviewed_column():
    row = Row(Path("/x/a.stl"), "ok", "upper", (11,), 0.5, True, reviewed=True)
    assert row.to_csv()["reviewed"] == "yes" and Row.from_csv(row.to_csv()).reviewed
    old = {k: v for k, v in row.to_csv().items() if k != "reviewed"}  # a summary from before the column
    assert Row.from_csv(old).reviewed is False
    assert replace(row, status="error").to_csv()["reviewed"] == ""
