"""Joined crowns at the numbering stage: are two touching teeth made one instance told apart again?

Runs the pipeline once per val + test scan and records what :func:`toothseg.numbering.number_teeth` receives
(the type labelling on the networks' mesh, the type probabilities, the jaw prior, the crown network). Then,
for every pair of adjacent teeth of one side that the scan's own result identifies and whose labelled faces
touch, the two are given one type and numbered again:

* ``adjacent``: incisors, canine and premolar, premolars, premolar and molar, molars, each pair typed as its
  larger tooth;
* ``premolars as a molar``: the two premolars of a side typed as a first molar (a joined pair within a
  molar's breadth, which the sticky split's test passes: what was seen on other labs' scans).

Scored: the pairs whose two teeth are both identified (the label of most of each tooth's area its number)
and the pairs after which the whole scan is still right, with the sticky split alone (section 4.4) and
with the crown network judging the cuts of joined crowns (:func:`toothseg.crowns.split_merged`). Beside it,
the crown network's reading of a cut (:func:`toothseg.crowns.cut_log_ratio`, > 0: two crowns likelier than one)
of every real first and second molar and of every joined premolar pair the sticky split leaves whole.

Run: ``TOOTHSEG_DATA=../shared/data nice .venv/bin/python benchmarks/merges.py [--limit N]``
"""

from __future__ import annotations

import argparse

import numpy as np
from rich.progress import track

from toothseg import pipeline
from toothseg.crowns import cut_log_ratio
from toothseg.data import SharedDataset, find_shared_data
from toothseg.simplify import nearest_faces
from toothseg.teeth import segment_instances

ADJACENT = ((1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (6, 7))


def record(items: list) -> list[dict]:
    """Per scan: the numbering stage's inputs and the ground truth on the networks' mesh."""
    seen: dict = {}
    original = pipeline.number_teeth

    def spy(model, mesh, types, p_type, jaw_prior=None, jaw=None, crowns=None):
        seen.update(model=model, mesh=mesh, types=types, p_type=p_type, jaw_prior=jaw_prior, jaw=jaw, crowns=crowns)
        return original(model, mesh, types, p_type, jaw_prior=jaw_prior, jaw=jaw, crowns=crowns)

    runs = []
    seg = pipeline.Segmenter()
    pipeline.number_teeth = spy
    try:
        for item in track(items, description=f"segmenting {len(items)} scans"):
            res = seg.segment(item.mesh)
            near = nearest_faces(res.frame.apply(item.mesh), seen["mesh"])
            runs.append(dict(seen, gt=np.asarray(item.labels)[near], result_jaw=res.jaw))
    finally:
        pipeline.number_teeth = original
    return runs


def identified(run: dict, labels: np.ndarray, tooth: int) -> bool:
    """Is most of ``tooth``'s area labelled ``tooth``?"""
    own = run["gt"] == tooth
    return bool(np.bincount(labels[own], weights=run["mesh"].face_areas[own], minlength=49).argmax() == tooth)


def joined(run: dict) -> list[tuple[str, int, int, np.ndarray]]:
    """The cases of one scan: (kind, tooth, tooth, the type labelling with both given one type)."""
    gt, types, fa = run["gt"], run["types"], run["mesh"].face_adjacency
    area = run["mesh"].face_areas
    present = set(np.unique(gt[gt > 0]).tolist())
    out = []
    for q in sorted({t // 10 for t in present}):
        for a, b in ADJACENT:
            t1, t2 = 10 * q + a, 10 * q + b
            if not {t1, t2} <= present:
                continue
            s1, s2 = (gt == t1) & (types > 0), (gt == t2) & (types > 0)
            if ((s1[fa[:, 0]] & s2[fa[:, 1]]) | (s2[fa[:, 0]] & s1[fa[:, 1]])).sum() < 3:
                continue  # not touching: giving them one type would not join them
            big = s1 if area[s1].sum() >= area[s2].sum() else s2
            kinds = [("adjacent", int(np.bincount(types[big], weights=area[big]).argmax()))]
            if (a, b) == (4, 5):
                kinds.append(("premolars as a molar", 6))
            for kind, t in kinds:
                new = types.copy()
                new[s1 | s2] = t
                out.append((kind, t1, t2, new))
    return out


def holder(run: dict, inst: np.ndarray, faces: np.ndarray) -> int:
    """The instance holding most of ``faces``' area (0 if gingiva, or if it holds under 90 % of them)."""
    area = run["mesh"].face_areas
    share = np.bincount(inst[faces], weights=area[faces])
    i = int(share.argmax())
    return i if share[i] >= 0.9 * area[faces].sum() else 0


def readings(run: dict) -> dict[str, list[float]]:
    """:func:`cut_log_ratio` of the scan's real first and second molars and of its joined premolar pairs."""
    out: dict[str, list[float]] = {"first and second molars": [], "premolars as a molar": []}
    mesh, gt, jaw = run["mesh"], run["gt"], run["result_jaw"]
    inst = segment_instances(mesh, run["types"], run["p_type"], jaw)
    for t in np.unique(gt[(gt > 0) & np.isin(gt % 10, (6, 7))]):
        if i := holder(run, inst, gt == t):
            out["first and second molars"].append(cut_log_ratio(run["crowns"], mesh, inst, i)[0])
    for kind, t1, t2, types in joined(run):
        if kind == "premolars as a molar":
            both = segment_instances(mesh, types, run["p_type"], jaw)
            if i := holder(run, both, np.isin(gt, (t1, t2)) & (types > 0)):
                out[kind].append(cut_log_ratio(run["crowns"], mesh, both, i)[0])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--splits", nargs="+", default=["val", "test"])
    ap.add_argument("--limit", type=int, default=None)
    a = ap.parse_args()
    items = list(SharedDataset(find_shared_data(), split=a.splits))[:a.limit]
    counts: dict[tuple[str, bool], np.ndarray] = {}
    ratios: dict[str, list[float]] = {}
    for run in record(items):
        for k, v in readings(run).items():
            ratios.setdefault(k, []).extend(v)
        args = (run["model"], run["mesh"])
        kw = dict(jaw_prior=run["jaw_prior"], jaw=run["jaw"], crowns=run["crowns"])
        base = pipeline.number_teeth(*args, run["types"], run["p_type"], **kw).labels
        right = [t for t in np.unique(run["gt"][run["gt"] > 0]) if identified(run, base, t)]
        for kind, t1, t2, types in joined(run):
            if not (t1 in right and t2 in right):
                continue
            for by_crowns in (False, True):
                lab = pipeline.number_teeth(*args, types, run["p_type"], **kw, split_by_crowns=by_crowns).labels
                c = counts.setdefault((kind, by_crowns), np.zeros(3, dtype=np.int64))
                c += [1, identified(run, lab, t1) and identified(run, lab, t2),
                      all(identified(run, lab, t) for t in right)]
    print("| joined | pairs | both identified: sticky split alone | with the crown network | scan still right: "
          "sticky split alone | with the crown network |\n|---|---|---|---|---|---|")
    for kind in ("adjacent", "premolars as a molar"):
        alone, crowns = counts.get((kind, False)), counts.get((kind, True))
        if alone is None:
            continue
        n = alone[0]
        print(f"| {kind} | {n} | {alone[1]} = {100 * alone[1] / n:.1f} % | {crowns[1]} = {100 * crowns[1] / n:.1f} % | "
              f"{alone[2]} = {100 * alone[2] / n:.1f} % | {crowns[2]} = {100 * crowns[2] / n:.1f} % |")
    print("\n| the crown network's reading of a cut | cuts | cut (log-ratio > 0) | log-ratio: max | 95th percentile "
          "| median | 5th percentile |\n|---|---|---|---|---|---|---|")
    for k, v in ratios.items():
        r = np.array([x for x in v if np.isfinite(x)])
        q = np.percentile(r, [95, 50, 5]) if len(r) else [np.nan] * 3
        print(f"| {k} | {len(v)} | {(r > 0).sum()} | {r.max() if len(r) else np.nan:+.2f} | {q[0]:+.2f} | {q[1]:+.2f} "
              f"| {q[2]:+.2f} |")


if __name__ == "__main__":
    main()
