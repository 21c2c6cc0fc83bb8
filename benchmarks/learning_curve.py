"""How the raw tooth-type accuracy grows with the number of training scans.

Trains the type network of a variant (default ``nn``, the bundled model's) on seeded random
subsets of the shared train split's patients (both jaws of a patient together), each with the
recipe's settings, and reports its raw area-weighted accuracy on the whole val split, per source.
The slope says how far more scans would carry the network (the paper trains on 1,000 scans).
Unlike Fig. 9 of ``paper_tables.py`` (whole variants on growing scan subsets, a fixed number of
training faces per epoch, scored on test), this keeps the recipe's epochs and faces per scan,
draws whole patients and scores on the val split, where model selection is made.

Run: ``nice .venv/bin/python benchmarks/learning_curve.py [--fractions 0.25 0.5 1] [--variant nn]
[--cache /work/cache/features]``. Prints a Markdown table for docs/RESULTS.md.
"""

from __future__ import annotations

import argparse

import numpy as np

from toothseg.data import find_shared_data
from toothseg.nets.augment import FeatureAugmenter
from toothseg.nets.evaluate import evaluate_sets, summarize
from toothseg.nets.predict import NetBundle, load_model
from toothseg.nets.recipe import EPOCHS, FACES_PER_SCAN, VARIANTS, prepare
from toothseg.nets.train import FaceSet, Trainer


def patient_subset(sets: list[FaceSet], fraction: float, seed: int) -> list[FaceSet]:
    """The scans of a seeded random ``fraction`` of the patients (``SOURCE/ID`` of each scan)."""
    patients = sorted({s.name.rsplit("_", 1)[0] for s in sets})
    rng = np.random.default_rng([seed, 15485863])
    keep = set(rng.permutation(patients)[: max(1, round(fraction * len(patients)))])
    return [s for s in sets if s.name.rsplit("_", 1)[0] in keep]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fractions", type=float, nargs="+", default=[0.25, 0.5, 1.0])
    ap.add_argument("--variant", default="nn", choices=[n for n, v in VARIANTS.items() if "type" in v.tasks])
    ap.add_argument("--cache", default=None, help="feature cache directory")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    v = VARIANTS[args.variant]
    normalizer, train, val = prepare(find_shared_data(), args.cache, args.seed)
    teeth = load_model().nets["teeth"]  # only for evaluate_sets' hierarchy; its type column is what counts
    rows = []
    for frac in args.fractions:
        subset = patient_subset(train, frac, args.seed)
        net = Trainer(task="type", arch=v.arch, epochs=EPOCHS["type"], faces_per_scan=FACES_PER_SCAN,
                      balanced=v.balanced, augment=FeatureAugmenter(normalizer), seed=args.seed,
                      log=None).fit(subset, val).net_
        res = {src: m["type"] for src, m in summarize(evaluate_sets(
            NetBundle(args.variant, {"teeth": teeth, "type": net}, normalizer), val)).items()}
        rows.append((len(subset), res))
        print(f"{len(subset)} train scans: val type {res['all']:.4f}", flush=True)
    sources = [s for s in rows[0][1] if s != "all"]
    print(f"| train scans | val type accuracy | {' | '.join(sources)} |  (variant {args.variant}, raw, area-weighted)")
    print("|---|---|" + "---|" * len(sources))
    for n, res in rows:
        print(f"| {n} | {res['all']:.4f} | " + " | ".join(f"{res[s]:.4f}" for s in sources) + " |")


if __name__ == "__main__":
    main()
