"""Network inference time per scan: ``predict_proba`` of the bundled model (TGCNN + TTCNN) on a
16,000-face scan with its features given (feature extraction is timed by the features' own
benchmark). Usage: ``python benchmarks/bench_nets.py [--faces 16000] [--repeat 3]``."""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from toothseg.nets import load_model, predict_proba
from toothseg.synth import make_arch


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--faces", type=int, default=16000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    model = load_model()
    mesh = make_arch(jaw="upper", n_faces=args.faces, seed=0).mesh
    feats = np.random.default_rng(0).normal(size=(mesh.n_faces, 600)).astype(np.float32)
    predict_proba(model, mesh, feats)  # warm-up
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        predict_proba(model, mesh, feats)
        times.append(time.perf_counter() - t0)
    print(f"{mesh.n_faces} faces, {torch.get_num_threads()} threads: predict_proba (both nets) "
          f"median {np.median(times):.2f}s, min {min(times):.2f}s over {args.repeat} runs")


if __name__ == "__main__":
    main()
