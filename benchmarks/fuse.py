"""The chain model's weights fitted from data (toothseg.fusion) against the hand-set ones, cross-fitted by source.

The cases are those of ``benchmarks/crowns.py`` (the recorded val + test runs of ``benchmarks/numbering.py
--cache RUNS.pkl``: whole scans, simulated extraction cases of the 4s and of the 5s, partial arches), each
read once by the crown network. For every source in turn the weights are fitted on the cases of the other
sources (:class:`toothseg.fusion.WeightFit`; on the whole scans and the extraction cases unless
``--fit-kinds`` says otherwise) and read on its own: teeth identified per kind of case with the
hand-set weights and with the fitted ones, and the mean log-likelihood of the truth. Then the weights are
fitted on every case; ``--save DIR`` writes that chain model (the statistics of ``--arch``) as ``DIR/arch.json``.

Run: ``TOOTHSEG_DATA=../shared/data nice .venv/bin/python benchmarks/fuse.py --runs /work/cache/numbering-valtest.pkl
[--arch MODEL_DIR] [--crowns MODEL_DIR] [--save DIR] [--limit N]``
"""

from __future__ import annotations

import argparse
import pickle
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from rich.progress import track

from crowns import CachedCrowns, Case, _majority, base_cases, extraction_case, partial_cases, score
from toothseg.crowns import load_crown_model
from toothseg.fdi import jaw_of
from toothseg.fusion import FitCase, WeightFit, case_log_likelihood, with_weights
from toothseg.numbering import ARCH_FILE, WEIGHTS, ArchModel, describe_teeth, load_arch_model


def all_cases(runs: list[dict], seed: int = 0) -> list[Case]:
    """Whole scans, their extraction cases (4s, 5s) and partial arches."""
    rng = np.random.default_rng(seed)
    cases = []
    for c in base_cases(runs):
        cases.append(c)
        cases += [e for e in (extraction_case(c, t) for t in (4, 5)) if e is not None]
        cases += partial_cases(c, rng)
    return cases


def fit_case(c: Case, crowns) -> FitCase:
    """The :class:`FitCase` of a case: its descriptors read once, the true number of each instance."""
    d = describe_teeth(c.mesh, c.inst, c.probs, crowns)
    maj = _majority(c.inst, c.gt, c.mesh.face_areas)
    return FitCase.from_labels(d, np.array([maj[int(i)] for i in d.ids]), jaw_of(c.gt), c.prior, c.source)


def identified(cases: list[Case], model: ArchModel, crowns) -> dict[str, tuple[int, int]]:
    """Teeth identified / ground-truth teeth per kind of case (and ``all``)."""
    out: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for c in cases:
        r = score(c, model, crowns)
        for key in (c.kind.split()[0], "all"):
            out[key][0] += r["k"]
            out[key][1] += r["n"]
    return {k: (v[0], v[1]) for k, v in out.items()}


def _cell(kn: tuple[int, int]) -> str:
    return f"{kn[0]}/{kn[1]} = {100 * kn[0] / max(kn[1], 1):.1f} %"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, required=True, help="benchmarks/numbering.py --cache pickle of val + test")
    ap.add_argument("--arch", type=Path, default=None, help="model directory whose chain model starts the fit")
    ap.add_argument("--crowns", type=Path, default=None, help="model directory of the crown network")
    ap.add_argument("--save", type=Path, default=None, help="write the chain model fitted on every case here")
    ap.add_argument("--limit", type=int, default=None, help="the first N recorded scans only (a quick look)")
    ap.add_argument("--max-evals", type=int, default=120)
    ap.add_argument("--fit-kinds", nargs="+", default=["whole", "extraction"],
                    help="the kinds of case the weights are fitted on (all are scored); partial arches cost 6× a whole one")
    a = ap.parse_args()
    runs = pickle.loads(a.runs.read_bytes())[:a.limit]
    base = load_arch_model(a.arch)
    crowns = CachedCrowns(load_crown_model(a.crowns, inference=True))
    cases = all_cases(runs)
    fits = [fit_case(c, crowns) for c in track(cases, description=f"reading {len(cases)} cases", transient=True)]
    fitted_on = [f for f, c in zip(fits, cases) if c.kind.split()[0] in a.fit_kinds]
    t0 = time.perf_counter()
    hand = float(np.mean([case_log_likelihood(base, f) for f in fits]))
    print(f"{len(cases)} cases of {len(runs)} scans; one evaluation of the likelihood {time.perf_counter() - t0:.1f} s")
    print(f"hand-set weights: {', '.join(f'{n} {getattr(base, n):g}' for n in WEIGHTS)}, temperature "
          f"{base.temperature:g}; mean log-likelihood of the truth {hand:.4f}\n")

    print("| held-out source | kind | hand-set weights | fitted on the other sources | log-lik. hand / fitted |")
    print("|---|---|---|---|---|")
    for src in sorted({c.source for c in cases}):
        train = [f for f in fitted_on if f.group != src]
        if not train:
            continue
        test_cases = [c for c in cases if c.source == src]
        test_fits = [f for f in fits if f.group == src]
        fitted = WeightFit(max_evals=a.max_evals).fit(base, train)
        model = fitted.transform(base)
        before, after = identified(test_cases, base, crowns), identified(test_cases, model, crowns)
        ll = (np.mean([case_log_likelihood(m, f) for f in test_fits]) for m in (base, model))
        lls = " / ".join(f"{x:.3f}" for x in ll)
        for kind in sorted(before):
            print(f"| {src} | {kind} | {_cell(before[kind])} | {_cell(after[kind])} | {lls if kind == 'all' else ''} |")
        print(f"| {src} | weights | | {', '.join(f'{n} {w:.2f}' for n, w in fitted.weights_.items())} | |")

    fitted = WeightFit(max_evals=a.max_evals).fit(base, fitted_on)
    print(f"\nfitted on every case of the kinds {', '.join(a.fit_kinds)} ({len(fitted.history_)} evaluations): "
          f"{', '.join(f'{n} {w:.3f}' for n, w in fitted.weights_.items())}")
    if a.save is not None:
        a.save.mkdir(parents=True, exist_ok=True)
        with_weights(base, fitted.weights_).save(a.save / ARCH_FILE)
        print(a.save / ARCH_FILE)


if __name__ == "__main__":
    main()
