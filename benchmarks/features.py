"""Feature timings per block (Sec. 4.2) and invariance errors.

Run: ``nice .venv/bin/python benchmarks/features.py [--repeat 3]``

1. Seconds per block (median of ``--repeat`` runs after one warm-up run that loads the numba
   cache) of :func:`toothseg.features.compute_features` on: a 16k-face shared scan
   (``ios3d/001_lower.ply``, canonical frame) and a synthetic 16k arch; at 40k faces a synthetic
   arch (``make_arch("upper", 40000)``) and a shared 10k scan (``msn/006_lower.ply``) after one
   1-to-4 midpoint subdivision. Shared scans are skipped when ``../shared/data`` is absent.
2. Per-block resolution error (mean over the block's columns of median |a - b| /
   (std(a) + 5 % mean|a|), as in ``tests/test_features.py``): the test's bumpy torus at 4k vs 8k
   faces (nearest-face matching) and the shared 16k scan vs its 4x subdivision (children averaged).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from toothseg.features import block_slices, compute_features
from toothseg.features.batch import canonical_mesh
from toothseg.mesh import Mesh
from toothseg.synth import make_arch

REPO = Path(__file__).resolve().parents[1]
SHARED = (REPO / "../shared/data").resolve()
STAGES = ("sample", "CUR+PCA+SC+SI", "AGD", "SDF+DMS", "COORD")


def _subdivided(mesh: Mesh) -> Mesh:
    v, f = trimesh.remesh.subdivide(mesh.vertices, mesh.faces)
    return Mesh(v, f)


def _cases() -> list[tuple[str, Mesh]]:
    cases = []
    if (SHARED / "manifest.csv").is_file():
        cases.append(("shared ios3d/001_lower", canonical_mesh(SHARED / "ios3d/001_lower.ply")))
    cases.append(("synthetic upper 16k", make_arch("upper", n_faces=16000, seed=0).mesh))
    cases.append(("synthetic upper 40k", make_arch("upper", n_faces=40000, seed=0).mesh))
    if (SHARED / "manifest.csv").is_file():
        cases.append(("shared msn/006_lower subdivided", _subdivided(canonical_mesh(SHARED / "msn/006_lower.ply"))))
    return cases


def timings(repeat: int) -> None:
    print("| mesh | faces | " + " | ".join(STAGES) + " | total |")
    print("|---|---|" + "---|" * (len(STAGES) + 1))
    for name, mesh in _cases():
        compute_features(Mesh(mesh.vertices, mesh.faces))  # warm-up: numba cache, imports
        runs = []
        for _ in range(repeat):
            t: dict[str, float] = {}
            t0 = time.perf_counter()
            compute_features(Mesh(mesh.vertices, mesh.faces), t)  # fresh Mesh: no cached normals etc.
            t["total"] = time.perf_counter() - t0
            runs.append(t)
        med = {k: statistics.median(r[k] for r in runs) for k in (*STAGES, "total")}
        cells = " | ".join(f"{med[k]:.2f}" for k in (*STAGES, "total"))
        print(f"| {name} | {mesh.n_faces:,} | {cells} |", flush=True)


def _errors(a: np.ndarray, b: np.ndarray) -> str:
    out = []
    for name, sl in block_slices().items():
        x, y = a[:, sl].astype(np.float64), b[:, sl].astype(np.float64)
        scale = x.std(axis=0) + 0.05 * np.abs(x).mean(axis=0) + 1e-9
        out.append(f"{np.mean(np.median(np.abs(x - y), axis=0) / scale):.3f}")
    return " | ".join(out)


def invariance() -> None:
    sys.path.insert(0, str(REPO / "tests"))
    from test_features import bumpy_torus

    print("\n| pair | " + " | ".join(block_slices()) + " |")
    print("|---|" + "---|" * len(block_slices()))
    coarse, fine = bumpy_torus(80, 26), bumpy_torus(113, 37)
    _, nn = cKDTree(fine.face_centroids).query(coarse.face_centroids)
    print(f"| torus {coarse.n_faces} vs {fine.n_faces} faces | "
          f"{_errors(compute_features(coarse), compute_features(fine)[nn])} |", flush=True)
    if (SHARED / "manifest.csv").is_file():
        m = canonical_mesh(SHARED / "ios3d/001_lower.ply")
        f4 = compute_features(_subdivided(m)).reshape(m.n_faces, 4, -1).mean(axis=1)
        print(f"| ios3d/001_lower 16k vs 4x subdivided | {_errors(compute_features(m), f4)} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    timings(args.repeat)
    invariance()


if __name__ == "__main__":
    main()
