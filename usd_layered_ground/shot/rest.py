"""The ground's rest surface, sampled over a window of its grid or one tile at a time.

A bake's state may cover a window of the ground (a region bake's tiles,
:meth:`..core.grid.Grid.window`), while its layout defines the rest state of
every tile. :class:`RestSurface` gives both the very floats a whole-ground
sampling gives there:

- heights are sampled vertex by vertex (flat, height field, or rays cast onto
  a mesh), so a window's are the whole ground's over it; a mesh surface with
  vertices no ray hits fills them from the nearest hit *of the whole ground*,
  so it is sampled whole, once, when a window misses;
- normals are central differences, one-sided only at the ground's border: a
  window's are computed with the vertices around it and cropped.
"""

from __future__ import annotations

import numpy as np

from ..core.grid import Grid, rest_normals
from . import scene as scene_io


class RestSurface:
    """The rest surface of ``grid`` (the whole ground's) of the ground ``spec``."""

    def __init__(self, spec: scene_io.GroundSpec, grid: Grid):
        self.spec, self.grid = spec, grid
        self._whole: np.ndarray | None = None
        self._max: float | None = None

    def heights(self, j0: int, j1: int, i0: int, i1: int) -> np.ndarray:
        """(j1 - j0, i1 - i0) float64 — rest heights of vertex rows j0:j1 and columns i0:i1."""
        g, spec = self.grid, self.spec
        if self._whole is not None:
            return self._whole[j0:j1, i0:i1]
        if spec.triangles is not None and spec.height_field is None and (j1 - j0, i1 - i0) != (g.nv + 1, g.nu + 1):
            h, complete = scene_io.sample_rest_surface(spec, g.vertex_x[i0:i1], g.vertex_y[j0:j1],
                                                       fill=False)
            if complete:
                return h
            self._whole = scene_io.sample_rest_surface(spec, g.vertex_x, g.vertex_y)
            return self._whole[j0:j1, i0:i1]
        h = scene_io.sample_rest_surface(spec, g.vertex_x[i0:i1], g.vertex_y[j0:j1])
        if (j1 - j0, i1 - i0) == (g.nv + 1, g.nu + 1):
            self._whole = h
        return h

    def window(self, w: Grid) -> tuple[np.ndarray, np.ndarray]:
        """Rest heights (nv + 1, nu + 1) and normals (nv + 1, nu + 1, 3) of the window ``w``."""
        return self._patch(w.j_off, w.j_off + w.nv + 1, w.i_off, w.i_off + w.nu + 1)

    def tile(self, r: int, c: int) -> tuple[np.ndarray, np.ndarray]:
        """Rest heights and normals of the vertices of the ground's tile (r, c)."""
        j0, j1, i0, i1 = self.grid.tile_faces(r, c)
        return self._patch(j0, j1 + 1, i0, i1 + 1)

    def maximum(self) -> float:
        """The highest rest height over the whole ground, sampled a band of tile rows at a time."""
        if self._max is None:
            g = self.grid
            if self._whole is not None:
                self._max = float(self._whole.max())
            elif self.spec.triangles is None and self.spec.height_field is None:
                self._max = float(self.spec.top)
            else:
                band = max(1, (1 << 22) // ((g.nu + 1) * g.tile))  # rows of tiles per band: ~32 MiB
                self._max = max(float(self.heights(j, min(j + band * g.tile, g.nv) + 1, 0, g.nu + 1).max())
                                for j in range(0, g.nv, band * g.tile))
        return self._max

    def flat(self) -> bool:
        """Whether every rest height of the whole ground is the same."""
        if self._whole is not None:
            return bool(self._whole.size) and float(self._whole.min()) == float(self._whole.max())
        if self.spec.triangles is None and self.spec.height_field is None:
            return True
        g = self.grid
        band = max(1, (1 << 22) // ((g.nu + 1) * g.tile))
        lo = min(float(self.heights(j, min(j + band * g.tile, g.nv) + 1, 0, g.nu + 1).min())
                 for j in range(0, g.nv, band * g.tile))
        return lo == self.maximum()

    def _patch(self, j0: int, j1: int, i0: int, i1: int) -> tuple[np.ndarray, np.ndarray]:
        g = self.grid
        if (j0, j1, i0, i1) == (0, g.nv + 1, 0, g.nu + 1):
            h = self.heights(j0, j1, i0, i1)
            return h, rest_normals(h, g.du, g.dv)
        a0, a1, b0, b1 = max(j0 - 1, 0), min(j1 + 1, g.nv + 1), max(i0 - 1, 0), min(i1 + 1, g.nu + 1)
        h = self.heights(a0, a1, b0, b1)
        n = rest_normals(h, g.du, g.dv)[j0 - a0:j1 - a0, i0 - b0:i1 - b0]
        return np.ascontiguousarray(h[j0 - a0:j1 - a0, i0 - b0:i1 - b0]), np.ascontiguousarray(n)
