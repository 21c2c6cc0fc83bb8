"""I/O: order-preserving reads, round trips through every format, clear errors on bad files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from toothseg.errors import InputError
from toothseg.io import read_scan, write_mesh, write_ply, write_text_atomic, write_tooth_meshes
from toothseg.labels import face_to_vertex, vertex_to_face
from toothseg.mesh import Mesh


def _mesh_with_unreferenced() -> tuple[Mesh, np.ndarray]:
    """A small shuffled grid whose faces reference vertices out of order, plus an unused vertex."""
    rng = np.random.default_rng(0)
    n = 6
    x, y = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v = np.stack([x.ravel(), y.ravel(), rng.normal(0, 0.1, n * n)], axis=1).astype(np.float32)
    q = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]).ravel()
    f = np.concatenate([np.stack([q, q + n, q + 1], 1), np.stack([q + 1, q + n, q + n + 1], 1)])
    perm = rng.permutation(len(v))  # vertex order unrelated to face order
    inv = np.argsort(perm)
    v = np.concatenate([v[perm], [[99.0, 99.0, 99.0]]])
    f = inv[f][rng.permutation(len(f))]
    labels = np.where(v[f][:, :, 0].mean(1) > 2.5, 11, 0)
    labels[:3] = 21
    return Mesh(v, f), labels


@pytest.mark.parametrize("ext", [".ply", ".obj", ".off", ".stl"])
def test_round_trip_keeps_order_and_labels(tmp_path: Path, ext: str) -> None:
    mesh, labels = _mesh_with_unreferenced()
    write_mesh(tmp_path / f"a{ext}", mesh, labels, jaw="upper")
    back = read_scan(tmp_path / f"a{ext}")
    assert back.mesh.n_faces == mesh.n_faces
    # every format keeps face order: the same triangles in the same order
    np.testing.assert_allclose(back.mesh.triangles, mesh.triangles, atol=1e-6)
    if ext == ".stl":  # a triangle soup: unreferenced vertices cannot survive
        assert back.mesh.n_vertices == mesh.n_vertices - 1
        assert back.face_labels is None
        return
    np.testing.assert_allclose(back.mesh.vertices, mesh.vertices, atol=1e-6)
    np.testing.assert_array_equal(back.mesh.faces, mesh.faces)
    if ext in (".ply", ".obj"):
        np.testing.assert_array_equal(back.face_labels, labels)
        assert back.jaw == "upper"
    else:
        assert back.face_labels is None


def test_ply_properties_and_ascii(tmp_path: Path) -> None:
    from plyfile import PlyData

    mesh, labels = _mesh_with_unreferenced()
    conf = np.linspace(0, 1, mesh.n_faces)
    write_ply(tmp_path / "b.ply", mesh, labels, conf)
    face = PlyData.read(str(tmp_path / "b.ply"))["face"]
    assert {"label", "red", "green", "blue", "confidence"} <= set(face.data.dtype.names)
    np.testing.assert_allclose(face["confidence"], conf, atol=1e-6)
    assert face["label"].dtype == np.uint8
    # palette: gingiva and tooth 11 differ
    assert tuple(face["red"][labels == 0][:1]) != tuple(face["red"][labels == 11][:1]) or \
        tuple(face["green"][labels == 0][:1]) != tuple(face["green"][labels == 11][:1])
    write_ply(tmp_path / "c.ply", mesh, labels, binary=False)
    assert (tmp_path / "c.ply").read_bytes().startswith(b"ply\nformat ascii")
    np.testing.assert_array_equal(read_scan(tmp_path / "c.ply").face_labels, labels)


def test_binary_ply_is_plyfiles_own_bytes(tmp_path: Path) -> None:
    """write_ply's numpy writer gives byte for byte what plyfile's (per-face Python loop) writes,
    and the memory-mapped reader reads it and plyfile's general reader's files back."""
    from plyfile import PlyData

    from toothseg.io.ply import read_face_confidence

    mesh, labels = _mesh_with_unreferenced()
    conf = np.linspace(0, 1, mesh.n_faces)
    for lab, c in ((labels, conf), (None, None)):
        write_ply(tmp_path / "a.ply", mesh, lab, c)
        ply = PlyData.read(str(tmp_path / "a.ply"))
        ply.write(str(tmp_path / "b.ply"))
        assert (tmp_path / "a.ply").read_bytes() == (tmp_path / "b.ply").read_bytes()
    write_ply(tmp_path / "c.ply", mesh, labels, conf)
    np.testing.assert_allclose(read_face_confidence(tmp_path / "c.ply"), conf, atol=1e-6)
    assert read_face_confidence(tmp_path / "a.ply") is None


def test_ascii_stl_and_binary_stl_read_the_same(tmp_path: Path) -> None:
    mesh, _ = _mesh_with_unreferenced()
    tm = mesh.to_trimesh()
    (tmp_path / "a.stl").write_text(tm.export(file_type="stl_ascii"))
    tm.export(str(tmp_path / "b.stl"), file_type="stl")
    a, b = read_scan(tmp_path / "a.stl").mesh, read_scan(tmp_path / "b.stl").mesh
    assert (tmp_path / "a.stl").read_bytes()[:5] == b"solid"
    np.testing.assert_allclose(a.triangles, b.triangles, atol=1e-5)
    np.testing.assert_array_equal(a.faces, b.faces)


def test_teeth3ds_json_from_other_tools(tmp_path: Path) -> None:
    """A Teeth3DS file has per-vertex labels only: read through the vertex→face rule."""
    mesh, labels = _mesh_with_unreferenced()
    write_mesh(tmp_path / "P1_upper.obj", mesh, labels, jaw="upper")
    doc = json.loads((tmp_path / "P1_upper.json").read_text())
    assert doc["id_patient"] == "P1" and doc["jaw"] == "upper"
    assert len(doc["labels"]) == len(doc["instances"]) == mesh.n_vertices
    vl = face_to_vertex(mesh, labels)
    assert set(np.unique(doc["instances"])) == set(range(len(np.unique(vl[vl > 0])) + 1))
    del doc["face_labels"]
    (tmp_path / "P1_upper.json").write_text(json.dumps(doc))
    back = read_scan(tmp_path / "P1_upper.obj")
    np.testing.assert_array_equal(back.face_labels, vertex_to_face(mesh, np.array(doc["labels"])))
    assert back.id_patient == "P1"


def test_label_conversion_rules() -> None:
    # two triangles of area 0.5 and one of area 2 sharing vertex 0
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-2, 0, 0], [0, -2, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4]])
    m = Mesh(v, f)
    vl = face_to_vertex(m, np.array([11, 11, 21]))  # areas 0.5, 1, 2 → vertex 0: 11 (1.5) vs 21 (2)
    assert vl[0] == 21 and vl[1] == 11 and vl[4] == 21
    assert face_to_vertex(m, np.array([0, 11, 0]))[2] == 11  # vertex 2: 0 (area 0.5) vs 11 (area 1)
    assert face_to_vertex(m, np.array([0, 11, 0]))[0] == 0  # vertex 0: 0 (0.5 + 2) vs 11 (1)
    tie = Mesh(v[:3], f[:1])
    assert face_to_vertex(Mesh(np.vstack([v[:3], [[1, 1, 0]]]), [[0, 1, 2], [1, 3, 2]]), np.array([21, 11]))[1] == 11
    assert face_to_vertex(tie, np.array([11])).tolist() == [11, 11, 11]
    np.testing.assert_array_equal(vertex_to_face(m, np.array([11, 11, 21, 21, 0])), [11, 21, 0])


def test_tooth_meshes(tmp_path: Path) -> None:
    mesh, labels = _mesh_with_unreferenced()
    paths = write_tooth_meshes(tmp_path, "scan", mesh, labels)
    assert sorted(p.name for p in paths) == ["scan_11.stl", "scan_21.stl", "scan_gingiva.stl"][:len(paths)]
    assert len(paths) == 2 + bool((labels == 0).any())
    assert read_scan(tmp_path / "scan_21.stl").mesh.n_faces == 3


def test_failed_write_leaves_nothing(tmp_path: Path) -> None:
    mesh, labels = _mesh_with_unreferenced()
    with pytest.raises(ValueError):
        write_ply(tmp_path / "x.ply", mesh, labels[:-1])
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "name,content,message",
    [
        ("empty.ply", b"", "empty"),
        ("garbage.ply", b"\x00\x01garbage" * 50, "not a readable PLY"),
        ("garbage.stl", b"solid x\nfacet nonsense\n", "STL|no faces"),
        ("garbage.obj", b"v 1 2\nf 1 2 9\n", "OBJ"),
        ("scan.xyz", b"1 2 3\n", "unsupported format"),
        ("nan.obj", b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "NaN"),
        ("nofaces.off", b"OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n", "no faces"),
    ],
)
def test_bad_input_is_one_clear_error(tmp_path: Path, name: str, content: bytes, message: str) -> None:
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(InputError, match=message):
        read_scan(p)
    assert p.read_bytes() == content  # input never modified


_CLOUD = b"0 0 0\n1 0 0\n0 1 0\n"


@pytest.mark.parametrize(
    "name,content",
    [
        ("cloud.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                      b"property float z\nend_header\n" + _CLOUD),
        ("cloud_binary.ply", None),
        ("cloud.obj", b"".join(b"v " + row + b"\n" for row in _CLOUD.splitlines())),
        ("cloud.off", b"OFF\n3 0 0\n" + _CLOUD),
    ],
)
def test_point_cloud_is_told_it_has_no_faces(tmp_path: Path, name: str, content: bytes | None) -> None:
    """A file of vertices only, in every reader that can hold one (STL cannot)."""
    from plyfile import PlyData, PlyElement

    p = tmp_path / name
    if content is None:
        v = np.array([(0, 0, 0), (1, 0, 0), (0, 1, 0)], dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
        PlyData([PlyElement.describe(v, "vertex")]).write(str(p))
    else:
        p.write_bytes(content)
    with pytest.raises(InputError) as e:
        read_scan(p)
    assert str(e.value) == (f"{p}: the mesh has no faces, only 3 vertices (a point cloud?); "
                            "segmenting needs a triangle mesh")


def test_missing_file() -> None:
    with pytest.raises(InputError, match="no such file"):
        read_scan("/nonexistent/scan.ply")


def test_truncated_ply(tmp_path: Path) -> None:
    mesh, labels = _mesh_with_unreferenced()
    write_ply(tmp_path / "t.ply", mesh, labels)
    data = (tmp_path / "t.ply").read_bytes()
    (tmp_path / "t.ply").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError):
        read_scan(tmp_path / "t.ply")


def test_invalid_labels_rejected(tmp_path: Path) -> None:
    mesh, labels = _mesh_with_unreferenced()
    bad = labels.copy()
    bad[0] = 19
    write_ply(tmp_path / "l.ply", mesh, bad)
    with pytest.raises(InputError, match="not FDI"):
        read_scan(tmp_path / "l.ply")


def test_outputs_have_ordinary_permissions(tmp_path: Path) -> None:
    import os

    mesh, labels = _mesh_with_unreferenced()
    p = write_ply(tmp_path / "p.ply", mesh, labels)
    umask = os.umask(0)
    os.umask(umask)
    assert p.stat().st_mode & 0o777 == 0o666 & ~umask


def test_write_text_atomic_replaces_whole_or_leaves_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "sub" / "out.json"
    write_text_atomic(target, "first é")
    assert target.read_text(encoding="utf-8") == "first é"

    def fail(self, *a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(type(target), "write_text", fail)
    with pytest.raises(OSError, match="disk full"):
        write_text_atomic(target, "second")
    monkeypatch.undo()
    assert target.read_text(encoding="utf-8") == "first é"
    assert [p.name for p in target.parent.iterdir()] == ["out.json"]  # no temporary file left
