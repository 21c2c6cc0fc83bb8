"""Broken inputs, made here in tmp_path: each gets a documented repair or one error line and a
non-zero exit from ``toothseg segment`` — never a traceback, a changed input or a partial output.
Valid but unusual input too: reversed or mixed face winding (repaired: same labels as the
original), two jaws in one file, a point cloud (errors). A 2M-face scan is not an error: it is
segmented at full resolution (the slowest test here).
"""

from __future__ import annotations

import hashlib
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from toothseg.batch import BOLTON_CSV, TEETH_CSV
from toothseg.errors import DEBUG_HINT, InputError
from toothseg.io import read_scan, write_mesh, write_ply
from toothseg.mesh import Mesh
from toothseg.metrics import face_accuracy
from toothseg.simplify import subdivide
from toothseg.synth import make_arch
from toothseg.orient import canonical_frame
from toothseg.validate import MIN_FACES, CheckedScan, check_scan, holds_two_jaws, outward_score

ARCH = make_arch("upper", n_faces=8000, seed=1).mesh
LOWER = make_arch("lower", n_faces=8000, seed=1).mesh


def _with(vertices: np.ndarray, *extra_faces: np.ndarray, mesh: Mesh = ARCH) -> Mesh:
    """``mesh`` with vertices and faces appended (faces index the combined vertex array)."""
    return Mesh(np.concatenate([mesh.vertices, vertices.reshape(-1, 3)]), np.concatenate([mesh.faces, *extra_faces]))


def _reversed(mesh: Mesh) -> Mesh:
    """Every face's winding reversed (normals inward, as some exporters write)."""
    return Mesh(mesh.vertices, mesh.faces[:, ::-1])


def _against(mesh: Mesh) -> np.ndarray:
    """(F,) a patch of faces: those within 4 mm of the first face."""
    return np.linalg.norm(mesh.face_centroids - mesh.face_centroids[0], axis=1) < 4.0


def _mixed(mesh: Mesh) -> Mesh:
    """The faces of :func:`_against` wound against the rest."""
    return Mesh(mesh.vertices, np.where(_against(mesh)[:, None], mesh.faces[:, ::-1], mesh.faces))


def _bite(upper: Mesh, lower: Mesh, gap: float = 0.5) -> Mesh:
    """A bite scan of two canonical-frame arches: the lower turned over above the upper, occlusal
    sides facing, crown tips ``gap`` mm apart."""
    turned = lower.vertices * [-1.0, 1.0, -1.0]
    turned[:, 2] += upper.vertices[:, 2].max() - turned[:, 2].min() + gap
    return Mesh(np.concatenate([upper.vertices, turned]),
                np.concatenate([upper.faces, lower.faces + upper.n_vertices]))


def _ply_bytes(mesh: Mesh, tmp: Path) -> bytes:
    write_ply(tmp, mesh)
    return tmp.read_bytes()


def _raw_ply(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """An ASCII PLY written by hand (write_ply would reject nothing, but Mesh rejects bad indices)."""
    head = (f"ply\nformat ascii 1.0\nelement vertex {len(vertices)}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    rows = [" ".join(map(str, v)) for v in vertices] + ["3 " + " ".join(map(str, f)) for f in faces]
    return (head + "\n".join(rows) + "\n").encode()


def _point_cloud_ply(vertices: np.ndarray) -> bytes:
    """A binary PLY with a vertex element only."""
    import io

    from plyfile import PlyData, PlyElement

    v = np.empty(len(vertices), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    v["x"], v["y"], v["z"] = vertices.T
    out = io.BytesIO()
    PlyData([PlyElement.describe(v, "vertex")]).write(out)
    return out.getvalue()


def _corpus(root: Path) -> tuple[dict[str, Path], dict[str, Path]]:
    """(error cases, repair cases): name → file. Every stem differs: two inputs of one stem would
    write the same outputs, and the second is refused for that (tests/test_batch.py)."""
    rng = np.random.default_rng(0)
    tmp = root / "scratch.ply"
    good_ply = _ply_bytes(ARCH, tmp)
    tm = ARCH.to_trimesh()
    stl = tm.export(file_type="stl")
    sphere = trimesh.creation.icosphere(4, radius=20.0)
    cube_fine = trimesh.creation.box((30, 30, 30)).subdivide().subdivide().subdivide().subdivide()
    v_nan = ARCH.vertices.copy()
    v_nan[[5, 500]] = np.nan
    v_inf = ARCH.vertices.copy()
    v_inf[7, 2] = np.inf
    flat = np.zeros((MIN_FACES + 10, 3), dtype=np.int64)
    flat[:, 1], flat[:, 2] = 1, 2  # every face is the same line segment (three collinear points)
    files = {
        "empty.ply": b"",
        "truncated_ply.ply": good_ply[: len(good_ply) // 2],
        "truncated_stl.stl": stl[: len(stl) // 3 + 7],
        "garbage_ply.ply": rng.bytes(4000),
        "garbage_stl.stl": rng.bytes(4000),
        "garbage_obj.obj": rng.bytes(4000),
        "garbage_off.off": b"OFF\n" + rng.bytes(4000),
        "ply_named.stl": good_ply,
        "scan.xyz": good_ply,
        "nan.ply": _ply_bytes(Mesh(v_nan, ARCH.faces), tmp),
        "inf.ply": _raw_ply(v_inf, ARCH.faces[:2000]),
        "bad_index.ply": _raw_ply(ARCH.vertices[:100], np.array([[0, 1, 2], [3, 4, 250]])),
        "all_zero_area.ply": _raw_ply(np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2.0]]), flat),
        "metres.ply": _ply_bytes(Mesh(ARCH.vertices / 1000.0, ARCH.faces), tmp),
        "cube.stl": trimesh.creation.box((30, 30, 30)).export(file_type="stl"),
        "cube_fine.ply": _ply_bytes(Mesh(cube_fine.vertices, cube_fine.faces), tmp),
        "sphere.ply": _ply_bytes(Mesh(sphere.vertices, sphere.faces), tmp),
        "bite.ply": _ply_bytes(_bite(ARCH, LOWER), tmp),
        "point_cloud.ply": _point_cloud_ply(ARCH.vertices),
    }
    n, f = ARCH.n_vertices, ARCH.faces
    f_zero = f.copy()
    f_zero[:40, 2] = f_zero[:40, 1]  # 40 faces with a repeated corner
    fin = ARCH.edges_unique[::97]  # a third face on some edges: non-manifold fins
    fin_tip = ARCH.vertices[fin].mean(axis=1) + [0.0, 0.0, 2.0]
    debris = [trimesh.creation.icosphere(1, radius=0.6) for _ in range(3)]
    debris_v = np.concatenate([d.vertices + [60.0 + 5 * i, 0.0, 0.0] for i, d in enumerate(debris)])
    debris_f = np.concatenate([d.faces + n + i * len(d.vertices) for i, d in enumerate(debris)])
    repairs = {
        "zero_area.ply": _ply_bytes(Mesh(ARCH.vertices, f_zero), tmp),
        "duplicate.ply": _ply_bytes(Mesh(ARCH.vertices, np.concatenate([f, f[:60], f[100:130, ::-1]])), tmp),
        "nonmanifold.ply": _ply_bytes(_with(fin_tip, np.c_[fin, n + np.arange(len(fin))]), tmp),
        "components.ply": _ply_bytes(_with(debris_v, debris_f), tmp),
        "unreferenced.ply": _ply_bytes(_with(rng.normal(0, 100, (25, 3))), tmp),
        "reversed.ply": _ply_bytes(_reversed(ARCH), tmp),
        "mixed_winding.ply": _ply_bytes(_mixed(ARCH), tmp),
    }
    tmp.unlink()
    (root / "in").mkdir()
    err = {k: root / "in" / k for k in files}
    rep = {k: root / "in" / k for k in repairs}
    for k, data in {**files, **repairs}.items():
        (root / "in" / k).write_bytes(data)
    return err, rep


# what the error line says for each case
EXPECTED_ERROR = {
    "empty.ply": "the file is empty",
    "truncated_ply.ply": "not a readable PLY",
    "truncated_stl.stl": "truncated or damaged binary STL",
    "garbage_ply.ply": "not a readable PLY mesh (no 'ply' header line)",
    "garbage_stl.stl": "truncated or damaged binary STL",
    "garbage_obj.obj": "not a readable OBJ mesh (UnicodeDecodeError",
    "garbage_off.off": "not a readable OFF mesh (UnicodeDecodeError",
    "ply_named.stl": "a PLY file named '.stl'; give it the right extension",
    "scan.xyz": "unsupported format",
    "nan.ply": "NaN or infinite",
    "inf.ply": "NaN or infinite",
    "bad_index.ply": "out of range",
    "all_zero_area.ply": "zero area",
    "metres.ply": "looks like metres; scale it by 1000",
    "cube.stl": "only 12 faces",
    "cube_fine.ply": "no dental arch found",
    "sphere.ply": "no dental arch found",
    "bite.ply": "holds two jaws (a bite scan?): save each jaw in its own file",
    "point_cloud.ply": f"the mesh has no faces, only {ARCH.n_vertices} vertices (a point cloud?)",
}
# the note printed for each repaired case (None: used as it is)
EXPECTED_REPAIR = {
    "zero_area.ply": "40 zero-area faces labelled like their nearest neighbour",
    "duplicate.ply": "90 duplicate faces labelled like their first copy",
    # one fin stands on a border edge, wound against the face there
    "nonmanifold.ply": f"winding made consistent: 1 of {ARCH.n_faces + len(ARCH.edges_unique[::97])} faces "
                       "flipped to match their neighbours",
    "components.ply": None,
    "unreferenced.ply": "25 vertices without faces ignored",
    "reversed.ply": "face winding reversed (normals pointing inward): every face flipped for the stages",
    "mixed_winding.ply": f"winding made consistent: {int(_against(ARCH).sum())} of {ARCH.n_faces} faces "
                         "flipped to match their neighbours",
}


# the defect each repair case carries, whether repaired or used as it is
DEFECT = {
    "zero_area.ply": lambda m: (m.face_areas == 0).any(),
    "duplicate.ply": lambda m: len(np.unique(np.sort(m.faces, axis=1), axis=0)) < m.n_faces,
    "nonmanifold.ply": lambda m: (m.edge_face_count > 2).any(),
    "components.ply": lambda m: m.face_components.max() > 0,
    "unreferenced.ply": lambda m: len(np.unique(m.faces)) < m.n_vertices,
    "reversed.ply": lambda m: outward_score(m) < 0,
    # an edge run the same way by its two faces
    "mixed_winding.ply": lambda m: len(np.unique(m.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=0))
    < 3 * m.n_faces,
}


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> tuple[dict[str, Path], dict[str, Path]]:
    """The corpus, written once: (error cases, repair cases)."""
    return _corpus(tmp_path_factory.mktemp("bad"))


@pytest.fixture(scope="module")
def cli_run(corpus):
    """One ``toothseg segment`` over the whole corpus (the other files go on after a failure)."""
    paths = {**corpus[0], **corpus[1]}
    before = {k: p.read_bytes() for k, p in paths.items()}
    out = next(iter(paths.values())).parent.parent / "out"
    r = subprocess.run([sys.executable, "-m", "toothseg.cli", "segment", *map(str, paths.values()), "-o", str(out)],
                       capture_output=True, text=True)
    return r, paths, before, out


def _lines_about(stderr: str, path: Path) -> list[str]:
    return [line for line in stderr.splitlines() if str(path) in line]


def _front(path: Path) -> CheckedScan:
    """What ``segment`` does to a file before the networks: read it, check it, find its frame."""
    checked = check_scan(read_scan(path).mesh)
    canonical_frame(checked.mesh)
    return checked


def test_corpus_covers_every_case(corpus) -> None:
    err, rep = corpus
    assert sorted(err) == sorted(EXPECTED_ERROR) and sorted(rep) == sorted(EXPECTED_REPAIR) == sorted(DEFECT)
    assert len({Path(k).stem for k in [*err, *rep]}) == len(err) + len(rep)


@pytest.mark.parametrize("name", sorted(EXPECTED_ERROR))
def test_error_case_fails_as_stated(corpus, name: str) -> None:
    with pytest.raises(InputError, match=re.escape(EXPECTED_ERROR[name])):
        _front(corpus[0][name])


@pytest.mark.parametrize("name", sorted(EXPECTED_REPAIR))
def test_repair_case_has_its_defect_and_its_repair(corpus, name: str) -> None:
    path = corpus[1][name]
    assert DEFECT[name](read_scan(path).mesh)
    expected = EXPECTED_REPAIR[name]
    assert list(_front(path).repairs) == ([] if expected is None else [expected])


def test_no_traceback_no_changed_input_no_partial_output(cli_run) -> None:
    r, paths, before, out = cli_run
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert all(p.read_bytes() == before[k] for k, p in paths.items())
    expected = {f"{Path(k).stem}.{e}" for k in EXPECTED_REPAIR for e in ("ply", "json")} | {TEETH_CSV, BOLTON_CSV}
    assert {p.name for p in out.iterdir()} == expected  # nothing for a failed input, no .part files


@pytest.mark.parametrize("name", sorted(EXPECTED_ERROR))
def test_error_is_one_line(cli_run, name: str) -> None:
    r, paths, _, out = cli_run
    lines = _lines_about(r.stderr, paths[name])
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"toothseg: error: {paths[name]}")
    assert EXPECTED_ERROR[name] in lines[0]
    assert not (out / f"{paths[name].stem}.ply").exists()


@pytest.mark.parametrize("name", sorted(EXPECTED_REPAIR))
def test_repaired_scan_gets_a_label_on_every_face(cli_run, name: str) -> None:
    r, paths, _, out = cli_run
    src = read_scan(paths[name]).mesh
    res = read_scan(out / f"{paths[name].stem}.ply")
    np.testing.assert_array_equal(res.mesh.faces, src.faces)  # every input face, in input order
    assert res.face_labels is not None and len(res.face_labels) == src.n_faces
    assert res.jaw == "upper"
    notes = [line for line in _lines_about(r.stderr, paths[name]) if line.startswith("toothseg: note:")]
    assert not [line for line in _lines_about(r.stderr, paths[name]) if "error" in line]
    if EXPECTED_REPAIR[name] is None:
        assert notes == []
    else:
        assert [EXPECTED_REPAIR[name] in line for line in notes] == [True]


def test_repairs_map_labels_back() -> None:
    f = ARCH.faces.copy()
    f[3] = [f[3, 0], f[3, 0], f[3, 1]]  # zero area
    faces = np.concatenate([f, ARCH.faces[[10, 20]][:, ::-1]])  # two duplicates, reversed winding
    checked = check_scan(Mesh(np.concatenate([ARCH.vertices, [[1e3, 0, 0]]]), faces))
    assert checked.mesh.n_faces == ARCH.n_faces - 1
    assert len(checked.repairs) == 3
    labels = checked.to_input(np.arange(checked.mesh.n_faces))
    assert len(labels) == len(faces)
    np.testing.assert_array_equal(labels[-2:], labels[[10, 20]])
    # the zero-area face takes the label of the kept face nearest to it
    dist = np.linalg.norm(checked.mesh.face_centroids[labels[3]] - ARCH.face_centroids[3])
    assert dist < np.sqrt(ARCH.face_areas.mean()) * 3
    assert check_scan(ARCH).repairs == ()


def test_winding_restored_exactly() -> None:
    """Reversed, mixed or both: the stages see the original faces (same order, same winding)."""
    for mesh in (make_arch("upper", n_faces=8000, seed=2, base=True).mesh, ARCH, LOWER):
        for bad in (_reversed(mesh), _mixed(mesh), _reversed(_mixed(mesh))):
            np.testing.assert_array_equal(check_scan(bad).mesh.faces, mesh.faces)
        assert outward_score(mesh) > 0 > outward_score(_reversed(mesh))


def test_two_jaws_told_apart_from_one() -> None:
    """A bite (either winding, any gap) is two jaws; one arch, or one cut into halves side by side, is not."""
    for gap in (-1.0, 0.5, 5.0):
        assert holds_two_jaws(_bite(ARCH, LOWER, gap)) and holds_two_jaws(_reversed(_bite(ARCH, LOWER, gap)))
    assert not holds_two_jaws(ARCH) and not holds_two_jaws(LOWER)
    for axis in (0, 1):
        half = ARCH.face_centroids[:, axis] > 0
        a, b = ARCH.submesh(half)[0], ARCH.submesh(~half)[0]
        apart = Mesh(np.concatenate([a.vertices, b.vertices + np.eye(3)[axis]]),
                     np.concatenate([a.faces, b.faces + a.n_vertices]))
        assert not holds_two_jaws(apart)


def test_reversed_synthetic_scan_gets_the_original_labels(cli_run) -> None:
    from toothseg.pipeline import Segmenter

    out = cli_run[3]
    np.testing.assert_array_equal(read_scan(out / "reversed.ply").face_labels, Segmenter().segment(ARCH).labels)


def test_reversed_real_scan_gets_the_original_labels(shared_data: Path) -> None:
    """Identical labels, not merely ≥ 99.9 % of the area: the winding is restored exactly, so the
    stages see the original mesh."""
    from toothseg.pipeline import Segmenter

    mesh = read_scan(shared_data / "ios3d" / "001_upper.ply").mesh
    segmenter = Segmenter()
    back = segmenter.segment(_reversed(mesh))
    np.testing.assert_array_equal(back.labels, segmenter.segment(mesh).labels)
    assert back.repairs == (EXPECTED_REPAIR["reversed.ply"],)


def test_unexpected_exception_is_one_line(tmp_path: Path, monkeypatch, capsys) -> None:
    from toothseg import cli
    from toothseg.pipeline import Segmenter

    def boom(*args, **kwargs):
        raise RuntimeError("deep\ninside")

    monkeypatch.setattr(Segmenter, "_segment", boom)
    src = tmp_path / "a.ply"
    write_ply(src, ARCH)
    assert cli.main(["segment", str(src), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"toothseg: error: {src}: could not segment (RuntimeError: deep inside); {DEBUG_HINT}"]
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_failed_json_leaves_no_ply(tmp_path: Path, monkeypatch) -> None:
    import toothseg.io
    from toothseg.pipeline import Segmenter, segment_file

    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(toothseg.io, "write_teeth3ds_json", fail)
    src = tmp_path / "a.ply"
    write_ply(src, ARCH)
    with pytest.raises(OSError):
        segment_file(src, tmp_path / "out", Segmenter(refine=False))
    assert list((tmp_path / "out").iterdir()) == []


# --- property-based: random bytes and random small meshes ------------------------------------

@settings(max_examples=30, deadline=None)
@given(data=st.binary(max_size=600), ext=st.sampled_from([".ply", ".stl", ".obj", ".off"]))
def test_random_bytes_give_input_error_or_a_mesh(tmp_path_factory, data: bytes, ext: str) -> None:
    p = tmp_path_factory.mktemp("rb") / f"x{ext}"
    p.write_bytes(data)
    try:
        scan = read_scan(p)
    except InputError:
        return
    assert scan.mesh.n_faces > 0 and np.isfinite(scan.mesh.vertices).all()


def _random_mesh(seed: int, n_vertices: int, n_faces: int) -> Mesh:
    rng = np.random.default_rng(seed)
    v = rng.normal(0, 10, (n_vertices, 3)).astype(np.float32)
    return Mesh(v, rng.integers(0, n_vertices, (n_faces, 3)))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), nv=st.integers(3, 40), nf=st.integers(1, 60),
       cut=st.floats(0.0, 0.99), ext=st.sampled_from([".ply", ".obj", ".off"]))
def test_round_trip_and_truncation(tmp_path_factory, seed: int, nv: int, nf: int, cut: float, ext: str) -> None:
    mesh = _random_mesh(seed, nv, nf)
    labels = np.random.default_rng(seed).choice([0, 11, 21, 36], nf)
    d = tmp_path_factory.mktemp("rt")
    write_mesh(d / f"a{ext}", mesh, labels, jaw="upper")
    back = read_scan(d / f"a{ext}")
    np.testing.assert_allclose(back.mesh.triangles, mesh.triangles, atol=1e-5)
    if ext != ".off":
        np.testing.assert_array_equal(back.face_labels, labels)
    data = (d / f"a{ext}").read_bytes()
    (d / f"b{ext}").write_bytes(data[: int(cut * len(data))])
    try:
        read_scan(d / f"b{ext}")
    except InputError:
        pass


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), nv=st.integers(3, 30), nf=st.integers(1, 50))
def test_mesh_construction_invariants(seed: int, nv: int, nf: int) -> None:
    mesh = _random_mesh(seed, nv, nf)
    assert mesh.edge_face_count.sum() == 3 * nf  # each face's three edges
    assert (mesh.face_areas >= 0).all()
    fa = mesh.face_adjacency
    assert (fa[:, 0] < fa[:, 1]).all()
    for a, b in fa[:20]:  # each adjacent pair shares at least one edge
        ea = set(map(tuple, np.sort(mesh.faces[a][[[0, 1], [1, 2], [2, 0]]], axis=1)))
        eb = set(map(tuple, np.sort(mesh.faces[b][[[0, 1], [1, 2], [2, 0]]], axis=1)))
        assert ea & eb
    with pytest.raises(ValueError):
        Mesh(mesh.vertices, np.concatenate([mesh.faces, [[0, 1, nv]]]))


def test_two_million_face_scan_is_segmented(tmp_path: Path) -> None:
    """An 8k-face arch subdivided four times (2,048,000 faces, exact labels carried to the children):
    labelled on every face in input order, accurately, input unchanged."""
    arch = make_arch("upper", n_faces=8000, seed=1)
    big, gt = subdivide(arch.mesh, 4, arch.labels)
    assert big.n_faces > 2_000_000
    src = tmp_path / "big.ply"
    write_ply(src, big)
    digest = hashlib.sha256(src.read_bytes()).hexdigest()
    r = subprocess.run([sys.executable, "-m", "toothseg.cli", "segment", str(src), "-o", str(tmp_path / "out")],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert hashlib.sha256(src.read_bytes()).hexdigest() == digest
    res = read_scan(tmp_path / "out" / "big.ply")
    np.testing.assert_array_equal(res.mesh.faces, big.faces)
    assert face_accuracy(big, res.face_labels, gt) > 0.9
