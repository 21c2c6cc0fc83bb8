"""toothseg: label every triangle of a dental scan as gingiva or one FDI-numbered tooth.

``toothseg.segment("scan.stl")`` is the one-line front door; importing this package stays cheap
(the networks and the pipeline load on the first call).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .mesh import Mesh
    from .pipeline import Segmentation

__all__ = ["__version__", "segment"]


def __getattr__(name: str) -> str:
    """``toothseg.__version__``: the installed package's version, read on first use (importlib.metadata
    is slow to import)."""
    if name != "__version__":
        raise AttributeError(f"module 'toothseg' has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("toothseg")
    except PackageNotFoundError:  # the source tree on sys.path without an install
        return "0+unknown"


def segment(scan: str | os.PathLike | Mesh, *, jaw: str | None = "auto",
            progress: Callable[[str], None] | None = None, **options: Any) -> Segmentation:
    """Segment one scan: a file (STL, OBJ, PLY, OFF) or a :class:`toothseg.mesh.Mesh` in millimetres.

    ``jaw`` is ``"auto"``, ``"upper"`` or ``"lower"``; ``progress`` is called with each stage's name;
    ``options`` go to :class:`toothseg.pipeline.Segmenter` (``model``: a model directory or
    ``"two-level"``; ``refine``, ``target_faces``, ...). Returns the
    :class:`toothseg.pipeline.Segmentation`: ``labels`` (FDI per input face, 0 = gingiva),
    ``confidence``, ``jaw``, ``teeth``, ``needs_review``, ... Bad input raises
    :class:`toothseg.errors.InputError` with one line naming the file.
    """
    from .errors import InputError
    from .io import read_scan
    from .mesh import Mesh
    from .pipeline import Segmenter

    mesh = scan if isinstance(scan, Mesh) else read_scan(scan).mesh
    try:
        return Segmenter(**options).segment(mesh, jaw, progress)
    except InputError as e:
        if isinstance(scan, Mesh):
            raise
        raise InputError(f"{os.fspath(scan)}: {e}") from None  # the stages' messages do not know the file
