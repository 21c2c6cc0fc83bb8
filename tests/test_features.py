"""Features (Sec. 4.2): analytic checks, invariances, packing, cache, normaliser, CLI."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from toothseg.features import (
    BLOCKS, FEATURE_VERSION, IMAGE_SHAPE, N_FEATURES, FaceFeatures, FeatureCache, FeatureNormalizer, block_ranges,
    block_slices, blocks_read,
    compute_features, feature_names, fit_normalizer, to_images,
)
from toothseg.features import curvature, geodesic, sdf
from toothseg.mesh import Mesh
from toothseg.synth import make_arch


def bumpy_torus(nu: int, nv: int) -> Mesh:
    """A closed, stretched, bumpy torus (convex, saddle and thin parts); face areas ~0.5 mm^2 at 4k faces,
    like the real scans. The same analytic surface at any (nu, nv)."""
    u = np.linspace(0, 2 * np.pi, nu, endpoint=False)
    v = np.linspace(0, 2 * np.pi, nv, endpoint=False)
    U, V = np.meshgrid(u, v, indexing="ij")
    r = 3.5 + np.sin(3 * U) * np.sin(2 * V)
    p = np.stack([1.6 * (10 + r * np.cos(V)) * np.cos(U), (10 + r * np.cos(V)) * np.sin(U), r * np.sin(V)], -1)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a, b = i * nv + j, ((i + 1) % nu) * nv + j
    c, d = ((i + 1) % nu) * nv + (j + 1) % nv, i * nv + (j + 1) % nv
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return Mesh(p.reshape(-1, 3), f)


@pytest.fixture(scope="module")
def torus() -> Mesh:
    return bumpy_torus(80, 26)  # 4160 faces


@pytest.fixture(scope="module")
def torus_feats(torus: Mesh) -> np.ndarray:
    return compute_features(torus)


def _block_error(a: np.ndarray, b: np.ndarray, sl: slice) -> float:
    """Mean over the block's columns of median |a - b| / (std(a) + 5 % of mean |a|)."""
    x, y = a[:, sl].astype(np.float64), b[:, sl].astype(np.float64)
    scale = x.std(axis=0) + 0.05 * np.abs(x).mean(axis=0) + 1e-9
    return float(np.mean(np.median(np.abs(x - y), axis=0) / scale))


# --- layout -----------------------------------------------------------------------------

def test_blocks_and_names():
    assert [n for n, _ in BLOCKS] == ["CUR", "PCA", "SC", "AGD", "SDF", "DMS", "SI", "COORD"]
    assert [d for _, d in BLOCKS] == [64, 48, 270, 15, 72, 24, 100, 7]
    names = feature_names()
    assert len(names) == N_FEATURES == 600 and len(set(names)) == 600
    for name, sl in block_slices().items():
        assert all(n.split(".")[0] == name for n in names[sl])
    assert names[:2] == ["CUR.k1.r1", "CUR.k1.r1.5"]  # scale runs fastest
    assert names[-1] == "COORD.abs_phi"


def test_to_images_order():
    f = np.arange(2 * 600, dtype=np.float32).reshape(2, 600)
    img = to_images(f)
    assert img.shape == (2, 1, *IMAGE_SHAPE) == (2, 1, 20, 30) and img.dtype == np.float32
    assert img[1, 0, 0, 0] == 600 and img[0, 0, 0, 29] == 29 and img[0, 0, 1, 0] == 30 and img[0, 0, 19, 29] == 599
    with pytest.raises(ValueError):
        to_images(f[:, :593])


# --- analytic checks ----------------------------------------------------------------------

@pytest.mark.parametrize("radius", [8.0, 15.0])
def test_curvature_sphere(radius: float):
    s = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    k1, k2, _ = curvature.principal_curvatures(Mesh(s.vertices, s.faces))
    np.testing.assert_allclose(np.median(k1, axis=0), 1 / radius, rtol=0.02)
    np.testing.assert_allclose(np.median(k2, axis=0), 1 / radius, rtol=0.02)
    inside = curvature.principal_curvatures(Mesh(s.vertices, s.faces[:, ::-1]))  # normals inward: concave
    np.testing.assert_allclose(np.median(inside[0], axis=0), -1 / radius, rtol=0.02)


def test_curvature_cylinder():
    u, z = np.meshgrid(np.linspace(0, 2 * np.pi, 64, endpoint=False), np.linspace(-15, 15, 41), indexing="ij")
    p = np.stack([5.0 * np.cos(u), 5.0 * np.sin(u), z], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(64), np.arange(40), indexing="ij")
    a, b, c, d = i * 41 + j, ((i + 1) % 64) * 41 + j, ((i + 1) % 64) * 41 + j + 1, i * 41 + j + 1
    m = Mesh(p, np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]))
    middle = np.abs(m.face_centroids[:, 2]) < 8  # away from the open ends
    k1, k2, _ = curvature.principal_curvatures(m)
    np.testing.assert_allclose(np.median(k1[middle], axis=0), 0.2, rtol=0.03)
    assert np.all(np.abs(np.median(k2[middle], axis=0)) < 0.005)


def test_sdf_and_dms_on_a_slab():
    thickness = 4.0
    box = trimesh.creation.box((60.0, 60.0, thickness)).subdivide().subdivide().subdivide()
    m = Mesh(box.vertices, box.faces)
    s, d = sdf.compute(m)
    mid = (m.face_normals[:, 2] > 0.99) & (np.abs(m.face_centroids[:, :2]).max(axis=1) < 15)
    cones = np.array(sdf.SDF_CONES_DEG)
    means, medians = s[mid, :6].mean(0), s[mid, 6:12].mean(0)  # normalisation "mm"
    assert means[0] == pytest.approx(thickness, rel=0.02)  # 30-degree cone
    # every cone: between T and T / cos(half-angle) (rays at gamma have t = T / cos gamma)
    upper = thickness / np.cos(np.radians(np.minimum(cones / 2, 85.0)))
    assert np.all(means >= thickness - 1e-3) and np.all(means <= upper + 1e-3)
    assert np.all(medians >= thickness - 1e-3) and np.all(medians <= upper + 1e-3)
    np.testing.assert_allclose(d[mid, :4].mean(0), thickness / 2, rtol=0.01)  # medial distance = T/2


# --- invariances --------------------------------------------------------------------------

def test_rigid_motion_invariance():
    arch = make_arch("upper", n_faces=4000, seed=3)
    rng = np.random.default_rng(7)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = q, [12.0, -30.0, 5.0]
    a = compute_features(arch.mesh)
    b = compute_features(arch.mesh.transformed(t))
    for name, sl in block_slices().items():
        err = _block_error(a, b, sl)
        if name == "COORD":
            assert err > 0.5  # by design: position in the frame
        elif name == "AGD":
            # the quadric collapse to 2,000 faces breaks its ties by float rounding, so the moved mesh's
            # sources differ: 0.097 when this was written (the whole mesh's AGD, version 1: < 1e-3)
            assert err < 0.2
            v1 = [compute_features(m, blocks=["AGD"], version="1")[:, sl] for m in (arch.mesh, arch.mesh.transformed(t))]
            assert np.abs(v1[0] - v1[1]).max() < 1e-3 * np.abs(v1[0]).max()
        else:
            assert err < 1e-3, name
            assert np.abs(a[:, sl] - b[:, sl]).max() < 0.05 * (np.abs(a[:, sl]).max() + 1e-6), name


def test_resolution_near_invariance(torus: Mesh, torus_feats: np.ndarray):
    fine = bumpy_torus(113, 37)  # the same surface, 2x faces (8362)
    f2 = compute_features(fine)
    _, nearest = cKDTree(fine.face_centroids).query(torus.face_centroids)
    # measured (benchmarks/features.py): CUR 0.08, PCA 0.16, SC 0.13, AGD 0.12, SDF 0.09, DMS 0.12, SI 0.09, COORD 0.01
    for name, sl in block_slices().items():
        assert _block_error(torus_feats, f2[nearest], sl) < 0.25, name


# --- finiteness -----------------------------------------------------------------------------

@pytest.mark.parametrize(
    "kwargs",
    [dict(jaw="upper"), dict(jaw="lower", noise=0.05, bubbles=3), dict(jaw="upper", base=True, crowding=0.5),
     dict(jaw="lower", missing=(36, 41), attachments=2)],
)
def test_finite_on_synthetic_arches(kwargs):
    arch = make_arch(n_faces=3000, seed=1, **kwargs)
    f = compute_features(arch.mesh)
    assert f.shape == (arch.mesh.n_faces, 600) and f.dtype == np.float32
    assert np.isfinite(f).all()


def test_finite_on_degenerate_input():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 2, 2], [3, 3, 3], [4, 4, 4.0]])
    f = np.array([[0, 1, 2], [3, 4, 5], [0, 0, 1]])  # one good face, one collinear, one with a repeated vertex
    out = compute_features(Mesh(v, f))
    assert out.shape == (3, 600) and np.isfinite(out).all()
    assert compute_features(Mesh(v, np.zeros((0, 3), int))).shape == (0, 600)


@pytest.mark.shared
def test_finite_on_shared_scans(shared_data):
    from toothseg.features.batch import canonical_mesh

    for name in ["ios3d/001_upper.ply", "msn/006_lower.ply", "teeth3ds16k/CLNVA9MZ_lower.ply"]:
        f = compute_features(canonical_mesh(shared_data / name))
        assert np.isfinite(f).all(), name


# --- cache, normaliser, CLI ----------------------------------------------------------------

def test_cache_hit_miss_and_version(tmp_path, torus: Mesh, torus_feats: np.ndarray, monkeypatch):
    cache = FeatureCache(tmp_path)
    path = cache.path(torus)
    np.save(path, torus_feats)  # pre-seeded: a hit must not recompute
    monkeypatch.setattr("toothseg.features.compute_features", lambda m, **_: pytest.fail("recomputed on a hit"))
    np.testing.assert_array_equal(cache.get_or_compute(torus), torus_feats)
    assert (cache.hits, cache.misses) == (1, 0)
    assert FeatureCache(tmp_path, version=FEATURE_VERSION + "x").get(torus) is None  # version is in the key
    moved = torus.transformed(np.diag([1.0, 1.0, 1.0, 1.0]) + np.eye(4, k=3) * 0.5)
    assert cache.key(moved) != cache.key(torus)  # geometry is in the key

    monkeypatch.setattr("toothseg.features.compute_features", lambda m, **_: np.ones((m.n_faces, 600), np.float32))
    small = Mesh(torus.vertices, torus.faces[:100])
    assert cache.get_or_compute(small).shape == (100, 600) and cache.misses == 1
    assert cache.path(small).is_file()
    np.testing.assert_array_equal(FeatureCache(tmp_path).get(small), 1.0)


def test_normalizer_fit_transform_save(tmp_path, torus_feats: np.ndarray):
    parts = [torus_feats[:1000], torus_feats[1000:]]
    norm = fit_normalizer(iter(parts))
    np.testing.assert_allclose(norm.mean, torus_feats.astype(np.float64).mean(0), rtol=1e-6, atol=1e-7)
    z = norm.transform(torus_feats)
    assert z.dtype == np.float32 and np.abs(z).max() <= norm.clip
    varying = torus_feats.std(0) > 1e-6
    unclipped = fit_normalizer(parts, clip=np.inf).transform(torus_feats)
    np.testing.assert_allclose(unclipped[:, varying].mean(0), 0.0, atol=1e-3)
    np.testing.assert_allclose(unclipped[:, varying].std(0), 1.0, rtol=1e-3)
    back = FeatureNormalizer.load(norm.save(tmp_path / "n.npz"))
    np.testing.assert_array_equal(back.mean, norm.mean)
    np.testing.assert_array_equal(back.std, norm.std)
    assert (back.per, back.clip) == (norm.per, norm.clip)
    blk = fit_normalizer([torus_feats], per="block")
    sl = block_slices()["SC"]
    assert np.unique(blk.mean[sl]).size == 1 and np.unique(blk.std[sl]).size == 1
    with pytest.raises(ValueError):
        fit_normalizer([])


def test_cli_features(tmp_path, capsys):
    from toothseg.cli import main
    from toothseg.io import read_mesh, write_ply

    arch = make_arch("lower", n_faces=2000, seed=5)
    ply = write_ply(tmp_path / "a.ply", arch.mesh, arch.labels)
    out = tmp_path / "cache"
    assert main(["features", str(ply), "--out", str(out), "--no-orient", "--normalizer", str(tmp_path / "n.npz")]) == 0
    feats = FeatureCache(out).get(read_mesh(ply))  # keyed by the mesh as read (float32 file coordinates)
    assert feats is not None and feats.shape == (arch.mesh.n_faces, 600)
    assert (out / "index.csv").read_text().count("\n") == 2 and (tmp_path / "n.npz").is_file()
    assert main(["features", str(ply), str(tmp_path / "missing.ply"), "--out", str(out), "--no-orient"]) == 2
    assert "1 already cached" in capsys.readouterr().out


@pytest.mark.parametrize("k", [1, 5, 8, 127, 265])
def test_agd_statistics(k: int):
    """With equal weights the statistics are the plain power means, the mid-point (Hazen)
    percentiles and the maximum; zero-weight entries (sources on other components, at distance 0)
    leave the means and the maximum alone."""
    rng = np.random.default_rng(k)
    d = rng.random((50, k)) * 40.0
    w = np.full((50, k), 1.0 / k)
    got = geodesic._weighted_stats(d, w)
    np.testing.assert_allclose(got[:, 0], d.mean(axis=1))
    np.testing.assert_allclose(got[:, 2], (d**4).mean(axis=1) ** 0.25)
    np.testing.assert_allclose(got[:, 3:-1], np.percentile(d, geodesic.PERCENTILES, axis=1, method="hazen").T)
    np.testing.assert_allclose(got[:, -1], d.max(axis=1))
    padded = np.concatenate([d, np.zeros((50, 3))], axis=1)
    other = geodesic._weighted_stats(padded, np.concatenate([w, np.zeros((50, 3))], axis=1))
    np.testing.assert_allclose(other[:, [0, 1, 2, -1]], got[:, [0, 1, 2, -1]])


def test_blocks_not_asked_for_are_zero_and_the_rest_equal() -> None:
    mesh = make_arch("upper", n_faces=2000, seed=3).mesh
    full = compute_features(mesh)
    sl = block_slices()
    some = compute_features(mesh, blocks=["PCA", "COORD"])
    for name, s in sl.items():
        if name in ("PCA", "COORD"):  # one ball query of another radius: the sums in another order
            np.testing.assert_allclose(some[:, s], full[:, s], rtol=1e-5, atol=1e-5)
        else:
            assert not some[:, s].any()
    with pytest.raises(ValueError, match="unknown feature block"):
        compute_features(mesh, blocks=["AGD", "XYZ"])


def test_blocks_read_from_a_mask() -> None:
    mask = np.ones(N_FEATURES)
    for a, b in block_ranges(["AGD", "COORD"]):
        mask[a:b] = 0
    assert blocks_read(mask) == ("CUR", "PCA", "SC", "SDF", "DMS", "SI")


def test_face_features_share_one_pass() -> None:
    """Rows of later calls equal the whole mesh's (the sample, AGD statistics and SDF
    normalisation of the first call reused), and version 1's AGD is taken on the whole mesh."""
    mesh = make_arch("upper", n_faces=6000, seed=4).mesh
    full = compute_features(mesh)
    ff = FaceFeatures(mesh)
    first = ff()
    again = ff(np.arange(5, mesh.n_faces, 7))
    np.testing.assert_array_equal(first, full)
    np.testing.assert_array_equal(again, full[5::7])
    agd = block_slices()["AGD"]
    v1 = compute_features(mesh, blocks=["AGD"], version="1")[:, agd]
    np.testing.assert_array_equal(v1, geodesic.compute(mesh, surface_faces=None))
    err = np.abs(full[:, agd] - v1).mean(axis=0) / v1.std(axis=0)
    assert 0 < err.mean() < 0.25  # the 4k-face surface: another sample of the same quantity
    with pytest.raises(ValueError, match="unknown feature version"):
        compute_features(mesh, version="0")
