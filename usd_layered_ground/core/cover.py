"""The rest cover of a sparse layout (contract v7): the untouched tiles, meshed in blocks.

A sparse bake writes full tiles only where some collider can reach over the
shot; every other tile of each layer lies under the *rest cover*, static
meshes of whole blocks of :data:`BLOCK` x :data:`BLOCK` tiles. This module
makes a block's topology from the grid and the mask of reached tiles alone,
so the writer and every reader compute the same one:

- ``coarse`` (a flat rest surface): one quad per untouched tile, and where a
  tile borders a reached one, a fan of triangles about the tile's centre that
  meets every vertex of each shared edge, so no T-junction opens a crack
  (an n-gon would not do: importers fan it from its first vertex).
- ``full`` (a rest surface that is not flat): every face of every untouched
  tile, at the grid's resolution.

Vertices are named by doubled grid indices ``(2j, 2i)`` (a fan's centre sits
at odd ones when its tile has an odd side), listed once each in ascending
``(2j, 2i)`` order; faces are counter-clockwise seen from above: ``coarse``,
the quads tile by tile in row order, then each fan tile's triangles in row
order of the tiles; ``full``, the faces in row order over the block.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .grid import Grid

#: Tiles along a cover block's side: a block's vertices stay within 2048 faces of its
#: corner (32-face tiles), its float32 seams within 2e-4 of a face of the tiles'; few enough
#: that a 4096 x 4096-face ground holds 4 a layer.
BLOCK = 64
FORMS = ("coarse", "full")

# Sides of a tile, the bits of :func:`fine_sides`: bottom (-y), right (+x), top (+y), left (-x).
BOTTOM, RIGHT, TOP, LEFT = 1, 2, 4, 8


@dataclass(frozen=True)
class CoverMesh:
    """One block's topology: vertices as doubled grid indices, polygons, tiles covered."""

    block: tuple[int, int, int, int]  #: tile rows r0:r1, columns c0:c1 (half-open)
    vj2: np.ndarray  #: (N,) int64 — twice each vertex's grid row
    vi2: np.ndarray  #: (N,) int64 — twice each vertex's grid column
    counts: np.ndarray  #: (F,) int32 — faceVertexCounts
    indices: np.ndarray  #: (sum counts,) int32 — faceVertexIndices
    tiles: list[tuple[int, int]]  #: the untouched tiles it covers, in row order

    def vertex_of(self, j2: np.ndarray, i2: np.ndarray) -> np.ndarray:
        """Index of the vertex at each doubled (row, column); -1 where there is none."""
        width = int(self.vi2.max()) + 2 if self.vi2.size else 1
        keys = self.vj2 * width + self.vi2
        want = np.asarray(j2, np.int64) * width + np.asarray(i2, np.int64)
        at = np.searchsorted(keys, want)
        at = np.minimum(at, max(len(keys) - 1, 0))
        hit = (keys[at] == want) if len(keys) else np.zeros(np.shape(want), bool)
        return np.where(hit, at, -1)


def blocks(grid: Grid, reached: np.ndarray) -> list[tuple[int, int, int, int, int, int]]:
    """(block row, block column, r0, r1, c0, c1) of every block holding an untouched tile."""
    out = []
    for br in range(-(-grid.tiles_v // BLOCK)):
        for bc in range(-(-grid.tiles_u // BLOCK)):
            r0, c0 = br * BLOCK, bc * BLOCK
            r1, c1 = min(grid.tiles_v, r0 + BLOCK), min(grid.tiles_u, c0 + BLOCK)
            if not reached[r0:r1, c0:c1].all():
                out.append((br, bc, r0, r1, c0, c1))
    return out


def fine_sides(reached: np.ndarray) -> np.ndarray:
    """(tiles_v, tiles_u) int — per tile, the bits of its sides shared with a reached tile."""
    pad = np.pad(reached, 1)
    return (pad[:-2, 1:-1] * BOTTOM | pad[1:-1, 2:] * RIGHT | pad[2:, 1:-1] * TOP
            | pad[1:-1, :-2] * LEFT).astype(np.int64)


def block_mesh(grid: Grid, reached: np.ndarray, r0: int, r1: int, c0: int, c1: int, form: str) -> CoverMesh:
    """The cover of the untouched tiles in tile rows r0:r1, columns c0:c1."""
    rows, cols = np.nonzero(~reached[r0:r1, c0:c1])
    rows, cols = rows + r0, cols + c0
    t = grid.tile
    j0, i0 = rows * t, cols * t
    j1, i1 = np.minimum(j0 + t, grid.nv), np.minimum(i0 + t, grid.nu)
    polys: list[np.ndarray] = []  # (faces, 4) quads or (n, 3) triangles of (2j, 2i) pairs
    if form == "full":  # every face of the untouched tiles, in row order over the block
        fj0, fi0 = r0 * t, c0 * t
        mask = np.zeros((min(r1 * t, grid.nv) - fj0, min(c1 * t, grid.nu) - fi0), dtype=bool)
        for a, b, c, d in zip(j0.tolist(), j1.tolist(), i0.tolist(), i1.tolist()):
            mask[a - fj0:b - fj0, c - fi0:d - fi0] = True
        jj, ii = np.nonzero(mask)
        jj, ii = (jj + fj0) * 2, (ii + fi0) * 2
        if len(jj):
            polys.append(np.stack([np.stack([jj, ii], -1), np.stack([jj, ii + 2], -1),
                                   np.stack([jj + 2, ii + 2], -1), np.stack([jj + 2, ii], -1)], 1))
    else:
        sides = fine_sides(reached)[rows, cols]
        plain = sides == 0  # the quads first, tile by tile in row order ...
        a, b, c, d = (x[plain] for x in (j0, j1, i0, i1))
        if len(a):
            polys.append(2 * np.stack([np.stack([a, c], -1), np.stack([a, d], -1), np.stack([b, d], -1),
                                       np.stack([b, c], -1)], 1))
        for a, b, c, d, s in zip(*(x[~plain].tolist() for x in (j0, j1, i0, i1, sides))):  # ... then the fans
            ring = []  # the border, counter-clockwise from (a, c), every vertex of a fine side
            ring += [(a, i) for i in (range(c, d) if s & BOTTOM else (c,))]
            ring += [(j, d) for j in (range(a, b) if s & RIGHT else (a,))]
            ring += [(b, i) for i in (range(d, c, -1) if s & TOP else (d,))]
            ring += [(j, c) for j in (range(b, a, -1) if s & LEFT else (b,))]
            ring2 = np.array(ring, np.int64) * 2
            centre = np.array([a + b, c + d], np.int64)
            polys.append(np.stack([np.broadcast_to(centre, ring2.shape), ring2, np.roll(ring2, -1, 0)], 1))
    if polys:
        width = 2 * grid.nu + 3
        counts = np.concatenate([np.full(len(p), p.shape[1], np.int32) for p in polys])
        corners = np.concatenate([p.reshape(-1, 2) for p in polys])
        keys, inverse = np.unique(corners[:, 0] * width + corners[:, 1], return_inverse=True)
        vj2, vi2 = keys // width, keys % width
        indices = inverse.astype(np.int32).ravel()
    else:
        vj2 = vi2 = np.zeros(0, np.int64)
        counts = indices = np.zeros(0, np.int32)
    return CoverMesh((r0, r1, c0, c1), vj2, vi2, counts, indices, list(zip(rows.tolist(), cols.tolist())))
