"""Front-end timings and simplification measurements on synthetic arches.

Run: ``nice .venv/bin/python benchmarks/frontend.py [--sizes 50000 100000 200000 400000]``

1. Time of each step (frame, jaw, regions, both simplifications to the default 16k faces,
   back-projection of labels and of 17-class probabilities) at each size, upper jaw, seed 0.
2. Simplification of a 250k-face synthetic arch and of shared scans subdivided to 16× their
   faces (labels follow the faces; without and with 10 µm vertex noise, since the collapse of an
   exactly flat subdivided face costs zero whatever its weight): face density (faces / mm²) per region afterwards, for
   the boundary-aware mode (q = sqrt((w−1)/99)), the uniform mode, raw weights passed straight
   to pymeshlab, and the band kept out of the collapse (only gingiva and teeth selected).
3. Round trip on those meshes: ground truth carried to the simplified mesh and back-projected, area
   accuracy against the original ground truth, both modes, k = 1 and 3.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from toothseg.mesh import Mesh
from toothseg.orient import canonical_frame, detect_jaw
from toothseg.regions import BOUNDARY, GINGIVA, TEETH, rough_regions
from toothseg.simplify import REGION_WEIGHTS, Simplifier, backproject, quality_from_weights, subdivide
from toothseg.synth import make_arch


def _timed(fn, *args, **kw):
    t = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t


def timings(sizes: list[int]) -> None:
    print("| faces | frame | jaw | regions | simplify boundary | simplify uniform | back-project labels k=1 | probabilities k=1 | probabilities k=3 |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n in sizes:
        a = make_arch("upper", n_faces=n, seed=0)
        m = Mesh(a.mesh.vertices, a.mesh.faces)  # fresh caches
        frame, t_frame = _timed(canonical_frame, m)
        mc = frame.apply(m)
        _, t_jaw = _timed(detect_jaw, mc)
        reg, t_reg = _timed(rough_regions, mc)
        sb, t_sb = _timed(Simplifier("boundary").simplify, mc, reg.codes)
        _, t_su = _timed(Simplifier("uniform").simplify, mc)
        labels = np.random.default_rng(0).integers(0, 17, sb.n_faces)
        probs = np.random.default_rng(0).dirichlet(np.ones(17), sb.n_faces)
        backproject(sb, mc, labels)  # build nothing lazily in the timed calls below
        _, t_b1 = _timed(backproject, sb, mc, labels)
        _, t_p1 = _timed(backproject, sb, mc, probs)
        _, t_p3 = _timed(backproject, sb, mc, probs, k=3)
        print(f"| {m.n_faces:,} | {t_frame:.2f} s | {t_jaw:.2f} s | {t_reg:.2f} s | {t_sb:.2f} s | {t_su:.2f} s "
              f"| {t_b1:.2f} s | {t_p1:.2f} s | {t_p3:.2f} s |", flush=True)


def _pymeshlab(mesh: Mesh, target: int, q: np.ndarray | None, selected: np.ndarray | None = None) -> Mesh:
    """The collapse with a given vertex quality and, optionally, only some faces selected."""
    import pymeshlab

    kw = {} if selected is None else {"f_scalar_array": selected.astype(np.float64)}
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=mesh.vertices, face_matrix=mesh.faces, v_scalar_array=q, **kw))
    if selected is not None:
        ms.compute_selection_by_condition_per_face(condselect="fq > 0.5")
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=target, qualityweight=True, preserveboundary=True, preservetopology=True,
        preservenormal=True, optimalplacement=True, planarquadric=True, autoclean=True, selected=selected is not None,
    )
    out = ms.current_mesh()
    return Mesh(out.vertex_matrix(), out.face_matrix())


def _subdivided_shared(name: str, noise: float = 0.0, times: int = 2) -> tuple[Mesh, np.ndarray] | None:
    """A shared scan in its canonical frame, 1-to-4 subdivided ``times`` times (labels follow
    faces), plus seeded Gaussian vertex noise of ``noise`` mm (a raw scan is never exactly flat)."""
    from toothseg.data import find_shared_data
    from toothseg.io import read_scan

    root = find_shared_data()
    if root is None:
        return None
    scan = read_scan(root / name)
    m = canonical_frame(scan.mesh).apply(scan.mesh)
    fine, lab = subdivide(m, times, scan.face_labels)
    v = fine.vertices
    if noise > 0:
        v = v + np.random.default_rng(0).normal(0.0, noise, v.shape)
    return Mesh(v, fine.faces), lab


def simplification(name: str, m: Mesh, labels: np.ndarray, target: int) -> None:
    reg = rough_regions(m)
    codes = reg.codes
    share = [(codes == k).mean() for k in (GINGIVA, TEETH, BOUNDARY)]
    print(f"\n{name}: {m.n_faces:,} faces; regions agree with the labels on "
          f"{m.face_areas[reg.teeth == (labels > 0)].sum() / m.area:.4f} of the area; "
          f"face shares gingiva/teeth/band {share[0]:.3f}/{share[1]:.3f}/{share[2]:.3f} "
          f"({(codes == BOUNDARY).sum():,} band faces); target {target:,}")
    vw = Simplifier().vertex_weights(m, codes)
    variants = {
        "boundary-aware, q = sqrt((w-1)/99), w capped at 100": lambda: Simplifier("boundary", target).simplify(m, codes),
        "uniform": lambda: Simplifier("uniform", target).simplify(m),
        "raw weights 1/20/500 as quality": lambda: _pymeshlab(m, target, vw),
        "band kept out (gingiva+teeth selected), q as above": lambda: _pymeshlab(m, target, quality_from_weights(vw), codes != BOUNDARY),
    }
    print("\n| variant | faces after | area after / before | density gingiva | teeth | band (faces/mm²) | band / gingiva | teeth / gingiva | time |")
    print("|---|---|---|---|---|---|---|---|---|")
    simplified = {}
    for name, fn in variants.items():
        s, t = _timed(fn)
        rc = backproject(m, s, codes)
        d = [(rc == k).sum() / s.face_areas[rc == k].sum() for k in (GINGIVA, TEETH, BOUNDARY)]
        print(f"| {name} | {s.n_faces:,} | {s.area / m.area:.3f} | {d[0]:.2f} | {d[1]:.2f} | {d[2]:.2f} | {d[2] / d[0]:.1f} "
              f"| {d[1] / d[0]:.1f} | {t:.1f} s |", flush=True)
        simplified[name] = s
    print("\n| mode | k | area accuracy of the round trip |")
    print("|---|---|---|")
    for name in ("boundary-aware, q = sqrt((w-1)/99), w capped at 100", "uniform"):
        s = simplified[name]
        carried = backproject(m, s, labels)
        for k in (1, 3):
            back = backproject(s, m, carried, k=k)
            print(f"| {name.split(',')[0]} | {k} | {m.face_areas[back == labels].sum() / m.area:.4f} |")
    print(f"\n(weights {REGION_WEIGHTS}; pymeshlab's factor is 1 + 99 q^2 after rescaling q to [0, 1])")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[50_000, 100_000, 200_000, 400_000])
    ap.add_argument("--round-trip-faces", type=int, default=250_000)
    ap.add_argument("--target", type=int, default=16_000)
    ap.add_argument("--shared", nargs="*", default=["ios3d/001_upper.ply", "msn/015_lower.ply"],
                    help="shared scans to subdivide twice and simplify as well (skipped without ../shared/data)")
    ap.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.01],
                    help="vertex noise (mm, sd) added to the subdivided shared scans, one run each")
    ap.add_argument("--skip-timings", action="store_true")
    args = ap.parse_args()
    if not args.skip_timings:
        timings(args.sizes)
    a = make_arch("upper", n_faces=args.round_trip_faces, seed=1)
    simplification("synthetic upper arch, seed 1", a.mesh, a.labels, args.target)
    for name in args.shared:
        for noise in args.noise:
            case = _subdivided_shared(name, noise)
            if case is not None:
                simplification(f"shared {name}, canonical frame, subdivided 1-to-16, noise {noise} mm", *case, args.target)


if __name__ == "__main__":
    main()
