"""Datasets: the shared real scans through their manifest, and reviewed segmentations.

Each item gives the mesh, its per-face FDI labels and its jaw. Splits come from the manifest,
which assigns them per patient (``SOURCE/ID_JAW.ply``: both jaws of one ID share a split).
A reviewed folder (``OUT`` of ``toothseg segment``, corrected with ``toothseg review``) adds the
scans whose ``summary.csv`` row says ``reviewed`` = yes, to the train split, as source
:data:`REVIEWED` (:func:`reviewed_entries`).
"""

from __future__ import annotations

import csv
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .fdi import Jaw
from .io import read_scan
from .mesh import Mesh

__all__ = ["REVIEWED", "Item", "ManifestEntry", "find_shared_data", "read_manifest", "reviewed_entries",
           "SharedDataset"]

REVIEWED = "reviewed"
"""Source of the scans of a reviewed folder; they are train scans."""


@dataclass(frozen=True)
class Item:
    """One labelled scan."""

    name: str
    mesh: Mesh
    labels: np.ndarray
    jaw: Jaw
    source: str
    split: str


@dataclass(frozen=True)
class ManifestEntry:
    """One row of ``manifest.csv``."""

    file: str
    source: str
    jaw: Jaw
    vertices: int
    faces: int
    teeth: tuple[int, ...]
    split: str

    @property
    def patient(self) -> str:
        """``SOURCE/ID``: the two jaws of one patient share it."""
        stem = Path(self.file).stem
        return f"{self.source}/{stem.rsplit('_', 1)[0]}"


def find_shared_data() -> Path | None:
    """The shared data folder: ``$TOOTHSEG_DATA``, else ``../shared/data`` from the working
    directory or from the repository root; None when there is none."""
    here = Path(__file__).resolve()
    candidates = [os.environ.get("TOOTHSEG_DATA"), Path.cwd() / "../shared/data", here.parents[3] / "shared/data"]
    for c in candidates:
        if c and (Path(c) / "manifest.csv").is_file():
            return Path(c).resolve()
    return None


_MANIFEST_COLUMNS = ("file", "source", "jaw", "vertices", "faces", "teeth", "split")
"""Columns of ``manifest.csv`` (others are ignored)."""


def read_manifest(root: str | Path) -> list[ManifestEntry]:
    """All rows of ``ROOT/manifest.csv``, in file order; an :class:`~toothseg.errors.InputError`
    naming the file (and line) when a column is missing or a value is not what it should be."""
    path = Path(root) / "manifest.csv"
    with open(path, newline="") as fh:
        rows = csv.DictReader(fh)
        missing = [c for c in _MANIFEST_COLUMNS if c not in (rows.fieldnames or ())]
        if missing:
            raise InputError(f"{path}: no column {', '.join(missing)} (a manifest has {', '.join(_MANIFEST_COLUMNS)})")
        entries = []
        for r in rows:
            try:
                entries.append(ManifestEntry(
                    file=r["file"], source=r["source"], jaw=r["jaw"], vertices=int(r["vertices"]),
                    faces=int(r["faces"]), teeth=tuple(int(t) for t in r["teeth"].split()), split=r["split"],
                ))
            except (ValueError, TypeError, AttributeError):  # a number that is not one, a short row
                raise InputError(f"{path}: line {rows.line_num}: not a manifest row {list(r.values())}") from None
    return entries


def _ply_counts(path: Path) -> tuple[int, int]:
    """(vertices, faces) from a PLY file's header."""
    counts = {b"vertex": 0, b"face": 0}
    with open(path, "rb") as fh:
        for line in fh:
            words = line.split()
            if words[:1] == [b"element"] and len(words) == 3 and words[1] in counts:
                counts[words[1]] = int(words[2])
            if words[:1] == [b"end_header"]:
                break
    return counts[b"vertex"], counts[b"face"]


def reviewed_entries(folder: str | Path) -> list[ManifestEntry]:
    """The reviewed scans of a ``toothseg segment`` output folder: the rows of its ``summary.csv``
    with ``reviewed`` = yes (:mod:`toothseg.review.store`), as train entries of source
    :data:`REVIEWED` whose ``file`` is the row's ``STEM.ply`` (relative to the folder)."""
    path = Path(folder) / "summary.csv"
    entries = []
    with open(path, newline="", encoding="utf-8") as fh:
        for r in csv.DictReader(fh):
            ply = [o for o in (r.get("outputs") or "").split("; ") if o.endswith(".ply") and "/" not in o]
            if r.get("reviewed") != "yes" or not ply or not (Path(folder) / ply[0]).is_file():
                continue
            try:
                teeth = tuple(int(t) for t in (r.get("teeth") or "").split())
            except ValueError:
                teeth = ()
            if r.get("jaw") not in ("upper", "lower") or not teeth:
                raise InputError(f"{path}: the reviewed row of {ply[0]} has no jaw or no teeth")
            entries.append(ManifestEntry(ply[0], REVIEWED, r["jaw"], *_ply_counts(Path(folder) / ply[0]), teeth, "train"))
    return entries


def _folder_entries(root: Path) -> list[ManifestEntry]:
    """The entries of a shared-data folder (``manifest.csv``) or of a reviewed folder (``summary.csv``)."""
    if (root / "manifest.csv").is_file():
        return read_manifest(root)
    if (root / "summary.csv").is_file():
        return reviewed_entries(root)
    raise FileNotFoundError(f"{root}: neither manifest.csv (shared data) nor summary.csv (a reviewed toothseg "
                            "segment folder); set TOOTHSEG_DATA or pass root")


class SharedDataset(Sequence[Item]):
    """The scans of one or more data folders (shared data with a manifest, or reviewed folders),
    filtered by split, source and jaw (None = all); loaded lazily. ``root`` None: the shared data
    (:func:`find_shared_data`)."""

    def __init__(
        self,
        root: str | Path | Sequence[str | Path] | None = None,
        split: str | Sequence[str] | None = None,
        source: str | Sequence[str] | None = None,
        jaw: Jaw | None = None,
    ) -> None:
        roots = [find_shared_data()] if root is None else [root] if isinstance(root, (str, Path)) else list(root)
        if not roots or roots[0] is None:
            raise FileNotFoundError("shared data (manifest.csv) not found; set TOOTHSEG_DATA or pass root")
        self.roots = [Path(r) for r in roots]
        self.root = self.roots[0]

        def _set(x: str | Sequence[str] | None) -> set[str] | None:
            return None if x is None else {x} if isinstance(x, str) else set(x)

        splits, sources = _set(split), _set(source)
        found = [
            (r, e) for r in self.roots for e in _folder_entries(r)
            if (splits is None or e.split in splits)
            and (sources is None or e.source in sources)
            and (jaw is None or e.jaw == jaw)
        ]
        self.entries = [e for _, e in found]
        self._where = [r for r, _ in found]

    def __len__(self) -> int:
        return len(self.entries)

    def path(self, i: int) -> Path:
        """The file of scan ``i``."""
        return self._where[i] / self.entries[i].file

    def __getitem__(self, i: int) -> Item:  # type: ignore[override]
        e = self.entries[i]
        scan = read_scan(self.path(i))
        return Item(e.file, scan.mesh, scan.face_labels, e.jaw, e.source, e.split)
