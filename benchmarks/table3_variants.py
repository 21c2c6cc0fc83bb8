"""Table 3: train the network variants on the same features and scans and report their raw
(pre-optimisation) area-weighted val accuracy per source.

Loads the features once and trains each variant with :func:`toothseg.nets.recipe.train_variant`
(the same code as ``toothseg train --variant V``), writing ``OUT/V/`` model directories. Usage::

    python benchmarks/table3_variants.py --data ../shared/data --cache CACHE --out OUT \\
        [--variants guo guo-coord wlf nn] [--epochs 2] [--faces-per-scan 1000]
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

from toothseg.nets.recipe import VARIANTS, prepare, train_variant


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--variants", nargs="+", default=["guo", "guo-coord", "wlf", "nn"], choices=list(VARIANTS))
    ap.add_argument("--epochs", type=int, default=None)
    ap.add_argument("--faces-per-scan", type=int, default=1500)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    command = "python benchmarks/table3_variants.py " + shlex.join(sys.argv[1:])
    t0 = time.perf_counter()
    prepared = prepare(args.data, args.cache, args.seed)
    print(f"features loaded in {time.perf_counter() - t0:.0f}s", flush=True)
    results = {}
    for v in args.variants:
        bundle = train_variant(
            args.data, args.out / v, variant=v, epochs=args.epochs, faces_per_scan=args.faces_per_scan,
            seed=args.seed, command=command, prepared=prepared,
        )
        results[v] = {"val": bundle.meta["val"], "training": {t: {k: x for k, x in d.items() if k != "history"}
                                                             for t, d in bundle.meta["training"].items()},
                      "network_seconds_per_16k_faces": bundle.meta["network_seconds_per_16k_faces"]}
        (args.out / "table3.json").write_text(json.dumps(results, indent=2) + "\n")
        print(json.dumps({v: results[v]["val"]["all"]}), flush=True)


if __name__ == "__main__":
    main()
