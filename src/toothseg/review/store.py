"""A ``toothseg segment`` output folder under review: list its scans, load one, save a correction.

The folder is ``OUT`` of ``toothseg segment``: a batch folder with ``summary.csv`` (its scans are
the rows whose outputs hold ``STEM.ply`` and ``STEM.json`` at the top of ``OUT``; results of a
``--recursive`` batch in sub-folders are not listed), or a folder of ``STEM.ply`` + ``STEM.json``
results without a summary. A scan is named by its stem; only the stems so found can be loaded,
so no name reaches a file elsewhere.

Saving a correction (:meth:`ReviewFolder.save`) writes, each file atomically:

- ``STEM.ply``: the corrected labels and colours; ``confidence`` kept, 1 on the faces whose label
  the correction changed (a person chose it);
- ``STEM.json``: Teeth3DS labels of the corrected labels and jaw, their ``measurements``
  (:func:`toothseg.measure.measure`, measured again); the segmentation's review keys
  (``needs_review``, ``confidence``, ``jaw_probability``) kept as the automatic result's, with
  ``reviewed`` (true), ``reviewed_by``, ``reviewed_at`` added and ``tooth_confidence`` 1 for the
  teeth the correction touched (dropped for teeth no longer there);
- ``STEM_report.html``, where the segmentation wrote one: written again from the corrected labels;
- ``STEM.auto.ply``, ``STEM.auto.json``: the automatic result, copied by the first save after a
  segmentation (when ``STEM.json`` has no ``reviewed`` key yet), never overwritten by a review;
- ``STEM.edits.json``: the edit log, a list of ``{who, when (ISO 8601 UTC), edits, revision,
  base_revision}``, one entry appended per save;
- ``summary.csv`` (batch folders): the scan's row gets ``reviewed`` = yes and the corrected jaw
  and teeth (:func:`toothseg.batch.write_summary`).

Revisions. A scan's revision is a hash of the bytes of ``STEM.ply`` and ``STEM.json``; every save
changes ``reviewed_at``, so two saves never share a revision. A save names the revision it
started from and is refused (:class:`StaleError`, nothing written) unless that is still the
current one: of two tabs that loaded one revision, the first save wins and the second is told
to reload. Loads and saves hold a lock on the folder (``flock``: shared for a load, exclusive
for a save), so they are serialised per scan (and per folder) across threads and processes.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..batch import SUMMARY, Row, read_summary, write_summary
from ..errors import InputError
from ..fdi import JAWS, Jaw, is_valid, jaw_labels
from ..io import atomic_path, read_scan, write_ply, write_teeth3ds_json
from ..measure import measure
from ..orient import canonical_frame
from ..report import REPORT_SUFFIX, write_report
from ..io.ply import read_face_confidence
from ..mesh import Mesh
from .edits import EditError

__all__ = ["AUTO", "EDIT_LOG", "StaleError", "ScanNotFound", "ReviewScan", "ReviewFolder"]

AUTO = ".auto"
"""Infix of the automatic result's copies: ``STEM.auto.ply``, ``STEM.auto.json``."""

EDIT_LOG = ".edits.json"
"""Suffix of a scan's edit log, ``STEM.edits.json``."""

_TEETH3DS_KEYS = ("id_patient", "jaw", "labels", "instances", "face_labels")


class StaleError(Exception):
    """The scan was saved by someone else since this revision was loaded (app answers 409)."""


class ScanNotFound(KeyError):
    """No scan of that name in the folder (app answers 404)."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


@dataclass
class ReviewScan:
    """One scan as loaded for review. ``confidence`` is the per-face confidence (None if the PLY
    has none); ``needs_review`` and ``scan_confidence`` are the segmentation's; ``revision`` is
    what :meth:`ReviewFolder.save` must be given back."""

    stem: str
    mesh: Mesh
    labels: np.ndarray
    confidence: np.ndarray | None
    jaw: str
    revision: str
    needs_review: bool
    scan_confidence: float | None
    reviewed: bool


def _copy(src: Path, dst: Path) -> None:
    """Copy a file atomically."""
    with atomic_path(dst) as tmp:
        shutil.copyfile(src, tmp)


def _teeth(labels: np.ndarray) -> list[int]:
    return [int(t) for t in np.unique(labels[labels > 0])]


class ReviewFolder:
    """The scans of a ``toothseg segment`` output folder (see the module's notes)."""

    def __init__(self, root: str | Path) -> None:
        """OUT of ``toothseg segment`` (a batch folder with summary.csv, or a folder holding one
        result STEM.ply + STEM.json); :class:`InputError` if it is not a folder."""
        self.root = Path(root).resolve()
        if not self.root.is_dir():
            raise InputError(f"{root}: not a folder (give the output folder of toothseg segment)")
        self.summary = self.root / SUMMARY

    # --- finding scans ------------------------------------------------------------------------

    def _results(self) -> dict[str, Row | None]:
        """Stem -> its summary row (None in a folder without a summary), for every result whose
        ``STEM.ply`` and ``STEM.json`` are files at the top of the folder."""
        if self.summary.is_file():
            found: dict[str, Row | None] = {}
            for row in read_summary(self.summary).values():
                outs = set(row.outputs)
                for o in row.outputs:
                    stem = o[:-4]
                    if o.endswith(".ply") and "/" not in o and f"{stem}.json" in outs and self._is_result(stem):
                        found[stem] = row
            return found
        return {p.stem: None for p in sorted(self.root.glob("*.ply"))
                if not p.name.startswith(".") and not p.stem.endswith(AUTO) and self._is_result(p.stem)}

    def _is_result(self, stem: str) -> bool:
        """Are ``STEM.ply`` and ``STEM.json`` files inside the folder (links resolved)?"""
        return all(p.is_file() and p.resolve().parent == self.root for p in self._files(stem))

    def _files(self, stem: str) -> tuple[Path, Path]:
        return self.root / f"{stem}.ply", self.root / f"{stem}.json"

    def _find(self, stem: str) -> tuple[Path, Path, Row | None]:
        """The PLY, JSON and summary row of ``stem``; :class:`ScanNotFound` for any other name."""
        results = self._results() if isinstance(stem, str) else {}
        if stem not in results:
            raise ScanNotFound(f"no scan {stem!r} in {self.root}")
        return *self._files(stem), results[stem]

    def _thumbnail(self, stem: str) -> str | None:
        """``STEM.png`` if the folder has one at least as new as ``STEM.ply`` (else None)."""
        png, ply = self.root / f"{stem}.png", self.root / f"{stem}.ply"
        if png.is_file() and png.resolve().parent == self.root and png.stat().st_mtime >= ply.stat().st_mtime:
            return png.name
        return None

    def scans(self) -> list[dict]:
        """One row per scan for the start page: ``stem``, ``jaw``, ``teeth`` (list of FDI),
        ``n_teeth``, ``confidence`` (the numbering's; None if unknown), ``needs_review``,
        ``reviewed``, ``thumbnail`` (file name relative to the folder, or None); flagged scans
        first, then by confidence ascending (unknown first), then by stem."""
        rows = []
        for stem, row in self._results().items():
            if row is None:
                doc = json.loads(self._files(stem)[1].read_text())
                teeth = _teeth(np.asarray(doc.get("face_labels", doc.get("labels", [])), dtype=np.int64))
                info = dict(jaw=doc.get("jaw", ""), teeth=teeth, confidence=doc.get("confidence"),
                            needs_review=bool(doc.get("needs_review", False)), reviewed=bool(doc.get("reviewed", False)))
            else:
                info = dict(jaw=row.jaw, teeth=list(row.teeth), confidence=row.confidence,
                            needs_review=row.needs_review, reviewed=row.reviewed)
            rows.append(dict(stem=stem, **info, n_teeth=len(info["teeth"]), thumbnail=self._thumbnail(stem)))
        conf = [-1.0 if r["confidence"] is None else r["confidence"] for r in rows]
        order = sorted(range(len(rows)), key=lambda i: (not rows[i]["needs_review"], conf[i], rows[i]["stem"]))
        return [rows[i] for i in order]

    # --- loading and saving -------------------------------------------------------------------

    @contextmanager
    def _lock(self, exclusive: bool) -> Iterator[None]:
        """``flock`` on the folder: shared (loads) or exclusive (saves); threads and processes."""
        fd = os.open(self.root, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
            yield
        finally:
            os.close(fd)  # closing the descriptor releases the lock

    @staticmethod
    def _revision(ply: Path, js: Path) -> str:
        """Hash of the bytes of the scan's PLY and JSON."""
        h = hashlib.sha1(ply.read_bytes())
        h.update(b"\0")
        h.update(js.read_bytes())
        return h.hexdigest()[:20]

    def load(self, stem: str) -> ReviewScan:
        """The scan ``stem``: mesh, labels, confidence, jaw, revision and review keys;
        :class:`ScanNotFound` for a name that is not one of :meth:`scans`."""
        ply, js, row = self._find(stem)
        with self._lock(exclusive=False):
            revision = self._revision(ply, js)
            scan = read_scan(ply)
            confidence = read_face_confidence(ply)
            doc = json.loads(js.read_text())
        labels = scan.face_labels if scan.face_labels is not None else np.zeros(scan.mesh.n_faces, dtype=np.int64)
        jaw = doc.get("jaw") if doc.get("jaw") in JAWS else (scan.jaw or "upper")
        reviewed = bool(doc.get("reviewed", False)) or (row is not None and row.reviewed)
        return ReviewScan(stem, scan.mesh, labels, confidence, jaw, revision, bool(doc.get("needs_review", False)),
                          doc.get("confidence"), reviewed)

    def save(self, stem: str, labels: np.ndarray, jaw: str, base_revision: str, edits: list[dict],
             who: str = "") -> str:
        """Write the corrected ``labels`` (F,) and ``jaw`` of ``stem`` (see the module's notes for
        the files) and return the new revision. :class:`StaleError` (nothing written) when
        ``base_revision`` is not the current revision; :class:`EditError` for labels or a jaw that
        cannot be saved; :class:`ScanNotFound` for an unknown stem."""
        ply, js, _ = self._find(stem)
        new = np.asarray(labels)
        if jaw not in JAWS:
            raise EditError(f"jaw must be 'upper' or 'lower', not {jaw!r}")
        if new.ndim != 1 or not np.issubdtype(new.dtype, np.integer) or not is_valid(new).all():
            raise EditError("labels must be a list of 0 (gingiva) and FDI numbers, one per face")
        other = sorted(set(_teeth(new)) - set(jaw_labels(jaw)))
        if other:
            raise EditError(f"labels: tooth {other[0]} is not of the {jaw} jaw")
        if not isinstance(edits, list) or not all(isinstance(e, dict) for e in edits):
            raise EditError("edits must be a list of edit objects")
        with self._lock(exclusive=True):
            current = self._revision(ply, js)
            if base_revision != current:
                raise StaleError(f"{stem} was saved by someone else since you loaded it; reload it to see their "
                                 "changes (yours are not saved)")
            scan = read_scan(ply)
            if len(new) != scan.mesh.n_faces:
                raise EditError(f"labels: {len(new)} values for {scan.mesh.n_faces} faces")
            confidence = read_face_confidence(ply)
            doc = json.loads(js.read_text())
            log_path = self.root / f"{stem}{EDIT_LOG}"
            log = json.loads(log_path.read_text()) if log_path.is_file() else []
            if not isinstance(log, list):
                raise InputError(f"{log_path}: not an edit log (a JSON list); move it away to save")

            if not doc.get("reviewed"):  # the automatic result: keep it
                _copy(js, self.root / f"{stem}{AUTO}.json")
                _copy(ply, self.root / f"{stem}{AUTO}.ply")
            old = scan.face_labels if scan.face_labels is not None else np.zeros_like(new)
            changed = old != new
            when = datetime.now(timezone.utc).isoformat(timespec="milliseconds")
            present = _teeth(new)
            frame = canonical_frame(scan.mesh)
            touched = set(_teeth(np.concatenate([old[changed], new[changed]])))
            kept = {k: v for k, v in doc.get("tooth_confidence", {}).items() if int(k) in present}
            review = {k: v for k, v in doc.items() if k not in _TEETH3DS_KEYS} | {
                "tooth_confidence": {str(t): 1.0 if t in touched else kept.get(str(t), 1.0) for t in present},
                "reviewed": True, "reviewed_by": who, "reviewed_at": when,
                "measurements": measure(scan.mesh, new, jaw, frame).to_json()}
            targets = [ply, js, log_path] + ([self.summary] if self.summary.is_file() else [])
            with ExitStack() as stack:  # every file written to its temporary first, then all renamed
                tmp = [stack.enter_context(atomic_path(t)) for t in targets]
                write_ply(tmp[0], scan.mesh, new, None if confidence is None else np.where(changed, 1.0, confidence))
                write_teeth3ds_json(tmp[1], scan.mesh, new, jaw, doc.get("id_patient", stem.split("_")[0]), review)
                revision = self._revision(tmp[0], tmp[1])
                log.append({"who": who, "when": when, "edits": edits, "revision": revision, "base_revision": current})
                tmp[2].write_text(json.dumps(log, indent=1))
                if len(tmp) > 3:
                    write_summary(tmp[3], self._reviewed_rows(stem, jaw, present))
            page = self.root / f"{stem}{REPORT_SUFFIX}"
            if page.is_file():  # a report written with the segmentation shows the correction too
                write_report(page, f"{stem}: {jaw} jaw, {len(present)} teeth (reviewed)",
                             frame.apply(scan.mesh), new, jaw, review["measurements"],
                             review=review)
        return revision

    def _reviewed_rows(self, stem: str, jaw: Jaw, teeth: list[int]) -> dict[str, Row]:
        """The summary's rows with that of ``stem`` marked reviewed, with the corrected jaw and teeth."""
        rows = read_summary(self.summary)
        return {key: replace(row, reviewed=True, jaw=jaw, teeth=tuple(teeth)) if f"{stem}.ply" in row.outputs else row
                for key, row in rows.items()}
