"""The whole-arch numbering (toothseg.numbering) on real scans: identification, jaw,
missing teeth.

Runs the pipeline once per scan of the chosen splits with the jaw detected, records what
:meth:`toothseg.numbering.ArchModel.number` receives (instances and type probabilities on the
networks' mesh, the geometric jaw prior), then scores on the full scans:

* ``numbering``: FDI identification (pooled over teeth and mean per scan), area accuracy, jaw
  right, without refinement (the 16k-face shared scans barely need it), per split and source;
* ``missing``: each scan again with one ground-truth tooth removed at the numbering stage
  (its instance(s) made gingiva, the gap left open), every tooth of every scan in turn;
  identification of the remaining teeth per FDI position (type 1..8);
* ``real-missing``: the scans with fewer than 14 teeth, listed with their result;
* ``--synthetic``: synthetic arches with one tooth missing (every position, both jaws), end to end.

``--arch DIR_OR_JSON`` numbers with another chain model; ``--hold-out SOURCE ...`` fits, per
source, the chain model on the train split of the other sources and scores only that source's
scans (source transfer of the numbering's statistics; the networks stay the bundled ones). ``--turned``: the orientation
made to return every frame upside down, to count the scans the pipeline turns over (and score them).

    nice .venv/bin/python benchmarks/numbering.py --splits val test [--arch FILE | --hold-out SOURCE ...] \\
        [--limit N] [--skip-missing] [--cache RUNS.pkl]
"""

from __future__ import annotations

import argparse
import pickle
from collections import defaultdict
from pathlib import Path

import numpy as np
from rich.progress import track

from toothseg import numbering, pipeline
from toothseg.data import SharedDataset, find_shared_data
from toothseg.fdi import tooth_type
from toothseg.metrics import face_accuracy, tooth_overlaps
from toothseg.numbering import ArchModel, fit_arch_model, load_arch_model
from toothseg.orient import Frame
from toothseg.simplify import backproject


def record(splits: list[str], limit: int | None, turned: bool = False) -> list[dict]:
    """Per scan: the item, its full canonical mesh and the numbering's inputs; with ``turned`` the
    orientation returns every frame upside down (the pipeline must notice and turn it over)."""
    seen: list[tuple] = []
    original = numbering.ArchModel.number
    frame = pipeline.canonical_frame
    if turned:
        pipeline.canonical_frame = lambda m: Frame(np.diag([-1.0, 1.0, -1.0, 1.0]) @ frame(m).matrix, "intraoral")

    def spy(self, mesh, inst, type_probs, jaw_prior=None, jaw=None, crowns=None):
        seen.append((mesh, np.asarray(inst).copy(), np.asarray(type_probs), jaw_prior))
        return original(self, mesh, inst, type_probs, jaw_prior=jaw_prior, jaw=jaw, crowns=crowns)

    numbering.ArchModel.number = spy
    try:
        seg = pipeline.Segmenter(refine=False)
        items = list(SharedDataset(find_shared_data(), split=splits))[:limit]
        out = []
        for item in track(items, description=f"pipeline on {len(items)} scans"):
            res = seg.segment(item.mesh)
            out.append({"item": item, "full": res.frame.apply(item.mesh), "inputs": seen[-1],
                        "turned": any("occlusal direction reversed" in r for r in res.repairs)})
    finally:
        numbering.ArchModel.number = original
        pipeline.canonical_frame = frame
    return out


def score(run: dict, model: ArchModel, inst: np.ndarray | None = None, drop: int | None = None,
          no_prior: bool = False) -> dict:
    """Number one recorded scan (optionally with other instances) and score it on the full scan;
    ``drop``: a ground-truth tooth removed, not counted; ``no_prior``: the jaw from the teeth alone."""
    small, rec_inst, probs, prior = run["inputs"]
    prior = 0.5 if no_prior else prior
    item, full = run["item"], run["full"]
    num = model.number(small, rec_inst if inst is None else inst, probs, jaw_prior=prior)
    labels = backproject(small, full, num.labels) if small.n_faces != full.n_faces else num.labels
    gt = np.where(item.labels == drop, 0, item.labels) if drop else item.labels
    teeth = [t for t in tooth_overlaps(full, labels, gt).values() if t["in_gt"]]
    ok = [bool(t["identified"]) for t in teeth]
    return {"acc": face_accuracy(full, labels, gt), "n": len(ok), "k": sum(ok), "jaw_ok": num.jaw == item.jaw,
            "conf": num.confidence}


def _ident(rows: list[dict]) -> str:
    k, n = sum(r["k"] for r in rows), sum(r["n"] for r in rows)
    return f"{k}/{n} = {k / max(n, 1):.4f} | {np.mean([r['k'] / max(r['n'], 1) for r in rows]):.4f}"


def table_numbering(runs: list[dict], model: ArchModel, no_prior: bool = False) -> list[dict]:
    rows = []
    for run in runs:
        it = run["item"]
        rows.append({"name": it.name, "split": it.split, "source": it.source, **score(run, model, no_prior=no_prior)})
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["split"], r["source"])].append(r)
        groups[(r["split"], "all")].append(r)
    print("| split | source | scans | FDI identification, pooled | per scan | area accuracy | jaw right | scans all right |")
    print("|---|---|---|---|---|---|---|---|")
    for (split, source), rr in sorted(groups.items()):
        print(f"| {split} | {source} | {len(rr)} | {_ident(rr)} | {np.mean([r['acc'] for r in rr]):.4f} | "
              f"{sum(r['jaw_ok'] for r in rr)}/{len(rr)} | {sum(r['k'] == r['n'] for r in rr)}/{len(rr)} |")
    bad = [f"{r['name']} ({r['k']}/{r['n']}{', jaw wrong' if not r['jaw_ok'] else ''}, conf {r['conf']:.2f})"
           for r in rows if r["k"] < r["n"]]
    print("\nscans with a numbering error:", "; ".join(bad) or "none")
    return rows


def table_missing(runs: list[dict], model: ArchModel) -> None:
    by_type: dict[int, list[dict]] = defaultdict(list)
    for run in track(runs, description="one tooth removed"):
        small, inst, _, _ = run["inputs"]
        gt_small = backproject(run["full"], small, run["item"].labels) if small.n_faces != run["full"].n_faces \
            else run["item"].labels
        for fdi in np.unique(gt_small[gt_small > 0]):
            share = np.bincount(inst[gt_small == fdi], minlength=inst.max() + 1)
            gone = [i for i in np.flatnonzero(share) if i and share[i] > 0.5 * (inst == i).sum()]
            by_type[int(tooth_type(fdi))].append(score(run, model, np.where(np.isin(inst, gone), 0, inst), int(fdi)))
    print("\n| tooth removed (type) | cases | identification of the others, pooled | per scan | scans all right |")
    print("|---|---|---|---|---|")
    allrows = []
    for t in sorted(by_type):
        rr = by_type[t]
        allrows += rr
        print(f"| {t} | {len(rr)} | {_ident(rr)} | {sum(r['k'] == r['n'] for r in rr)}/{len(rr)} |")
    print(f"| all | {len(allrows)} | {_ident(allrows)} | {sum(r['k'] == r['n'] for r in allrows)}/{len(allrows)} |")


def table_real_missing(rows: list[dict]) -> None:
    ds = {e.file: e for e in SharedDataset(find_shared_data()).entries}
    print("\n| scan with < 14 teeth | teeth | identified |\n|---|---|---|")
    for r in rows:
        e = ds[r["name"]]
        if len(e.teeth) < 14:
            print(f"| {r['name']} | {' '.join(map(str, e.teeth))} | {r['k']}/{r['n']} |")


def table_synthetic(seed: int) -> None:
    """Synthetic arches (12k faces, no third molars) with one tooth missing, every position, both
    jaws, segmented end to end with the bundled model (the jaw detected)."""
    from toothseg.fdi import jaw_labels
    from toothseg.synth import make_arch

    seg = pipeline.Segmenter()
    print("\n| synthetic arch, tooth missing | jaw right | identification |\n|---|---|---|")
    k_all = n_all = 0
    for jaw in ("upper", "lower"):
        for fdi in track([f for f in jaw_labels(jaw) if f % 10 != 8], description=f"synthetic {jaw}"):
            a = make_arch(jaw, n_faces=12000, seed=seed, missing=(fdi,))
            res = seg.segment(a.mesh)
            gt = [t for t in tooth_overlaps(a.mesh, res.labels, a.labels).values() if t["in_gt"]]
            k, n = sum(bool(t["identified"]) for t in gt), len(gt)
            k_all, n_all = k_all + k, n_all + n
            print(f"| {jaw} {fdi} | {res.jaw == jaw} | {k}/{n} |")
    print(f"| all | | {k_all}/{n_all} = {k_all / n_all:.4f} |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--splits", nargs="+", default=["val", "test"])
    ap.add_argument("--arch", type=Path, default=None, help="chain model: a model folder or an arch JSON")
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--hold-out", nargs="+", default=[],
                    help="per source: fit the chain model without it (train split of the others), score only it")
    ap.add_argument("--skip-missing", action="store_true")
    ap.add_argument("--cache", type=Path, default=None,
                    help="pickle of the recorded runs: written if missing, read if there (same splits and options)")
    ap.add_argument("--synthetic", action="store_true", help="only the synthetic missing-tooth table")
    ap.add_argument("--turned", action="store_true",
                    help="every frame returned upside down by the orientation: how many the pipeline turns over")
    args = ap.parse_args()
    if args.synthetic:
        table_synthetic(seed=3)
        return
    if args.cache is not None and args.cache.is_file():
        runs = pickle.loads(args.cache.read_bytes())
    else:
        runs = record(args.splits, args.limit, args.turned)
        if args.cache is not None:
            args.cache.write_bytes(pickle.dumps(runs))
    if args.turned:
        print(f"turned over by the pipeline: {sum(r['turned'] for r in runs)}/{len(runs)} scans")
    if args.hold_out:
        sources = sorted({e.source for e in SharedDataset(find_shared_data()).entries})
        for held in args.hold_out:
            others = [s for s in sources if s != held]
            model = fit_arch_model(find_shared_data(), "train", sources=others)
            print(f"\n### chain model fitted on the train split of {', '.join(others)}; scored on {held}\n")
            table_numbering([r for r in runs if r["item"].source == held], model)
            print("\nthe same, the jaw from the teeth alone (no geometric prior):")
            table_numbering([r for r in runs if r["item"].source == held], model, no_prior=True)
        return
    model = ArchModel.load(args.arch) if args.arch and args.arch.suffix == ".json" else load_arch_model(args.arch)
    rows = table_numbering(runs, model)
    table_real_missing(rows)
    if not args.skip_missing:
        table_missing(runs, model)


if __name__ == "__main__":
    main()
