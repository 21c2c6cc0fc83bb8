"""Raw network accuracy (before any label optimisation), area-weighted (Eq. 12), per scan and
per source: the CNN rows of Table 4 and the variant comparison of Table 3.

Per scan: ``teeth`` = TGCNN accuracy (tooth vs gingiva) over all faces; ``type`` = TTCNN
accuracy (tooth type 1–8) over the ground-truth tooth faces; ``fdi`` = 17-label accuracy over all
faces, where the hierarchy's left/right comes from the sign of canonical ``x`` (the geometric split
of Sec. 4.3.1 in its crudest form) and a one-level variant gives its own.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from ..fdi import fdi_from, tooth_type
from ..labels import area_accuracy
from ..orient import left_sign
from .predict import NetBundle, teeth_type_probabilities
from .tasks import TASKS
from .train import FaceSet

__all__ = ["evaluate_sets", "summarize"]

METRICS = ("teeth", "type", "fdi")


def evaluate_sets(bundle: NetBundle, sets: Sequence[FaceSet], max_faces: int | None = None, seed: int = 0) -> list[dict]:
    """One dict per scan: name, source, faces evaluated, the three accuracies and the network
    seconds per face. ``max_faces``: evaluate a uniform random subset of that many faces per
    scan (area-weighted as Eq. 12, so an unbiased estimate of the full-scan accuracy)."""
    rows = []
    for i, s in enumerate(sets):
        sel = np.arange(len(s.labels))
        if max_faces is not None and len(sel) > max_faces:
            sel = np.sort(np.random.default_rng([seed, i]).choice(len(sel), size=max_faces, replace=False))
        lab, areas, x = s.labels[sel], s.areas[sel], s.x[sel]
        t0 = time.perf_counter()
        probs = bundle.probabilities(s.feats[sel], normalized=True)
        seconds = time.perf_counter() - t0
        p_teeth, p_type = teeth_type_probabilities(probs)
        tooth = lab > 0
        if "fdi17" in probs:
            fdi = TASKS["fdi17"].to_fdi(probs["fdi17"].argmax(1), s.jaw)
        else:
            left = x * left_sign(s.jaw) > 0
            fdi = fdi_from(s.jaw, left, np.where(p_teeth.argmax(1) == 1, p_type.argmax(1) + 1, 0))
        rows.append({
            "name": s.name, "source": s.source, "faces": int(len(sel)), "seconds_per_face": seconds / len(sel),
            "teeth": area_accuracy(p_teeth.argmax(1), tooth.astype(np.int64), areas),
            "type": area_accuracy(p_type.argmax(1)[tooth] + 1, tooth_type(lab[tooth]), areas[tooth]),
            "fdi": area_accuracy(fdi, lab, areas),
        })
    return rows


def summarize(rows: Sequence[dict]) -> dict[str, dict[str, float]]:
    """Mean of the per-scan accuracies by source and over all scans ("all"), with scan counts."""
    out = {}
    for src in sorted({r["source"] for r in rows}) + ["all"]:
        sel = [r for r in rows if src == "all" or r["source"] == src]
        out[src] = {"scans": len(sel)} | {m: float(np.nanmean([r[m] for r in sel])) for m in METRICS}
    return out
