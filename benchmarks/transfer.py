"""Source transfer: train without a source, score that source.

For every source of the manifest (or ``--sources``): the ``nn`` recipe (or ``--variant two-level``) is trained and selected
on the train and val splits of the *other* sources (``toothseg train --sources ...``, the
numbering's arch model fitted on the same scans), and the whole pipeline is scored on the
held-out source's val + test scans, which no part of that model has seen. Beside it, the
in-source numbers: the model trained on every source with the same budget (the bundled model
for the default budget, whose recipe it is; ``OUT/all-sources`` for ``--quick``, ``--augment`` or ``--no-feature-augment``;
``--in-source-model`` to give one) on the same source's test split, and on its val + test (val
was that model's selection split: not held out). One Markdown table per metric: area accuracy (Eq. 12),
teeth/gingiva, mean tooth IoU, FDI identification (pooled over teeth) and median DCD.

Budgets: ``--quick`` (2 epochs per net, 500 faces per scan and epoch) for iterating on the
recipe; the default is the bundled model's recipe. ``--augment trim`` (or ``density``) adds
:mod:`toothseg.nets.meshaug`'s variants of every train scan to every model trained here;
``--no-feature-augment`` trains them without the feature-space augmentation (its ablation). Models are written to ``OUT/without-SOURCE``
and reused when their ``meta.json`` has the same training command; ``--resume`` continues stopped trainings from
their checkpoints (a long one can be spread over several runs), ``--train-only`` trains the held-out models and stops
(``benchmarks/peers/compare.py`` scores them).

``--drop-blocks B...`` trains the face networks without those feature blocks (e.g. COORD); ``--crown-epochs N`` trains the crown network per
held-out source too (in ``OUT/../crowns/without-SOURCE``, shared by the recipes run beside each other), so that no
learned stage but the review model has seen the held-out source.

Run: ``nice .venv/bin/python benchmarks/transfer.py --out /work/runs/transfer --cache /work/cache/features``
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from segment import COUNTS, accuracy
from toothseg.data import SharedDataset, find_shared_data, read_manifest
from toothseg.io.atomic import write_text_atomic
from toothseg.crowns import CROWN_FILE, fit_crown_model
from toothseg.nets.recipe import train_variant
from toothseg.numbering import ARCH_FILE, fit_arch_model
from toothseg.pipeline import Segmenter

QUICK = {"epochs": 2, "faces_per_scan": 500}
FULL = {"epochs": None, "faces_per_scan": 1500}
METRICS = {  # name → how one group of per-scan rows becomes one number
    "area accuracy": lambda rs: np.mean([r["refined"] for r in rs]),
    "teeth/gingiva": lambda rs: np.mean([r["teeth_gingiva_accuracy"] for r in rs]),
    "mean tooth IoU": lambda rs: np.mean([r["mean_iou"] for r in rs]),
    "FDI identification (pooled)": lambda rs: 1 - sum(sum(r[k] for k in COUNTS[1:]) for r in rs)
    / max(1, sum(r["n_gt_teeth"] for r in rs)),
    "DCD mm (median)": lambda rs: np.median([r["dcd_mean"] for r in rs]),
    "jaw right": lambda rs: np.mean([r["jaw_ok"] for r in rs]),
}


def trained_model(root: Path, model: Path, sources: list[str], budget: dict, cache: str | None, seed: int,
                  augment: list[str], variant: str = "nn", feature_augment: bool = True, resume: bool = False,
                  drop_blocks: Sequence[str] = (), crowns: Path | None = None) -> Path:
    """The ``variant`` model trained on ``sources`` only, with the mesh-level ``augment`` variants
    (reused when already trained with this command; ``resume``: a stopped training continues from its checkpoints);
    ``drop_blocks``: without these feature blocks (e.g. COORD); ``crowns``: a folder whose crown network (trained on the same
    sources, :func:`trained_crowns`) is copied in."""
    opts = ["--data", str(root), "--out", str(model), "--variant", variant,
            "--faces-per-scan", str(budget["faces_per_scan"]), "--seed", str(seed), "--sources", *sources]
    opts += ["--epochs", str(budget["epochs"])] if budget["epochs"] is not None else []
    opts += ["--augment", *augment] if augment else []
    opts += [] if feature_augment else ["--no-feature-augment"]
    opts += ["--drop-blocks", *drop_blocks] if drop_blocks else []
    command = "toothseg train " + shlex.join(opts)
    meta = model / "meta.json"
    if not (meta.is_file() and (model / ARCH_FILE).is_file() and json.loads(meta.read_text()).get("training_command") == command):
        train_variant(root, model, variant=variant, cache_dir=cache, epochs=budget["epochs"],
                      faces_per_scan=budget["faces_per_scan"], seed=seed, command=command, sources=sources,
                      augment=augment, feature_augment=feature_augment, resume=resume, drop_blocks=drop_blocks)
        fit_arch_model(root, sources=sources, atypical="atypical" in augment, seed=seed).save(model / ARCH_FILE)
    if crowns is not None:
        for name in (CROWN_FILE, "crowns.json"):
            shutil.copy2(crowns / name, model / name)
    return model


def trained_crowns(root: Path, folder: Path, sources: list[str], epochs: int, seed: int) -> Path:
    """The crown network trained and selected on ``sources`` only (the ground truth's crowns, so one for
    every face-network recipe), reused when ``folder`` holds one of these sources and epochs."""
    done = folder / "crowns.json"
    key = {"sources": sorted(sources), "epochs": epochs}
    if not (done.is_file() and json.loads(done.read_text()).get("transfer") == key):
        fit_crown_model(root, sources=sources, epochs=epochs, seed=seed).save(folder, meta={"transfer": key})
    return folder


def table(metric: str, groups: dict[str, dict[str, list[dict]]]) -> str:
    """One metric: a row per source, a column per condition."""
    conds = ["in-source test", "in-source val+test", "held-out val+test"]
    out = [f"| {metric} | scans (test / val+test) | " + " | ".join(conds) + " |", "|---|---|" + "---|" * len(conds)]
    for src, g in groups.items():
        cells = [f"{METRICS[metric](g[c]):.4f}" if g.get(c) else "" for c in conds]
        out.append(f"| {src} | {len(g.get('in-source test', []))} / {len(g.get('held-out val+test', []))} | "
                   + " | ".join(cells) + " |")
    return "\n".join(out)


def recipes_table(runs: list[Path]) -> str:
    """One row per run folder (its ``transfer.json``) and source, pooled last: held-out val + test,
    and in-source val + test after a slash, for teeth/gingiva, mean IoU and identification."""
    names = ["teeth/gingiva", "mean tooth IoU", "FDI identification (pooled)", "area accuracy"]
    out = ["| run | source | " + " | ".join(f"{n} held out / in source" for n in names) + " |", "|---|---|" + "---|" * len(names)]
    for run in runs:
        groups = json.loads((run / "transfer.json").read_text())["groups"]
        groups["all (pooled)"] = {c: [r for g in groups.values() for r in g[c]] for c in next(iter(groups.values()))}
        for src, g in groups.items():
            cells = [f"{METRICS[n](g['held-out val+test']):.4f} / {METRICS[n](g['in-source val+test']):.4f}" for n in names]
            out.append(f"| {run.name} | {src} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None, help="shared data folder (default: ../shared/data)")
    ap.add_argument("--out", type=Path, default=None, help="folder for the held-out models and transfer.json")
    ap.add_argument("--sources", nargs="+", default=None, help="sources to hold out (default: every one)")
    ap.add_argument("--quick", action="store_true", help="short training (2 epochs, 500 faces per scan)")
    ap.add_argument("--cache", default=None, help="feature cache folder")
    ap.add_argument("--in-source-model", default=None,
                    help="model trained on every source (default: the bundled one; with --quick, trained here)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--augment", nargs="+", default=[], help="mesh-level augmentations (toothseg train --augment)")
    ap.add_argument("--no-feature-augment", action="store_true", help="the feature-space augmentation's ablation")
    ap.add_argument("--variant", default="nn", choices=["nn", "two-level"],
                    help="recipe (toothseg train --variant); the in-source model is the bundled one of that name "
                         "(the bundled two-level was trained on the 130 ios3d + msn train scans, before teeth3ds16k's)")
    ap.add_argument("--resume", action="store_true", help="continue stopped held-out trainings from their checkpoints")
    ap.add_argument("--drop-blocks", nargs="+", default=[], metavar="BLOCK",
                    help="face networks without these feature blocks (toothseg train --drop-blocks)")
    ap.add_argument("--crown-epochs", type=int, default=0,
                    help="also train the crown network per held-out source for this many epochs (0: the held-out "
                         "models read the bundled crown network, which has seen every source)")
    ap.add_argument("--train-only", action="store_true",
                    help="train the held-out models and stop (for benchmarks/peers/compare.py, which scores them)")
    ap.add_argument("--recipes", nargs="+", type=Path, default=None, metavar="OUT",
                    help="only print one table comparing earlier runs' OUT/transfer.json (recipes side by side)")
    args = ap.parse_args()
    if args.recipes:
        print(recipes_table(args.recipes))
        return
    root = args.data or find_shared_data()
    if root is None or args.out is None:
        raise SystemExit("needs --out and the shared data (../shared/data or TOOTHSEG_DATA)")
    every = sorted({e.source for e in read_manifest(root)})
    budget = QUICK if args.quick else FULL

    def train(folder: str, sources: list[str], crowns: Path | None = None) -> Path:
        return trained_model(root, args.out / folder, sources, budget, args.cache, args.seed, args.augment,
                             args.variant, not args.no_feature_augment, args.resume, args.drop_blocks, crowns)

    def held_out(src: str) -> Path:
        rest = [s for s in every if s != src]
        crowns = (trained_crowns(root, args.out.parent / "crowns" / f"without-{src}", rest, args.crown_epochs, args.seed)
                  if args.crown_epochs else None)
        return train(f"without-{src}", rest, crowns)

    if args.train_only:
        for src in args.sources or every:
            print(held_out(src))
        return
    in_model = args.in_source_model or (None if args.variant == "nn" else args.variant)
    changed = bool(args.augment) or args.no_feature_augment or bool(args.drop_blocks)  # the recipe changed: its in-source twin
    if args.in_source_model is None and (args.quick or changed):
        in_model = train("all-sources", every)
    in_source = Segmenter(model=in_model)
    groups: dict[str, dict[str, list[dict]]] = {}
    for src in args.sources or every:
        model = held_out(src)
        items = SharedDataset(root, split=["val", "test"], source=src)
        held = accuracy(root, [], Segmenter(model=model), items=items)["rows"]
        ins = accuracy(root, [], in_source, items=items)["rows"]
        groups[src] = {"held-out val+test": held, "in-source val+test": ins,
                       "in-source test": [r for r in ins if r["split"] == "test"]}
        args.out.mkdir(parents=True, exist_ok=True)
        write_text_atomic(args.out / "transfer.json", json.dumps({"budget": budget, "groups": groups}, indent=1, default=float))
    pooled = {c: [r for g in groups.values() for r in g[c]] for c in next(iter(groups.values()))}
    groups["all (pooled)"] = pooled
    for metric in METRICS:
        print(table(metric, groups) + "\n")


if __name__ == "__main__":
    main()
