"""The one exception type for bad input; the CLI turns it into one line on stderr and exit 2."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["InputError", "DEBUG_HINT", "reading"]

DEBUG_HINT = "rerun with --debug for the traceback"
"""Appended to the one line of an unexpected error."""


class InputError(ValueError):
    """A file or argument that toothseg cannot use; the message is shown to the user as is."""


@contextmanager
def reading(path: str | os.PathLike) -> Iterator[None]:
    """Turn any failure inside (a file missing, damaged or of the wrong content) into one
    :class:`InputError` naming ``path``; an InputError raised inside passes as it is."""
    try:
        yield
    except InputError:
        raise
    except Exception as e:
        raise InputError(f"{os.fspath(path)}: cannot be read ({type(e).__name__}: {' '.join(str(e).split())})") from None
