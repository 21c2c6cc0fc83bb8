"""A plaster cast's base: a vertical side wall from the scan's border down to a flat bottom.

The wall hangs ``rows`` rings of the top border loop down toward ``z_base``; its last ring is
zipped (merging the two loops by arc-length position) to the border of a coarser grid of the same
domain, which lies flat at ``z_base`` facing down. The result is closed: every edge has two faces.
"""

from __future__ import annotations

import numpy as np

from .domain import Domain, loop_param, zip_loops

__all__ = ["add_base", "wall_faces"]


def wall_faces(n_loop: int, n_loop_bottom: int, rows: int) -> int:
    """Faces of a wall of ``rows`` strips plus the zip to the bottom's loop."""
    return 2 * n_loop * rows + n_loop + n_loop_bottom


def add_base(
    vertices: np.ndarray, faces: np.ndarray, loop: np.ndarray, bottom: Domain, z_base: float, rows: int
) -> tuple[np.ndarray, np.ndarray]:
    """Close the open top surface ``(vertices, faces)`` whose border is ``loop`` (counter-clockwise)."""
    top = vertices[loop]
    n = len(loop)
    frac = np.arange(1, rows + 1) / (rows + 1)
    ring_z = top[None, :, 2] + (z_base - top[None, :, 2]) * frac[:, None]  # (rows, n)
    ring_v = np.concatenate([np.broadcast_to(top[None, :, :2], (rows, n, 2)), ring_z[..., None]], -1).reshape(-1, 3)
    first_ring = len(vertices)
    rings = np.concatenate([loop[None], first_ring + np.arange(rows * n).reshape(rows, n)])
    nxt = np.roll(rings, -1, axis=1)
    up, dn, up1, dn1 = rings[:-1].ravel(), rings[1:].ravel(), nxt[:-1].ravel(), nxt[1:].ravel()
    strips = np.concatenate([np.stack([up, dn, dn1], 1), np.stack([up, dn1, up1], 1)])

    first_bottom = first_ring + rows * n
    bottom_v = np.concatenate([bottom.xy, np.full((len(bottom.xy), 1), z_base)], 1)
    bl = bottom.loop
    zipper = zip_loops(rings[-1], loop_param(top[:, :2]), first_bottom + bl, loop_param(bottom.xy[bl]))
    new_faces = np.concatenate([faces, strips, zipper, first_bottom + bottom.faces[:, ::-1]])
    return np.concatenate([vertices, ring_v, bottom_v]), new_faces
