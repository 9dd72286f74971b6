"""Unit tests of the pure core's collision, state and rules, by hand: a
sphere carving one column of faces, carving and dirty tiles, rim normals, and
apply_rules' mass balance in conserve mode. No USD, no bake."""

from __future__ import annotations

import numpy as np
import pytest

from usd_layered_ground.core.collision import Posed, collide
from usd_layered_ground.core.grid import Grid, face_centre_heights
from usd_layered_ground.core.motion import ColliderFrame
from usd_layered_ground.core.rim import propose_rim_normals
from usd_layered_ground.core.rules import RuleParams, apply_rules
from usd_layered_ground.core.shapes import Sphere
from usd_layered_ground.core.state import NORMALS, OPACITY, POINTS, GroundState

#: 5 x 5 faces of 1 x 1 centred on the origin (face centres at -2..2), ten
#: layers a quarter apart, tiles of 2 x 2 faces (3 x 3 tiles, the last ones short).
GRID = Grid(x0=-2.5, y0=-2.5, du=1.0, dv=1.0, nu=5, nv=5, layers=10, spacing=0.25, tile=2)
#: A sphere of radius 0.6 one unit below the flat rest surface.
CENTRE = np.array([0.0, 0.0, -1.0])


def _posed(centre=CENTRE, radius=0.6) -> Posed:
    m = np.eye(4)
    m[:3, 3] = centre
    return Posed("/Ball", Sphere(radius), m)


def _state(grid=GRID) -> GroundState:
    return GroundState(grid, np.zeros((grid.nv + 1, grid.nu + 1)))


def _carved_set(state: GroundState) -> set[tuple[int, int, int]]:
    return {tuple(int(x) for x in kji) for kji in np.argwhere(state.opacity == 0)}


def test_a_sphere_carves_one_column_of_faces():
    # Face (2, 2)'s centre at layer k is (0, 0, -k/4): inside for |k/4 - 1| <= 0.6,
    # k = 2..6; every other face centre is at least 1 away horizontally.
    state = _state()
    hits = collide(GRID, face_centre_heights(state.rest), _posed())
    assert [h.layer for h in hits] == [2, 3, 4, 5, 6]
    h = hits[0]
    assert h.window == (0, 5, 0, 5)  # the bound [-0.6, 0.6]^2 grown by one face
    assert h.stack_start == 2 and h.stack.shape == (5, 5, 5)
    assert all(hit.stack is h.stack for hit in hits)
    assert state.carve_stack(h.stack_start, h.window, h.stack) == 5
    assert _carved_set(state) == {(k, 2, 2) for k in range(2, 7)}


def test_carve_stack_counts_only_new_faces_and_marks_their_tiles():
    state = _state()
    masks = np.zeros((2, 5, 5), dtype=bool)
    masks[0, 0, 0] = masks[0, 4, 4] = True  # layer 3: tiles (0, 0) and (2, 2)
    masks[1, 2, 3] = True  # layer 4: tile (1, 1)
    assert state.carve_stack(3, (0, 5, 0, 5), masks) == 3
    assert state.take_dirty() == {(3, 0, 0): {OPACITY}, (3, 2, 2): {OPACITY}, (4, 1, 1): {OPACITY}}
    assert state.take_dirty() == {}, "take_dirty clears"
    # Carving only grows, and a face carved already is not new nor dirty again.
    sub = np.zeros((1, 2, 2), dtype=bool)
    sub[0, 1, 1] = True
    assert state.carve_stack(4, (1, 3, 2, 4), sub) == 0
    assert state.take_dirty() == {}
    assert int(np.count_nonzero(state.opacity == 0)) == 3


def test_a_seam_vertex_dirties_every_tile_that_holds_it():
    state = _state()
    d = np.zeros((1, 1))
    assert state.set_displacement((2, 3, 2, 3), d) == 0, "no change, nothing dirty"
    assert state.take_dirty() == {}
    assert state.set_displacement((2, 3, 2, 3), d + 0.1) == 1  # vertex (2, 2): on a seam both ways
    assert state.take_dirty() == {(0, r, c): {POINTS} for r in (0, 1) for c in (0, 1)}
    assert state.set_displacement((1, 2, 1, 2), d + 0.1) == 1  # vertex (1, 1): inside tile (0, 0)
    assert state.take_dirty() == {(0, 0, 0): {POINTS}}
    n = np.array([[0.0, 0.6, 0.8]])
    assert state.set_normals(7, np.array([4]), np.array([3]), n) == 2  # row seam: tiles (1, 1), (2, 1)
    assert state.take_dirty() == {(7, 1, 1): {NORMALS}, (7, 2, 1): {NORMALS}}
    assert state.normals_tile(7, 2, 1)[0, 1].tolist() == pytest.approx([0.0, 0.6, 0.8])
    assert state.normals_tile(7, 1, 1)[2, 1].tolist() == pytest.approx([0.0, 0.6, 0.8])
    assert state.set_normals(7, np.array([4]), np.array([3]), n) == 0
    assert state.take_dirty() == {}


@pytest.mark.parametrize("grid", [GRID, Grid(x0=0.0, y0=0.0, du=1.0, dv=1.0, nu=6, nv=4, layers=3,
                                               spacing=0.25, tile=2)], ids=["short tiles", "whole tiles"])
def test_the_writers_batches_are_the_tiles_one_by_one(grid):
    # The writer takes a frame's tiles in one gather per size: each batch row is
    # exactly the per-tile accessor's value, short edge tiles included.
    rng = np.random.default_rng(0)
    state = _state(grid)
    state.opacity[...] = rng.choice([0, 128, 255], size=state.opacity.shape).astype(np.uint8)
    vj, vi = np.nonzero(np.ones((grid.nv + 1, grid.nu + 1), dtype=bool))
    n = rng.normal(size=(len(vj), 3))
    state.set_normals_many(np.full(len(vj), 1), vj, vi, n / np.linalg.norm(n, axis=1, keepdims=True))
    keys = [(k, r, c) for k in range(grid.layers) for r in range(grid.tiles_v) for c in range(grid.tiles_u)]
    fh, fw = state.tile_sizes(keys)
    groups: dict = {}
    for key, size in zip(keys, zip(fh.tolist(), fw.tolist())):
        groups.setdefault(size, []).append(key)
        j0, j1, i0, i1 = state.tile_faces(*key[1:])
        assert size == (j1 - j0, i1 - i0)
    for group in groups.values():
        for key, op in zip(group, state.opacity_tiles(group)):
            assert np.array_equal(op, state.opacity_tile(*key))
        mine = [key for key in group if key[0] == 1]
        for key, tile, row in zip(mine, state.normals_tiles(mine), state.normals_rows(mine)):
            assert np.array_equal(tile, state.normals_tile(*key))
            assert np.array_equal(row, state.normals_tile(*key).reshape(-1))
    with pytest.raises(IndexError):
        state.opacity_tiles([(0, grid.tiles_v, 0)])


def _carved_column():
    state = _state()
    cf = ColliderFrame(_posed(), np.zeros(3))
    cf.hits = collide(GRID, face_centre_heights(state.rest), cf.posed)
    state.carve_stack(cf.hits[0].stack_start, cf.hits[0].window, cf.hits[0].stack)
    return state, cf


def test_rim_normals_point_at_the_sphere_centre():
    state, cf = _carved_column()
    prop = propose_rim_normals(state, cf)
    # The carved face's four corners and the ring around them: vertices 1..4 x 1..4.
    got = set(zip(prop.layer.tolist(), prop.vj.tolist(), prop.vi.tolist()))
    assert got == {(k, j, i) for k in range(2, 7) for j in range(1, 5) for i in range(1, 5)}
    p = np.stack([GRID.vertex_x[prop.vi], GRID.vertex_y[prop.vj], -GRID.spacing * prop.layer], axis=1)
    to_centre = CENTRE - p
    length = np.linalg.norm(to_centre, axis=1)
    # minus the sphere's outward normal at its point closest to the vertex
    assert np.allclose(prop.normals, to_centre / length[:, None], rtol=0, atol=1e-12)
    assert np.allclose(prop.distance, length - 0.6, rtol=0, atol=1e-12)


def test_rim_normals_change_only_ahead_of_the_motion():
    state, cf = _carved_column()
    cf.velocity = np.array([1.0, 0.0, 0.0])
    prop = propose_rim_normals(state, cf)
    # ahead of the centre x = 0: vertex columns at x = 0.5 and 1.5
    got = set(zip(prop.layer.tolist(), prop.vj.tolist(), prop.vi.tolist()))
    assert got == {(k, j, i) for k in range(2, 7) for j in range(1, 5) for i in (3, 4)}


def _touch_top(conserve: bool, *, carved_total: float = 0.0, max_height: float = 1e9):
    """A sphere of radius 0.6 just under the surface of a 9 x 9 ground: it
    covers face (4, 4) of the top layer only, which is carved."""
    grid = Grid(x0=-4.5, y0=-4.5, du=1.0, dv=1.0, nu=9, nv=9, layers=3, spacing=1.0, tile=4)
    state = _state(grid)
    cf = ColliderFrame(_posed(np.array([0.0, 0.0, -0.2])), np.array([0.0, 0.0, -1.0]))
    cf.hits = collide(grid, face_centre_heights(state.rest), cf.posed)
    assert [h.layer for h in cf.hits] == [0]
    assert state.carve_stack(cf.hits[0].stack_start, cf.hits[0].window, cf.hits[0].stack) == 1
    rp = RuleParams(np.array([0.5, 0.25]), np.array([1, 1]), 1.0, max_height, False, 0.5, 45.0, 0.0, conserve)
    locked = np.zeros((grid.nv + 1, grid.nu + 1), dtype=bool)
    stats = apply_rules(state, [cf], rp, locked, carved_total=carved_total, displaced_total=0.0)
    return state, stats


def test_apply_rules_conserve_mode_displaces_the_carved_volume():
    free, free_stats = _touch_top(False)
    assert free_stats.cases == {"/Ball": "downward"}
    assert free_stats.displaced_delta == pytest.approx(free.displacement.sum(), rel=1e-12)
    assert free.displacement[4:6, 4:6].tolist() == [[0, 0], [0, 0]], "the carved face's corners stay at rest"
    # two rings around the contact (vertices 4..5 x 4..5) rise: vertices 2..7 x 2..7 but the contact
    rise = {(j, i) for j in range(2, 8) for i in range(2, 8)} - {(j, i) for j in (4, 5) for i in (4, 5)}
    assert set(map(tuple, np.argwhere(free.displacement > 0).tolist())) == rise
    for need in (0.1, 0.5, 2.0):
        state, stats = _touch_top(True, carved_total=need)
        # bisected over 40 halvings of the gain in [0, 50]
        assert stats.displaced_delta == pytest.approx(need, abs=1e-9)
        assert stats.displaced_delta == pytest.approx(state.displacement.sum(), rel=1e-12)
        assert state.displacement.min() == 0.0 and state.displacement[4:6, 4:6].tolist() == [[0, 0], [0, 0]]
        # a uniform gain: the same shape as without conserve mode
        ratio = state.displacement[free.displacement > 0] / free.displacement[free.displacement > 0]
        assert np.ptp(ratio) < 1e-9 and (state.displacement[free.displacement == 0] == 0).all()


def test_apply_rules_conserve_mode_ends_of_the_gain():
    free, _ = _touch_top(False)
    nothing, stats = _touch_top(True, carved_total=0.0)
    assert stats.displaced_delta == 0.0 and not nothing.displacement.any()
    most, stats = _touch_top(True, carved_total=1e6)  # more than gain 50 can raise
    assert np.array_equal(most.displacement, 50.0 * free.displacement)
    capped, _ = _touch_top(True, carved_total=1e6, max_height=0.01)
    assert capped.displacement.max() == 0.01


def test_conserve_mode_balances_each_collider_on_its_own():
    """Two balls apart, each carving one face, with different carved volumes on the
    books: each one's rise displaces its own need, whatever the other carved."""
    from usd_layered_ground.core.rules import Ledger

    grid = Grid(x0=-10.5, y0=-4.5, du=1.0, dv=1.0, nu=21, nv=9, layers=3, spacing=1.0, tile=4)
    state = _state(grid)
    frames = []
    for name, x in (("/A", -6.0), ("/B", 6.0)):
        m = np.eye(4)
        m[:3, 3] = (x, 0.0, -0.2)
        cf = ColliderFrame(Posed(name, Sphere(0.6), m), np.array([0.0, 0.0, -1.0]))
        cf.hits = collide(grid, face_centre_heights(state.rest), cf.posed)
        state.carve_stack(cf.hits[0].stack_start, cf.hits[0].window, cf.hits[0].stack)
        frames.append(cf)
    rp = RuleParams(np.array([0.5, 0.25]), np.array([1, 1]), 1.0, 1e9, False, 0.5, 45.0, 0.0, True)
    ledger = Ledger({"/A": 0.3, "/B": 1.2}, {})
    stats = apply_rules(state, frames, rp, np.zeros((grid.nv + 1, grid.nu + 1), dtype=bool), ledger=ledger)
    assert ledger.displaced["/A"] == pytest.approx(0.3, abs=1e-9)
    assert ledger.displaced["/B"] == pytest.approx(1.2, abs=1e-9)
    left, right = state.displacement[:, :11].sum(), state.displacement[:, 11:].sum()
    assert left == pytest.approx(0.3, abs=1e-9) and right == pytest.approx(1.2, abs=1e-9)
    assert stats.displaced_delta == pytest.approx(1.5, abs=1e-9)
