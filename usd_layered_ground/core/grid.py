"""The regular grid of quads shared by every layer, and its tiles.

Index conventions, used everywhere in the core:

- faces are indexed ``[j, i]`` with ``j`` along ``y`` (0..nv-1) and ``i`` along
  ``x`` (0..nu-1);
- vertices are indexed ``[j, i]`` over ``(nv + 1, nu + 1)``;
- layer ``k`` is the rest surface shifted down by ``k * spacing``; layer 0 is
  the top layer;
- a *voxel* is one face of one layer (``du * dv * spacing`` of volume), what
  refill and settling move; *cell* is only ever the cell size (:attr:`Grid.cell`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from . import fixed


@dataclass(frozen=True)
class Grid:
    """Geometry of the layered ground in the ground frame.

    x0, y0 : float — corner of the rectangle, stage units
    du, dv : float — face size along x and y, stage units
    nu, nv : int — faces along x and y
    layers : int — number of layers (top layer included)
    spacing : float — vertical distance between layers, stage units
    tile : int — faces along a tile's side
    j_off, i_off : int — where this grid's first face sits in the ground's
        grid, in faces (0 for the whole ground; see :meth:`window`)

    A *window* of the ground's grid (:meth:`window`) is a rectangle of whole
    tiles with the same ``x0``, ``y0`` and face sizes: its indices start at its own
    corner, and every coordinate it computes (vertices, face centres, the
    faces under a box) is computed from the ground's index, so it is the very
    float the whole grid computes there.
    """

    x0: float
    y0: float
    du: float
    dv: float
    nu: int
    nv: int
    layers: int
    spacing: float
    tile: int
    j_off: int = 0
    i_off: int = 0

    def window(self, r0: int, r1: int, c0: int, c1: int) -> "Grid":
        """The window of tile rows ``r0:r1`` and columns ``c0:c1`` (half-open) of this grid."""
        t = self.tile
        j0, j1 = r0 * t, min(self.nv, r1 * t)
        i0, i1 = c0 * t, min(self.nu, c1 * t)
        return Grid(self.x0, self.y0, self.du, self.dv, i1 - i0, j1 - j0, self.layers, self.spacing, t,
                    self.j_off + j0, self.i_off + i0)

    @property
    def tile_origin(self) -> tuple[int, int]:
        """The ground's tile (row, column) of this grid's tile (0, 0)."""
        return self.j_off // self.tile, self.i_off // self.tile

    def face_x(self, i0: int, i1: int) -> np.ndarray:
        """x of the centres of face columns ``i0:i1`` (read only within the grid)."""
        if 0 <= i0 <= i1 <= self.nu:  # a slice of every column's, the same floats
            return self._face_xs[i0:i1]
        return self.x0 + self.du * (np.arange(i0 + self.i_off, i1 + self.i_off) + 0.5)

    def face_y(self, j0: int, j1: int) -> np.ndarray:
        """y of the centres of face rows ``j0:j1`` (read only within the grid)."""
        if 0 <= j0 <= j1 <= self.nv:
            return self._face_ys[j0:j1]
        return self.y0 + self.dv * (np.arange(j0 + self.j_off, j1 + self.j_off) + 0.5)

    @cached_property
    def _face_xs(self) -> np.ndarray:
        xs = self.x0 + self.du * (np.arange(self.i_off, self.nu + self.i_off) + 0.5)
        xs.flags.writeable = False
        return xs

    @cached_property
    def _face_ys(self) -> np.ndarray:
        ys = self.y0 + self.dv * (np.arange(self.j_off, self.nv + self.j_off) + 0.5)
        ys.flags.writeable = False
        return ys

    @property
    def cell(self) -> float:
        """The smaller face edge, stage units: the resolution the rules work at."""
        return min(self.du, self.dv)

    @property
    def face_area(self) -> float:
        return self.du * self.dv

    @property
    def tiles_u(self) -> int:
        return -(-self.nu // self.tile)

    @property
    def tiles_v(self) -> int:
        return -(-self.nv // self.tile)

    def tile_faces(self, r: int, c: int) -> tuple[int, int, int, int]:
        """Face range ``(j0, j1, i0, i1)`` (half-open) of tile row r, column c."""
        t = self.tile
        return r * t, min(self.nv, (r + 1) * t), c * t, min(self.nu, (c + 1) * t)

    def tiles_of_vertices(self, j0: int, j1: int, i0: int, i1: int) -> tuple[range, range]:
        """Tile rows and columns holding any vertex of the half-open vertex window.

        A vertex on a seam belongs to both tiles beside it.
        """
        t = self.tile
        rows = range(max(0, (j0 - 1) // t), min(self.tiles_v - 1, (j1 - 1) // t) + 1)
        cols = range(max(0, (i0 - 1) // t), min(self.tiles_u - 1, (i1 - 1) // t) + 1)
        return rows, cols

    @cached_property
    def vertex_x(self) -> np.ndarray:
        """(nu + 1,) float64 — x of each vertex column."""
        return self.x0 + self.du * np.arange(self.i_off, self.i_off + self.nu + 1, dtype=np.float64)

    @cached_property
    def vertex_y(self) -> np.ndarray:
        """(nv + 1,) float64 — y of each vertex row."""
        return self.y0 + self.dv * np.arange(self.j_off, self.j_off + self.nv + 1, dtype=np.float64)

    def face_window(self, lo_x: float, lo_y: float, hi_x: float, hi_y: float,
                    grow: int = 1) -> tuple[int, int, int, int] | None:
        """Faces whose centres may lie under an xy box, grown by ``grow`` faces.

        This is the thesis's grown-selection window (IV.3). Returns ``(j0, j1,
        i0, i1)`` half-open, or None when the box misses the grid.
        """
        # (math's floor and ceil of the same quotients: the same integers, 3x faster than numpy's)
        i0 = math.floor((lo_x - self.x0) / self.du) - grow - self.i_off
        i1 = math.ceil((hi_x - self.x0) / self.du) + grow - self.i_off
        j0 = math.floor((lo_y - self.y0) / self.dv) - grow - self.j_off
        j1 = math.ceil((hi_y - self.y0) / self.dv) + grow - self.j_off
        i0, i1 = max(i0, 0), min(i1, self.nu)
        j0, j1 = max(j0, 0), min(j1, self.nv)
        if i0 >= i1 or j0 >= j1:
            return None
        return j0, j1, i0, i1


def column_bounds(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) — per-column minimum and maximum of an (N, 3) array.

    The same values as ``p.min(axis=0)`` and ``p.max(axis=0)``, which numpy
    computes some 20 times slower on a short last axis.
    """
    if len(p) == 0:
        raise ValueError("column_bounds of no rows")
    q = np.ascontiguousarray(p.T)  # contiguous rows reduce fastest
    return q.min(axis=1), q.max(axis=1)


def vertices_of_faces(faces: np.ndarray) -> np.ndarray:
    """(nj + 1, ni + 1) bool — vertices of any true face of (nj, ni)."""
    v = np.zeros((faces.shape[0] + 1, faces.shape[1] + 1), dtype=bool)
    v[:-1, :-1] |= faces
    v[1:, :-1] |= faces
    v[:-1, 1:] |= faces
    v[1:, 1:] |= faces
    return v


def face_centre_heights(rest: np.ndarray) -> np.ndarray:
    """(nv, nu) float64 — mean rest height of each face's four corners.

    rest : (nv + 1, nu + 1) float64 — rest surface height of the top layer.
    """
    return 0.25 * (rest[:-1, :-1] + rest[1:, :-1] + rest[:-1, 1:] + rest[1:, 1:])


def rest_normals(rest: np.ndarray, du: float, dv: float) -> np.ndarray:
    """(nv + 1, nu + 1, 3) float32 — unit normals of the rest surface.

    Central differences inside, one-sided at the border; a flat surface gives
    exactly (0, 0, 1) everywhere.
    """
    if rest.size and float(rest.min()) == float(rest.max()):
        out = np.zeros(rest.shape + (3,), dtype=np.float32)  # flat: the same, without the passes
        out[..., 2] = 1.0
        return out
    dh_dx = np.gradient(rest, du, axis=1) if rest.shape[1] > 1 else np.zeros_like(rest)
    dh_dy = np.gradient(rest, dv, axis=0) if rest.shape[0] > 1 else np.zeros_like(rest)
    n = np.stack([-dh_dx, -dh_dy, np.ones_like(rest)], axis=-1)
    n /= fixed.norm(n)[..., None]
    return (n + 0.0).astype(np.float32)  # + 0.0 turns -0 into 0


def quad_indices(fh: int, fw: int) -> np.ndarray:
    """(fh * fw, 4) int32 — the vertex indices of a tile's quads, row by row,
    counter-clockwise seen from above (the normal faces up)."""
    j, i = np.meshgrid(np.arange(fh), np.arange(fw), indexing="ij")
    v00 = (j * (fw + 1) + i).ravel()
    return np.stack([v00, v00 + 1, v00 + fw + 2, v00 + fw + 1], axis=1).astype(np.int32)


def faces_present(indices, fh: int, fw: int) -> np.ndarray:
    """(fh, fw) bool — the faces a tile's faceVertexIndices (quads of
    :func:`quad_indices`, some left out) still holds."""
    out = np.zeros((fh, fw), dtype=bool)
    idx = np.asarray(indices if indices is not None else [], dtype=np.int64).reshape(-1, 4)[:, 0]
    out[idx // (fw + 1), idx % (fw + 1)] = True
    return out
