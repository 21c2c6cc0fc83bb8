"""The review flag on end-to-end cases: which scans hold a tooth not identified, cross-fitted by source.

Cases: what ``benchmarks/segment.py --json`` (whole scans), ``benchmarks/atypical.py --json`` (closed
extraction spaces, missing teeth) and ``benchmarks/partial.py --dump`` (quadrants, segments, runs) wrote,
each run through the whole pipeline with the bundled networks; each case carries the review model's
signals (:func:`toothseg.doubt.scan_signals`) and whether some ground-truth tooth of it was not
identified. :class:`toothseg.doubt.ReviewModel` is cross-fitted over patients (5 folds) and over sources
(each held out in turn, the threshold chosen on the other two: a user's scanner is in none of them);
recall and false alarms per held-out source. ``--select`` chooses the signals the model reads by forward
selection on the folds over sources (each step adds the signal that most raises recall minus false alarms
there; the figures of the chosen set are therefore optimistic), ``--signals`` names them. ``--save`` writes
the review model fitted on every case with its threshold from the folds over sources. ``--ceiling`` also prints
what limits the flag: the recall at the false-alarm share with the threshold set on the held-out source itself
(its out-of-source probabilities, an oracle: the ranking's limit, not the threshold's), and fitted and read on
every case alike (in sample).

Run: ``nice .venv/bin/python benchmarks/review.py --whole W.json --atypical A.json --partial P.pkl
[--select | --signals S ...] [--save src/toothseg/models/default/review.json]``
"""

from __future__ import annotations

import argparse
import json
import pickle
from pathlib import Path

import numpy as np

from toothseg.doubt import SIGNALS, ReviewModel, group_folds


def patient(name: str) -> str:
    """``source/patient`` of a scan's name (``ios3d/001_upper.ply`` → ``ios3d/001``)."""
    return name.rsplit("_", 1)[0]


def load_cases(whole: Path | None, atypical: Path | None, partial: Path | None) -> dict[str, np.ndarray]:
    """Every case's ``signals`` (N, len(SIGNALS)), ``error``, ``flag`` (the bundled flag), ``source``,
    ``patient`` and ``kind`` (whole, the atypical variant, the crop kind)."""
    rows: list[tuple[list[float], bool, bool, str, str, str]] = []
    if whole is not None:
        for r in json.loads(whole.read_text())["rows"]:
            rows.append((r["signals"], r["identification_rate"] < 1.0, r["flag"], r["source"],
                         patient(r["file"]), "whole"))
    if atypical is not None:
        for r in json.loads(atypical.read_text()):
            rows.append((r["signals"], r["k"] < r["n"], r["flag"], r["source"], patient(r["file"]), r["kind"]))
    if partial is not None:
        for kind, rs in pickle.loads(partial.read_bytes())["rows"].items():
            for r in rs:
                rows.append((list(r["signals"]), r["error"], r["flag"], r["source"], patient(r["name"]), kind))
    if not rows:
        raise SystemExit("no cases: give --whole, --atypical or --partial")
    sig, err, flag, src, pat, kind = zip(*rows)
    return {"signals": np.asarray(sig, dtype=np.float64), "error": np.asarray(err, dtype=bool),
            "flag": np.asarray(flag, dtype=bool), "source": np.asarray(src), "patient": np.asarray(pat),
            "kind": np.asarray(kind)}


def cross_fitted(x: np.ndarray, y: np.ndarray, groups: np.ndarray, folds: int, **params) -> np.ndarray:
    """Out-of-fold review flags: each fold (whole ``groups``) read by the model fitted on the others,
    whose threshold comes from its own folds over the same kind of groups."""
    fold = group_folds(groups, folds)
    flag = np.zeros(len(y), dtype=bool)
    for f in np.unique(fold):
        test = fold == f
        flag[test] = ReviewModel(**params).fit(x[~test], y[~test], groups[~test]).predict(x[test])
    return flag


def select_signals(x: np.ndarray, y: np.ndarray, sources: np.ndarray, **params) -> list[str]:
    """Forward selection: add the signal that most raises recall minus false alarms out of fold over
    ``sources``, until none does; each step printed."""
    chosen: list[str] = []
    best = -np.inf
    while True:
        scores = {}
        for s in SIGNALS:
            if s not in chosen:
                flag = cross_fitted(x, y, sources, len(set(sources)), signals=(*chosen, s), **params)
                scores[s] = flag[y].mean() - flag[~y].mean()
        if not scores or max(scores.values()) <= best + 1e-9:
            return chosen
        s = max(scores, key=scores.get)
        chosen.append(s)
        best = scores[s]
        print(f"selection: + {s}: recall minus false alarms, each source held out, {best:.3f}")


def rates(flag: np.ndarray, err: np.ndarray) -> str:
    """``flagged of the cases with an error | of the others`` as counts and shares."""
    def share(a: np.ndarray, m: np.ndarray) -> str:
        return f"{a[m].sum()}/{m.sum()} = {100 * a[m].mean():.0f} %" if m.any() else "—"
    return f"{share(flag, err)} | {share(flag, ~err)}"


def ceiling(x: np.ndarray, y: np.ndarray, sources: np.ndarray, false_alarms: float, **params) -> None:
    """Recall at ``false_alarms`` with each held-out source's own threshold on the probabilities of the
    model fitted on the other sources, and with the model fitted and read on every case (:func:`main`)."""
    def at_share(p: np.ndarray, err: np.ndarray) -> np.ndarray:
        return p > ReviewModel(false_alarms=false_alarms).choose_threshold(p, err)

    p = np.zeros(len(y))
    for s in np.unique(sources):
        held = sources == s
        model = ReviewModel(false_alarms=false_alarms, **params).fit(x[~held], y[~held], sources[~held])
        p[held] = model.predict_proba(x[held])
    own = np.zeros(len(y), dtype=bool)
    for s in np.unique(sources):
        held = sources == s
        own[held] = at_share(p[held], y[held])
        print(f"ceiling, held-out {s} at its own threshold: {rates(own[held], y[held])}")
    print(f"ceiling, each source at its own threshold: {rates(own, y)}; one threshold over the pooled out-of-source "
          f"probabilities: {rates(at_share(p, y), y)}")
    inside = ReviewModel(false_alarms=false_alarms, **params).fit(x, y, sources).predict_proba(x)
    print(f"ceiling, fitted and read on every case: {rates(at_share(inside, y), y)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--whole", type=Path, default=None, help="benchmarks/segment.py --json output")
    ap.add_argument("--atypical", type=Path, default=None, help="benchmarks/atypical.py --json output")
    ap.add_argument("--partial", type=Path, default=None, help="benchmarks/partial.py --dump output")
    ap.add_argument("--false-alarms", type=float, default=0.10, help="the largest share of clean cases flagged")
    ap.add_argument("--signals", nargs="+", default=None, choices=SIGNALS, help="the signals read (default: all)")
    ap.add_argument("--select", action="store_true", help="choose the signals by forward selection (module docstring)")
    ap.add_argument("--save", type=Path, default=None, help="write the review model fitted on every case here")
    ap.add_argument("--ceiling", action="store_true", help="also print what limits the flag (module docstring)")
    a = ap.parse_args()
    c = load_cases(a.whole, a.atypical, a.partial)
    x, y = c["signals"], c["error"]
    params = {"false_alarms": a.false_alarms}
    if a.select:
        a.signals = select_signals(x, y, c["source"], **params)
    params["signals"] = a.signals
    by_patient = cross_fitted(x, y, c["patient"], 5, **params)
    by_source = cross_fitted(x, y, c["source"], len(set(c["source"])), **params)
    print("| cases | cases | with an error | bundled flag: flagged of those | of the others | folds over patients: "
          "flagged of those | of the others | each source held out: flagged of those | of the others |\n"
          + "|---" * 9 + "|")
    masks = {"all": np.ones(len(y), dtype=bool)}
    masks |= {f"kind {k}": c["kind"] == k for k in sorted(set(c["kind"]))}
    masks |= {f"source {s}": c["source"] == s for s in sorted(set(c["source"]))}
    for name, m in masks.items():
        print(f"| {name} | {m.sum()} | {y[m].sum()} | {rates(c['flag'][m], y[m])} | "
              f"{rates(by_patient[m], y[m])} | {rates(by_source[m], y[m])} |")
    if a.ceiling:
        ceiling(x, y, c["source"], **params)
    final = ReviewModel(**params).fit(x, y, c["source"])
    print(f"\nfitted on every case, threshold from the folds over sources {final.threshold_:.4f}; coefficients "
          + ", ".join(f"{s} {w:+.2f}" for s, w in zip(final.signals, final.fit_.coef)))
    if a.save is not None:
        final.save(a.save)
        print(f"review model: {a.save}")


if __name__ == "__main__":
    main()
