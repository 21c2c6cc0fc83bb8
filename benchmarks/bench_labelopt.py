"""Label optimisation, numbering and full-resolution refinement on simulated network output.

Run: ``nice .venv/bin/python benchmarks/bench_labelopt.py [SECTION ...]`` with sections
``cut`` (Eq. 8 on the shared validation scans), ``time`` (16k and 256k faces: Eq. 8 and the
whole full-resolution stage), ``number``
(FDI numbering on the validation scans), ``refine`` (decimated labels mapped back, Eq. 10-11 and
16), ``synth`` (refinement and sticky teeth on synthetic arches), ``breadth`` (mean breadths of
the shared training scans against the defaults). No section: all. Network probabilities are simulated from ground truth (:mod:`toothseg.simnet`).
"""

from __future__ import annotations

import sys
import time

import numpy as np
from rich.progress import track

from toothseg.data import find_shared_data, read_manifest
from toothseg.fdi import tooth_type
from toothseg.graphcut import LabelOptimizer
from toothseg.io import read_scan
from toothseg.mesh import Mesh
from toothseg.metrics import cut_discrepancy, face_accuracy, tooth_overlaps
from toothseg.numbering import load_arch_model, number_teeth
from toothseg.orient import canonical_frame
from toothseg.refine import fuzzy_refine, refine_full_resolution, smooth_boundaries
from toothseg.simplify import backproject, subdivide
from toothseg.simnet import simulate_probabilities
from toothseg.synth import make_arch
from toothseg.teeth import DEFAULT_BREADTH, breadth_statistics, split_sticky, tooth_instances


def _scans(split: str):
    root = find_shared_data()
    if root is None:
        sys.exit("../shared/data not present")
    return [(e.file, read_scan(root / e.file)) for e in read_manifest(root) if e.split == split]


def _decimate(mesh: Mesh, n_faces: int) -> Mesh:
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(mesh.vertices, mesh.faces))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=n_faces, preservenormal=True)
    m = ms.current_mesh()
    return Mesh(m.vertex_matrix(), m.face_matrix())


def _teeth_problem(mesh: Mesh, labels: np.ndarray, seed: int):
    sub, idx = mesh.submesh(labels > 0)
    t = tooth_type(labels[idx])
    return sub, idx, t, simulate_probabilities(sub, t, np.arange(1, 9), margin=3.0, noise=2.5, seed=seed)


def bench_cut() -> None:
    rows = {"tg": [], "teeth": []}
    for k, (_, s) in enumerate(track(_scans("val"), description="Eq. 8 on val scans")):
        m, g = s.mesh, s.face_labels
        tg = (g > 0).astype(np.int64)
        p = simulate_probabilities(m, tg, np.array([0, 1]), noise=2.0, seed=k)
        lab = LabelOptimizer(lam=20).fit_predict(m, p)
        rows["tg"].append((np.mean(p.argmax(1) == tg), np.mean(lab == tg)))
        sub, _, t, p8 = _teeth_problem(m, g, k)
        lab = LabelOptimizer(lam=100).fit_predict(sub, p8) + 1
        rows["teeth"].append((np.mean(p8.argmax(1) + 1 == t), np.mean(lab == t)))
    for key, lam in (("tg", 20), ("teeth", 100)):
        a = np.array(rows[key])
        print(f"cut {key:5s} λ={lam:3d}: face accuracy {a[:, 0].mean():.4f} -> {a[:, 1].mean():.4f} "
              f"(min after {a[:, 1].min():.4f}, {len(a)} val scans)")


def bench_time() -> None:
    _, s = _scans("val")[0]
    for times in (0, 2):
        m, g = subdivide(s.mesh, times, s.face_labels)
        classes = np.unique(g)
        p17 = simulate_probabilities(m, g, classes, noise=1.5, smoothing=8, seed=0)
        p2 = simulate_probabilities(m, (g > 0).astype(np.int64), np.array([0, 1]), noise=1.5,
                                    smoothing=8, seed=0)
        _ = m.face_adjacency_convex, m.face_adjacency_angles  # mesh caches, not the cut
        for name, p, truth in (("2 labels", p2, (g > 0).astype(np.int64)), ("17 labels", p17, np.searchsorted(classes, g))):
            opt = LabelOptimizer(lam=20)
            t0 = time.perf_counter()
            lab = opt.fit_predict(m, p)
            dt = time.perf_counter() - t0
            print(f"time {m.n_faces:6d} faces, {name:9s}: {dt:6.2f} s, {max(len(opt.energies_) - 1, 1)} moves, "
                  f"accuracy {np.mean(p.argmax(1) == truth):.4f} -> {np.mean(lab == truth):.4f}")
        if times:
            co = _decimate(s.mesh, 4000)
            classes = np.unique(s.face_labels)
            co_labels = backproject(s.mesh, co, s.face_labels)
            p_co = simulate_probabilities(co, co_labels, classes, margin=3.0, seed=0)
            t0 = time.perf_counter()
            mapped = backproject(co, m, co_labels)
            out = refine_full_resolution(m, mapped, backproject(co, m, p_co), classes)
            dt = time.perf_counter() - t0
            print(f"time refine_full_resolution 4000 -> {m.n_faces} faces: {dt:.2f} s, "
                  f"accuracy {face_accuracy(m, mapped, g):.4f} -> {face_accuracy(m, out, g):.4f}")


def bench_number() -> None:
    acc, ident, exact = [], [], 0
    arch = load_arch_model()
    scans = _scans("val")
    for k, (_, s) in enumerate(track(scans, description="numbering val scans")):
        m = canonical_frame(s.mesh).apply(s.mesh)
        g = s.face_labels
        sub, idx, _, p8 = _teeth_problem(m, g, k)
        types = np.zeros(m.n_faces, dtype=np.int64)
        types[idx] = LabelOptimizer(lam=100).fit_predict(sub, p8) + 1
        probs = np.full((m.n_faces, 8), 1.0 / 8)
        probs[idx] = p8
        fdi = number_teeth(arch, m, types, probs, jaw=s.jaw).labels
        acc.append(face_accuracy(m, fdi, g))
        teeth = [t for t in tooth_overlaps(m, fdi, g).values() if t["in_gt"]]
        ident.append(np.mean([t["identified"] for t in teeth]))
        exact += set(np.unique(fdi)) == set(np.unique(g))
    print(f"number: {len(scans)} val scans, FDI face accuracy {np.mean(acc):.4f} (min {np.min(acc):.4f}), "
          f"identification rate {np.mean(ident):.4f}, same tooth set as GT in {exact}/{len(scans)}")


def _refine_rows(m: Mesh, g: np.ndarray, mapped: np.ndarray) -> dict[str, tuple[float, float]]:
    out = {"mapped": mapped}
    out["smooth"] = smooth_boundaries(m, mapped)
    out["fuzzy"] = fuzzy_refine(m, mapped)
    out["fuzzy+smooth"] = smooth_boundaries(m, out["fuzzy"])
    return {k: (face_accuracy(m, v, g), cut_discrepancy(m, v, g)["dcd_mean"]) for k, v in out.items()}


def _print_refine(title: str, rows: list[dict[str, tuple[float, float]]], seconds: float) -> None:
    print(f"{title}: {len(rows)} scans, {seconds / len(rows):.2f} s per scan for all four")
    for k in rows[0]:
        a = np.array([r[k] for r in rows])
        print(f"  {k:13s} accuracy {a[:, 0].mean():.4f}  DCD mean {a[:, 1].mean():.3f} mm")


def bench_refine() -> None:
    for times in (0, 1):
        rows, t0 = [], time.perf_counter()
        for _, s in track(_scans("val"), description=f"refine, {4**times}x faces"):
            co = _decimate(s.mesh, 4000)
            coarse_labels = backproject(s.mesh, co, s.face_labels)
            m, g = subdivide(s.mesh, times, s.face_labels)
            rows.append(_refine_rows(m, g, backproject(co, m, coarse_labels)))
        _print_refine(f"refine decimated 4000 -> original x{4**times}", rows, time.perf_counter() - t0)


def bench_synth() -> None:
    rows, t0 = [], time.perf_counter()
    for seed in track(range(6), description="synthetic refinement"):
        jaw = ("upper", "lower")[seed % 2]
        co, fi = make_arch(jaw, n_faces=16000, seed=seed), make_arch(jaw, n_faces=100000, seed=seed)
        rows.append(_refine_rows(fi.mesh, fi.labels, backproject(co.mesh, fi.mesh, co.labels)))
    _print_refine("refine synthetic 16k -> 100k", rows, time.perf_counter() - t0)
    pairs = [("upper", (11, 21)), ("upper", (13, 14)), ("upper", (14, 15)), ("upper", (16, 17)),
             ("lower", (31, 41)), ("lower", (33, 34)), ("lower", (45, 46))]
    for jaw, pair in pairs:
        ok = 0
        for seed in range(5):
            a = make_arch(jaw, n_faces=16000, seed=seed, contact=1.0)
            t = tooth_type(a.labels).copy()
            t[a.labels == pair[1]] = tooth_type(pair[0])
            inst = tooth_instances(a.mesh, t)
            types = np.zeros(inst.max() + 1, dtype=np.int64)
            types[1:] = [np.bincount(t[inst == i]).argmax() for i in range(1, inst.max() + 1)]
            out = split_sticky(a.mesh, inst, types, jaw)
            ious = []
            for f in pair:
                gt = a.labels == f
                ious.append(max(np.sum(gt & (out == i)) / np.sum(gt | (out == i)) for i in np.unique(out[gt])))
            ok += min(ious) > 0.8
        print(f"sticky {jaw} {pair[0]}+{pair[1]} merged as type {tooth_type(pair[0])}: split with IoU > 0.8 in {ok}/5 (contact=1)")


def bench_breadth() -> None:
    scans = [(canonical_frame(s.mesh).apply(s.mesh), s.face_labels) for _, s in track(_scans("train"), description="breadths")]
    stats = breadth_statistics(scans)
    for jaw in ("upper", "lower"):
        print(f"breadth {jaw}: train mean " + " ".join(f"{x:.1f}" for x in stats[jaw][1:]) +
              " | default " + " ".join(f"{x:.1f}" for x in DEFAULT_BREADTH[jaw][1:]))


SECTIONS = {"cut": bench_cut, "time": bench_time, "number": bench_number, "refine": bench_refine,
            "synth": bench_synth, "breadth": bench_breadth}

if __name__ == "__main__":
    for name in sys.argv[1:] or list(SECTIONS):
        SECTIONS[name]()
