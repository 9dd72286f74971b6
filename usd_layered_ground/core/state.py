"""GroundState: the one mutable thing of a bake.

It holds the opacity of every face of every layer, the normals that differ
from the rest surface's, and the top layer's displacement, and it records
which tiles changed since the writer last took them. Every setter compares
new values with old ones, so a tile is dirty only when something really
changed: the writer then samples exactly the tiles that need it.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from .grid import Grid, rest_normals

OPAQUE = 255  #: opacity is stored as uint8; the output is value / 255

OPACITY, NORMALS, POINTS = "opacity", "normals", "points"


class GroundState:
    """State of the layered ground.

    rest : (nv + 1, nu + 1) float64 — rest height of the top layer's vertices
    opacity : (layers, nv, nu) uint8 — 255 opaque, 0 carved
    displacement : (nv + 1, nu + 1) float64 — top-layer height above rest, stage units
    """

    def __init__(self, grid: Grid, rest: np.ndarray):
        self.grid = grid
        self.rest = np.asarray(rest, dtype=np.float64)
        assert self.rest.shape == (grid.nv + 1, grid.nu + 1)
        self.rest_normals = rest_normals(self.rest, grid.du, grid.dv)
        self.opacity = np.full((grid.layers, grid.nv, grid.nu), OPAQUE, dtype=np.uint8)
        self.displacement = np.zeros_like(self.rest)
        # Normals that differ from the rest surface's, per (layer, tile row, tile col).
        self._normals: dict[tuple[int, int, int], np.ndarray] = {}
        self._dirty: dict[tuple[int, int, int], set[str]] = defaultdict(set)

    # -- carving ---------------------------------------------------------
    def carve(self, layer: int, window: tuple[int, int, int, int], mask: np.ndarray) -> int:
        """Make the masked faces of a window transparent; return how many were new.

        Carving only grows: a carved face never turns opaque again.
        """
        j0, j1, i0, i1 = window
        view = self.opacity[layer, j0:j1, i0:i1]
        new = mask & (view != 0)
        n = int(np.count_nonzero(new))
        if n:
            view[new] = 0
            jj, ii = np.nonzero(new)
            t = self.grid.tile
            for r, c in set(zip(((jj + j0) // t).tolist(), ((ii + i0) // t).tolist())):
                self._dirty[(layer, r, c)].add(OPACITY)
        return n

    def carved(self, layer: int) -> np.ndarray:
        """(nv, nu) bool — carved faces of a layer (a fresh array)."""
        return self.opacity[layer] == 0

    # -- normals ---------------------------------------------------------
    def _tile_vertex_range(self, r: int, c: int) -> tuple[int, int, int, int]:
        j0, j1, i0, i1 = self.grid.tile_faces(r, c)
        return j0, j1 + 1, i0, i1 + 1

    def normals_tile(self, layer: int, r: int, c: int) -> np.ndarray:
        """((fh + 1), (fw + 1), 3) float32 — vertex normals of one tile (read only)."""
        got = self._normals.get((layer, r, c))
        if got is not None:
            return got
        j0, j1, i0, i1 = self._tile_vertex_range(r, c)
        return self.rest_normals[j0:j1, i0:i1]

    def has_normal_overrides(self, layer: int, r: int, c: int) -> bool:
        """Whether any normal of the tile differs from the rest surface's."""
        return (layer, r, c) in self._normals

    def set_normals(self, layer: int, vj: np.ndarray, vi: np.ndarray, normals: np.ndarray) -> int:
        """Assign unit normals (N, 3) to vertices ``(vj, vi)`` of a layer.

        Seam vertices are written into every tile that holds them, so tiles
        always agree. Returns the number of vertex values that changed.
        """
        if len(vj) == 0:
            return 0
        normals = np.asarray(normals, dtype=np.float32)
        rows, cols = self.grid.tiles_of_vertices(int(vj.min()), int(vj.max()) + 1,
                                                 int(vi.min()), int(vi.max()) + 1)
        changed = 0
        for r in rows:
            for c in cols:
                j0, j1, i0, i1 = self._tile_vertex_range(r, c)
                sel = (vj >= j0) & (vj < j1) & (vi >= i0) & (vi < i1)
                if not sel.any():
                    continue
                tile = self.normals_tile(layer, r, c)
                lj, li = vj[sel] - j0, vi[sel] - i0
                diff = np.any(tile[lj, li] != normals[sel], axis=1)
                if not diff.any():
                    continue
                if (layer, r, c) not in self._normals:
                    tile = tile.copy()
                    self._normals[(layer, r, c)] = tile
                tile[lj[diff], li[diff]] = normals[sel][diff]
                changed += int(diff.sum())
                self._dirty[(layer, r, c)].add(NORMALS)
        return changed

    # -- top-layer displacement -----------------------------------------
    def set_displacement(self, vwindow: tuple[int, int, int, int], values: np.ndarray) -> int:
        """Set the top layer's displacement over a half-open vertex window."""
        j0, j1, i0, i1 = vwindow
        view = self.displacement[j0:j1, i0:i1]
        diff = view != values
        n = int(np.count_nonzero(diff))
        if n:
            view[...] = values
            jj, ii = np.nonzero(diff)
            rows, cols = self.grid.tiles_of_vertices(int(jj.min()) + j0, int(jj.max()) + j0 + 1,
                                                     int(ii.min()) + i0, int(ii.max()) + i0 + 1)
            for r in rows:
                for c in cols:
                    a0, a1, b0, b1 = self._tile_vertex_range(r, c)
                    if np.any(diff[max(a0 - j0, 0):max(a1 - j0, 0), max(b0 - i0, 0):max(b1 - i0, 0)]):
                        self._dirty[(0, r, c)].add(POINTS)
        return n

    def top_heights_tile(self, r: int, c: int) -> np.ndarray:
        """((fh + 1), (fw + 1)) float64 — displaced top-layer heights of one tile."""
        j0, j1, i0, i1 = self._tile_vertex_range(r, c)
        return self.rest[j0:j1, i0:i1] + self.displacement[j0:j1, i0:i1]

    # -- dirty tiles -----------------------------------------------------
    def take_dirty(self) -> dict[tuple[int, int, int], set[str]]:
        """Tiles changed since the last call, with what changed in each."""
        out = dict(self._dirty)
        self._dirty.clear()
        return out
