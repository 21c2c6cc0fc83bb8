"""Mesh-level training augmentations: trimmed gingiva, re-simplified density, atypical dentitions, partial arches."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from toothseg.nets.meshaug import MESH_AUGMENTATIONS, Atypical, Partial, Resimplify, TrimGingiva, variant_rng
from toothseg.simplify import DEFAULT_TARGET_FACES
from toothseg.synth import make_arch


@pytest.fixture(scope="module")
def arch():
    return make_arch("lower", n_faces=12000, seed=3)


def _carried(mesh, out):
    """Index of the input face at each output face's centroid (for faces kept as they are)."""
    d, i = cKDTree(mesh.face_centroids).query(out.face_centroids)
    return d, i


def test_trim_keeps_every_tooth_face_and_cuts_the_gingiva_near_the_border(arch):
    mesh, labels = arch.mesh, arch.labels
    out, lab = TrimGingiva(4.0, 4.0)(mesh, labels, np.random.default_rng(0))
    d, i = _carried(mesh, out)
    assert np.allclose(d, 0) and np.array_equal(lab, labels[i])  # faces kept whole, labels with them
    assert np.sum(lab > 0) == np.sum(labels > 0)
    border = np.unique(mesh.border_edges)
    to_border = cKDTree(mesh.vertices[border]).query(out.face_centroids)[0]
    assert np.all(to_border[lab == 0] >= 4.0)
    assert 0.2 < np.sum(lab == 0) / np.sum(labels == 0) < 0.95
    assert len(np.unique(out.face_components)) <= len(np.unique(mesh.face_components))
    wider, wl = TrimGingiva(8.0, 8.0)(mesh, labels, np.random.default_rng(0))
    assert np.sum(wl == 0) < np.sum(lab == 0)


def test_resimplify_changes_the_density_and_keeps_the_labels_in_place(arch):
    mesh, labels = arch.mesh, arch.labels
    out, lab = Resimplify(0.5, 0.5)(mesh, labels, np.random.default_rng(0))
    assert abs(out.n_faces - mesh.n_faces / 2) < 0.02 * mesh.n_faces and len(lab) == out.n_faces
    assert abs(out.area - mesh.area) < 0.02 * mesh.area
    _, i = _carried(mesh, out)
    assert np.mean(lab == labels[i]) > 0.97
    tooth_share = lambda m, y: m.face_areas[y > 0].sum() / m.area  # noqa: E731
    assert abs(tooth_share(out, lab) - tooth_share(mesh, labels)) < 0.01


def test_variants_are_seeded_per_scan_and_transform(arch):
    a = variant_rng(0, "trim", "ios3d/001_upper.ply").random(3)
    assert np.array_equal(a, variant_rng(0, "trim", "ios3d/001_upper.ply").random(3))
    assert not np.array_equal(a, variant_rng(0, "trim", "ios3d/002_upper.ply").random(3))
    assert not np.array_equal(a, variant_rng(0, "density", "ios3d/001_upper.ply").random(3))
    assert not np.array_equal(a, variant_rng(1, "trim", "ios3d/001_upper.ply").random(3))
    assert set(MESH_AUGMENTATIONS) == {"trim", "density", "atypical", "partial"}


def test_atypical_takes_out_teeth_and_keeps_the_faces(arch):
    gone = []
    for k in range(6):
        mesh, labels = Atypical()(arch.mesh, arch.labels, variant_rng(0, "atypical", f"scan{k}"))
        assert mesh.n_faces == arch.mesh.n_faces and (labels[arch.labels == 0] == 0).all()
        gone.append(tuple(sorted(set(np.unique(arch.labels)) - set(np.unique(labels)))))
        assert len(gone[-1]) in (1, 2)  # one tooth missing, or a pair extracted
        if len(gone[-1]) == 2:
            assert gone[-1][0] % 10 == gone[-1][1] % 10 in (4, 5)
    assert len(set(gone)) > 2  # several kinds of case


def test_partial_crops_are_brought_to_the_networks_resolution(arch):
    """Each crop keeps 2+ of the jaw's teeth and their gingiva only, in a canonical frame, at the
    resolution the networks see at inference (a crop of a 12k arch is subdivided, then simplified)."""
    kept = []
    teeth = set(np.unique(arch.labels)) - {0}
    for k in range(8):
        mesh, labels = Partial()(arch.mesh, arch.labels, variant_rng(0, "partial", f"scan{k}"))
        found = set(np.unique(labels)) - {0}
        assert 2 <= len(found) and found <= teeth and len(labels) == mesh.n_faces
        assert DEFAULT_TARGET_FACES // 2 <= mesh.n_faces <= DEFAULT_TARGET_FACES
        assert mesh.area < arch.mesh.area
        kept.append(tuple(sorted(found)))
    assert len(set(kept)) > 4 and any(len(k) < len(teeth) / 2 for k in kept)
