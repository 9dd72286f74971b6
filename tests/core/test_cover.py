"""The rest cover's topology (core.cover): it covers exactly the untouched tiles, once, with
no T-junction against the reached tiles, checked in exact integer geometry (doubled grid
indices) on grids with partial tiles at their edges and random reached masks."""

from __future__ import annotations

import numpy as np
import pytest

from usd_layered_ground.core import cover
from usd_layered_ground.core.grid import Grid


def _grid(nu: int, nv: int, tile: int) -> Grid:
    return Grid(x0=-1.0, y0=2.0, du=0.5, dv=0.25, nu=nu, nv=nv, layers=1, spacing=0.1, tile=tile)


def _polygons(mesh: cover.CoverMesh):
    """Each face as an (n, 2) int64 array of doubled (j, i) vertices."""
    at = 0
    for n in mesh.counts.tolist():
        idx = mesh.indices[at:at + n]
        yield np.stack([mesh.vj2[idx], mesh.vi2[idx]], -1)
        at += n


def _twice_area(poly: np.ndarray) -> int:
    """Twice the signed area in doubled-index units, x = i, y = j (exact)."""
    x, y = poly[:, 1], poly[:, 0]
    return int(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _contains(poly: np.ndarray, j: np.ndarray, i: np.ndarray) -> np.ndarray:
    """Points strictly inside a counter-clockwise convex polygon (exact)."""
    inside = np.ones(j.shape, bool)
    for a, b in zip(poly, np.roll(poly, -1, 0)):
        cross = (b[1] - a[1]) * (j - a[0]) - (b[0] - a[0]) * (i - a[1])
        inside &= cross > 0
    return inside


CASES = [(70, 45, 16, 0.3, 1), (64, 64, 8, 0.5, 2), (33, 97, 16, 0.1, 3), (40, 24, 8, 0.0, 4),
         (40, 24, 8, 0.9, 5)]


@pytest.mark.parametrize("form", cover.FORMS)
@pytest.mark.parametrize("nu, nv, tile, share, seed", CASES)
def test_the_cover_holds_every_untouched_face_once(nu, nv, tile, share, seed, form, monkeypatch):
    monkeypatch.setattr(cover, "BLOCK", 3)  # several blocks, some partial, on a small grid
    g = _grid(nu, nv, tile)
    rng = np.random.default_rng(seed)
    reached = rng.random((g.tiles_v, g.tiles_u)) < share
    # points at the centres of quarter cells, in quadrupled indices: never on an edge
    qj, qi = np.meshgrid(np.arange(g.nv * 2) * 2 + 1, np.arange(g.nu * 2) * 2 + 1, indexing="ij")
    hits = np.zeros(qj.shape, int)
    area = np.zeros(reached.shape, np.int64)  # twice the faces' area in each tile, doubled-index units
    blocks = cover.blocks(g, reached)
    assert {(b[2], b[4]) for b in blocks} == {(r0, c0) for r0 in range(0, g.tiles_v, 3) for c0 in range(0, g.tiles_u, 3)
                                            if not reached[r0:r0 + 3, c0:c0 + 3].all()}
    for _, _, r0, r1, c0, c1 in blocks:
        mesh = cover.block_mesh(g, reached, r0, r1, c0, c1, form)
        assert sorted(mesh.tiles) == [(r, c) for r in range(r0, r1) for c in range(c0, c1) if not reached[r, c]]
        used = np.zeros(len(mesh.vj2), bool)
        used[mesh.indices] = True
        assert used.all(), "every vertex is used"
        keys = mesh.vj2 * (2 * g.nu + 3) + mesh.vi2
        assert np.all(np.diff(keys) > 0), "vertices listed once each, in (2j, 2i) order"
        for poly in _polygons(mesh):
            assert _twice_area(poly) > 0, "counter-clockwise seen from above"
            r, c = (poly.min(0) // 2) // tile  # the tile of its lowest corner ...
            j0, j1, i0, i1 = g.tile_faces(r, c)
            assert np.all((poly[:, 0] >= 2 * j0) & (poly[:, 0] <= 2 * j1) & (poly[:, 1] >= 2 * i0)
                          & (poly[:, 1] <= 2 * i1)), "... holds all of it"
            area[r, c] += _twice_area(poly)
            hits += _contains(poly * 2, qj, qi)
    tile_of = reached[(qj // 4) // tile, (qi // 4) // tile]
    # a face inside its tile, the tile's whole area, no point under two faces: a partition
    for r, c in np.ndindex(reached.shape):
        j0, j1, i0, i1 = g.tile_faces(r, c)
        assert area[r, c] == (0 if reached[r, c] else 2 * (2 * (j1 - j0)) * (2 * (i1 - i0)))
    assert hits.max() <= 1, "no point under two faces"
    assert np.all(hits[tile_of] == 0), "no face over a reached tile"
    if form == "full":  # quads only: no sample point lies on an edge
        assert np.all(hits[~tile_of] == 1)


@pytest.mark.parametrize("nu, nv, tile, share, seed", CASES)
def test_no_t_junction_against_the_reached_tiles(nu, nv, tile, share, seed, monkeypatch):
    monkeypatch.setattr(cover, "BLOCK", 3)
    g = _grid(nu, nv, tile)
    reached = np.random.default_rng(seed).random((g.tiles_v, g.tiles_u)) < share
    meshes = [cover.block_mesh(g, reached, *b[2:], "coarse") for b in cover.blocks(g, reached)]
    # every vertex of the whole layer: the cover's, and each reached tile's grid vertices
    verts = set()
    for m in meshes:
        verts |= set(zip(m.vj2.tolist(), m.vi2.tolist()))
    for r, c in zip(*np.nonzero(reached)):
        j0, j1, i0, i1 = g.tile_faces(r, c)
        verts |= {(2 * j, 2 * i) for j in range(j0, j1 + 1) for i in range(i0, i1 + 1)}
    for m in meshes:
        for poly in _polygons(m):
            for a, b in zip(poly.tolist(), np.roll(poly, -1, 0).tolist()):
                steps = max(abs(b[0] - a[0]), abs(b[1] - a[1]))
                inner = {(a[0] + (b[0] - a[0]) * s // steps, a[1] + (b[1] - a[1]) * s // steps)
                         for s in range(1, steps) if (b[0] - a[0]) * s % steps == 0 and (b[1] - a[1]) * s % steps == 0}
                assert not inner & verts, f"a vertex inside the edge {a}-{b}: a T-junction"


def test_coarse_is_a_quad_per_tile_away_from_the_reached_ones():
    g = _grid(64, 64, 16)
    reached = np.zeros((4, 4), bool)
    reached[1, 1] = True
    mesh = cover.block_mesh(g, reached, 0, 4, 0, 4, "coarse")
    # 15 tiles; the 4 beside the reached one fan over 16 + 4 border vertices, the rest are quads
    assert sorted(mesh.counts.tolist()) == [3] * (4 * (4 + 15)) + [4] * 11
    full = cover.block_mesh(g, reached, 0, 4, 0, 4, "full")
    assert len(full.counts) == 15 * 16 * 16 and set(full.counts.tolist()) == {4}
    assert len(full.vj2) == 65 * 65 - 15 * 15  # every grid vertex but the reached tile's inner ones
