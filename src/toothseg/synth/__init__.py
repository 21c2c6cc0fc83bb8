"""Procedural dental arches with exact per-face FDI labels: unlimited test data.

``make_arch(jaw, n_faces, seed, **variations) -> SynthArch``. Modules: ``arch`` (arch curve),
``teeth`` (sizes, layout, crown shapes per FDI type), ``gingiva`` (gingiva, palate, border),
``domain`` (the triangulated 2D domain), ``base`` (a cast's wall and bottom), ``surface`` (the
height field and its labels), ``variations`` (attachments, bubbles, noise), ``generate``.
"""

from .generate import SynthArch, make_arch

__all__ = ["SynthArch", "make_arch"]
