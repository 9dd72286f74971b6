"""Whole seams: neighbouring tiles of one layer put their shared vertices in one place.

A bake-wide check of ``usdlayer validate`` (:mod:`.validation` runs it after the
per-tile validators): for every layer, every pair of neighbouring tiles of which
at least one holds time-sampled ``points`` (the top layer's displaced ones, and
from contract v9 a lower layer's where ``outline`` 'contour' moves its hole
edges), at every sample time of either, the vertices on their shared edge are at
the same place in the layer's frame (each tile's translate added to its points).
Tile points are float32 and tile-local, so the two tiles round a seam vertex's
coordinates apart by at most half a float32 step of the larger local
coordinate each: :data:`SEAM_ULPS` of them are allowed.

Tiles are read once per time (one time's tiles held at a time), so the cost is
that of reading each sampled tile and its neighbours at the sample times.
Refined top-layer tiles (v6), whose seams :func:`..output.refined.seams_agree`
checks, and tiles under the rest cover (v7), which never change, are left out.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Iterator

import numpy as np

from ..usd import contract, tokens

#: Seam vertices of two tiles agree within this many float32 steps of their largest
#: tile-local coordinate (each tile rounds its own local coordinates).
SEAM_ULPS = 2


def _sampled(bake: contract.Bake, k: int) -> dict[tuple[int, int], list[float]]:
    """{(r, c): points sample times} of layer k's tiles that hold any."""
    out = {}
    for r, c, _ in bake.tile_specs(k):
        times = bake.layer.ListTimeSamplesForPath(bake.tile_attr(k, r, c, tokens.POINTS))
        if times:
            out[(r, c)] = list(times)
    return out


def _local(bake: contract.Bake, k: int, r: int, c: int, t: float) -> np.ndarray | None:
    """(fh + 1, fw + 1, 3) float64 tile-local points at t, or None when the tile holds
    another number of points (a refined top-layer tile) or none."""
    j0, j1, i0, i1 = bake.grid.tile_faces(r, c)
    v = bake.tile_value(k, r, c, tokens.POINTS, t)
    shape = (j1 - j0 + 1, i1 - i0 + 1, 3)
    if v is None:
        return None
    a = np.asarray(v, dtype=np.float64)
    return a.reshape(shape) if a.size == np.prod(shape) else None


def seam_problems(bake: contract.Bake) -> Iterator[str]:
    """One line per open seam (the first time it is open) in any layer."""
    g = bake.grid
    for k in range(g.layers):
        sampled = _sampled(bake, k)
        at = defaultdict(set)  # time -> {(a, b)}: a below or left of b
        for r, c in sampled:
            for rr, cc in ((r, c - 1), (r, c + 1), (r - 1, c), (r + 1, c)):
                if not (0 <= rr < g.tiles_v and 0 <= cc < g.tiles_u):
                    continue
                a, b = sorted(((r, c), (rr, cc)))
                if bake.covered(*a) or bake.covered(*b):
                    continue
                for t in set(sampled.get(a, ())) | set(sampled.get(b, ())):
                    at[t].add((a, b))
        told = set()
        for t in sorted(at):
            cache: dict = {}

            def read(rc):
                if rc not in cache:
                    cache[rc] = _local(bake, k, *rc, t)
                return cache[rc]

            for a, b in sorted(at[t] - told):
                pa, pb = read(a), read(b)
                if pa is None or pb is None:
                    continue
                side = "right" if a[0] == b[0] else "top"
                ea, eb = (pa[:, -1], pb[:, 0]) if side == "right" else (pa[-1, :], pb[0, :])
                tol = SEAM_ULPS * np.finfo(np.float32).eps * max(np.abs(ea).max(), np.abs(eb).max(), 1e-30)
                wa, wb = ea + bake.tile_offset(*a), eb + bake.tile_offset(*b)
                off = np.flatnonzero(~(np.abs(wa - wb) <= tol).all(axis=1))  # NaN is open too
                if off.size:
                    told.add((a, b))
                    n = int(off[0])
                    more = f" (and {off.size - 1} more)" if off.size > 1 else ""
                    gap = float(np.abs(wa[n] - wb[n]).max())
                    yield (f"<{contract.tile_path(k, *a)}> at t={t:g}: its {side} seam with "
                           f"<{contract.tile_path(k, *b)}> is open: seam vertex {n} is at {_xyz(wa[n])} in it "
                           f"and at {_xyz(wb[n])} in the neighbour (layer frame, {gap:.3g} apart){more}")


def _xyz(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{float(x):.6g}" for x in p) + ")"
