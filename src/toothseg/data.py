"""Datasets: the shared real scans through their manifest.

Each item gives the mesh, its per-face FDI labels and its jaw. Splits come from the manifest,
which assigns them per patient (``SOURCE/ID_JAW.ply``: both jaws of one ID share a split).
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

__all__ = ["Item", "ManifestEntry", "find_shared_data", "read_manifest", "SharedDataset"]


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


class SharedDataset(Sequence[Item]):
    """The shared real scans, filtered by split, source and jaw (None = all); loaded lazily."""

    def __init__(
        self,
        root: str | Path | None = None,
        split: str | Sequence[str] | None = None,
        source: str | Sequence[str] | None = None,
        jaw: Jaw | None = None,
    ) -> None:
        found = Path(root) if root is not None else find_shared_data()
        if found is None or not (found / "manifest.csv").is_file():
            raise FileNotFoundError("shared data (manifest.csv) not found; set TOOTHSEG_DATA or pass root")
        self.root = found

        def _set(x: str | Sequence[str] | None) -> set[str] | None:
            return None if x is None else {x} if isinstance(x, str) else set(x)

        splits, sources = _set(split), _set(source)
        self.entries = [
            e for e in read_manifest(found)
            if (splits is None or e.split in splits)
            and (sources is None or e.source in sources)
            and (jaw is None or e.jaw == jaw)
        ]

    def __len__(self) -> int:
        return len(self.entries)

    def __getitem__(self, i: int) -> Item:  # type: ignore[override]
        e = self.entries[i]
        scan = read_scan(self.root / e.file)
        return Item(e.file, scan.mesh, scan.face_labels, e.jaw, e.source, e.split)
