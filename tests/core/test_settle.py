"""Matter that moves (core.settle): refill on revisit, and settling in sand.

Oracles: the volume the ground holds, counted cell by cell from the state at
every frame, against the report's accounting; a hand-made hole settled at
24 and at 48 frames a second; invariants of the layered columns (no tunnel
left under a roof once settled, the same count of cells before and after a
settling step); and a split bake against the serial one.
"""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from samples import authoring as A
from usd_layered_ground.baking import plan as regions
from usd_layered_ground.regions import merge as region_merge
from usd_layered_ground.baking.baker import Baker, BakeRequest
from usd_layered_ground.core import settle
from usd_layered_ground.core.grid import Grid
from usd_layered_ground.core.rule_params import RuleParams
from usd_layered_ground.core.state import GroundState
from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.params import ParamSources
from usd_layered_ground.params.sources import merge

from ..conftest import SAMPLES

GRID = {"cell_size": 0.03, "layer_count": 8, "tile_size": 16}


def _req(inp, out, region=None, ground=None, **kw):
    return BakeRequest(str(inp), str(out), ParamSources(above=[("test", {**GRID, **kw})]), overwrite=True,
                       region=region, ground=ground)


def _held(state, cell, area):
    """Volume the ground holds: its opaque cells and the top layer's rise."""
    return np.count_nonzero(state.opacity) * cell + float(np.maximum(state.displacement, 0).sum()) * area


def _three_regions_are_the_serial_bake(inp, tmp_path, kw):
    """Bake ``inp`` in 3 regions, merge them, and compare with ``tmp_path/serial.usdc``."""
    out = tmp_path / "out.usdc"
    for k in (1, 2, 3):
        Baker(_req(inp, regions.region_path(out, k, 3), region=(k, 3), **kw)).run()
    region_merge.merge(out)
    d = diff_files(str(tmp_path / "serial.usdc"), str(out), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)


@pytest.mark.parametrize("sample", ["sand_burrow", "double_step"])
def test_the_report_accounts_for_every_cell_at_every_frame(sample, tmp_path):
    """Per frame, the volume the faces hold changes by refilled - carved + the change
    of the displaced volume (to float64 rounding); in conserve mode (sand) the
    carved volume, less its compression, is what was displaced and refilled (within 1 %)."""
    shutil.copy(SAMPLES / f"{sample}.usda", tmp_path / f"{sample}.usda")
    b = Baker(_req(tmp_path / f"{sample}.usda", tmp_path / "o.usdc"))
    g = b.grid
    cell, area = g.face_area * g.spacing, g.face_area
    held = [_held(b.state, cell, area)]
    report = b.run(lambda done, total, t: held.append(_held(b.state, cell, area)))
    frames = list(report.frames)
    before = 0.0
    moved = refilled = 0.0
    for f, h0, h1 in zip(frames, held, held[1:]):
        expect = f.refilled_volume_new - f.carved_volume_new + (f.displaced_volume_total - before)
        assert h1 - h0 == pytest.approx(expect, abs=1e-9 * max(1.0, abs(h0))), f.time
        before = f.displaced_volume_total
        moved += f.settled_volume_new
        refilled += f.refilled_volume_new
    assert refilled > 0  # both samples refill
    if sample == "sand_burrow":
        from usd_layered_ground.params.sources import load_preset

        p = load_preset("sand")
        assert moved > 0 and p["settle_rate"] > 0 and merge().settle_rate == 0  # sand settles; the default not
        carved = sum(f.carved_volume_new for f in frames)
        assert (1 - p["compression"]) * carved == pytest.approx(before + refilled, rel=0.01)


def test_settling_does_not_depend_on_the_frame_rate():
    """A hole settled over 2 s at 24 and at 48 frames a second ends in the same state:
    the steps fall at fixed times, so the same steps run in the same order."""
    g = Grid(0.0, 0.0, 0.01, 0.01, 40, 40, 10, 0.01, 8)
    rp = RuleParams.from_params(_sand(), g)
    ends = []
    for fps in (24.0, 48.0):
        state = GroundState(g, np.zeros((41, 41)))
        jj, ii = np.mgrid[0:40, 0:40]
        pit = np.hypot(jj - 20, ii - 20) < 8
        for k in range(7):
            state.opacity[k][pit] = 0
        state.opacity[2:5][:, np.hypot(jj - 20, ii - 31) < 3] = 0  # a tunnel beside it
        tiles = {(r, c) for r in range(g.tiles_v) for c in range(g.tiles_u)}
        fh = np.zeros((40, 40))
        locked = np.zeros((41, 41), dtype=bool)
        cells = np.count_nonzero(state.opacity)
        times = [1 + i for i in range(int(2 * fps) + 1)]
        for t0, t1 in zip(times, times[1:]):
            settle.settle(state, settle.steps_between(t0, t1, rp.settle_rate, fps), tiles, [], rp, fh, locked)
        assert np.count_nonzero(state.opacity) == cells  # settling moves matter, makes none
        ends.append(state.opacity.copy())
    assert np.array_equal(ends[0], ends[1])
    assert settle.steps_between(1, 49, rp.settle_rate, 24.0) == 24 == settle.steps_between(1, 97, rp.settle_rate, 48.0)


def _sand():
    return ParamSources(above=[("t", {"preset": "sand"})]).merge()


def test_a_settled_pit_slopes_at_its_angle_of_repose_and_no_roof_is_left_hanging():
    g = Grid(0.0, 0.0, 0.01, 0.01, 48, 48, 12, 0.01, 16)
    rp = RuleParams.from_params(_sand(), g)
    state = GroundState(g, np.zeros((49, 49)))
    jj, ii = np.mgrid[0:48, 0:48]
    state.opacity[:10][:, np.abs(ii - 24) < 3] = 0  # a trench 10 layers deep, 5 faces wide
    state.opacity[4:7][:, np.abs(jj - 10) < 2] = 0  # a tunnel across it, under 4 layers
    tiles = {(r, c) for r in range(3) for c in range(3)}
    settle.settle(state, 400, tiles, [], rp, np.zeros((48, 48)), np.zeros((49, 49), dtype=bool))
    carved = state.opacity == 0
    d = settle.depth(carved)
    k = np.arange(g.layers)[:, None, None]
    assert not (carved & (k > d[None])).any(), "every column is one open run: no roof hangs"
    slope = np.abs(np.diff(d * g.spacing, axis=1)) / g.du
    limit = math.tan(math.radians(rp.repose_angle))
    assert slope.max() <= max(limit, 2 * g.spacing / g.du - limit) + 1e-9
    assert d[:, 24].max() < 10  # the trench's floor rose as its walls slumped


def test_a_wall_under_a_raised_rim_slumps_and_the_rim_flattens_to_its_edge():
    """A trench whose edges carry a raised rim (the top layer's displacement, as a collider
    leaves it): the walls under the rim slump to the angle as bare ones do, the rim's lip at
    the trench's edge flattens too, and no cell or rim volume is made or lost."""
    g = Grid(0.0, 0.0, 0.01, 0.01, 48, 48, 12, 0.01, 16)
    rp = RuleParams.from_params(_sand(), g)
    state = GroundState(g, np.zeros((49, 49)))
    jj, ii = np.mgrid[0:48, 0:48]
    state.opacity[:10][:, np.abs(ii - 24) < 3] = 0  # a trench 10 layers deep, 5 faces wide
    vi = np.arange(49)[None, :].repeat(49, 0)
    rim = np.where((vi >= 18) & (vi <= 21) | (vi >= 28) & (vi <= 31), 0.03, 0.0)  # up to the edge
    state.set_displacement((0, 49, 0, 49), rim)
    cells, volume = np.count_nonzero(state.opacity), state.displacement.sum()
    tiles = {(r, c) for r in range(3) for c in range(3)}
    settle.settle(state, 400, tiles, [], rp, np.zeros((48, 48)), np.zeros((49, 49), dtype=bool))
    assert np.count_nonzero(state.opacity) == cells
    assert state.displacement.sum() == pytest.approx(volume, rel=1e-12)
    d = settle.depth(state.opacity == 0)
    slope = np.abs(np.diff(d * g.spacing, axis=1)) / g.du
    limit = math.tan(math.radians(rp.repose_angle))
    assert slope.max() <= max(limit, 2 * g.spacing / g.du - limit) + 1e-9, "a wall under the rim stands"
    assert d[:, 24].max() < 10
    # the rim flattened everywhere on the surface, its edge too: no edge of an opaque top face
    # rises more steeply than the angle (vertices on the grid's border take no part)
    h = state.displacement
    top = state.opacity[0] > 0
    surf_x = np.zeros((49, 48), dtype=bool)
    surf_x[:-1] |= top
    surf_x[1:] |= top
    steep = (np.abs(np.diff(h, axis=1)) > limit * g.du + 1e-12) & surf_x
    steep[[0, -1], :] = False
    steep[:, [0, -1]] = False
    assert not steep.any()


def test_sand_closes_over_a_ball_sitting_in_it(tmp_path):
    """A ball sinks 0.13 m into sand and stays: the shaft it sank through slumps in
    and sand lies over the ball again, while the ball's own cells stay carved."""
    st = A.new_stage(str(tmp_path / "sit.usda"), up="Z", start=1, end=48)
    A.add_ground(st, "/World/Ground", size=(1.2, 1.2))
    A.add_sphere(st, "/World/Ball", 0.12, [(1, (0.0, 0.0, 0.3)), (8, (0.0, 0.0, -0.25)), (48, (0.0, 0.0, -0.25))])
    st.Save()
    b = Baker(_req(tmp_path / "sit.usda", tmp_path / "o.usdc", preset="sand", layer_count=20, cell_size=0.02,
                   displacement_scale=0.0))
    report = b.run()
    s, c = b.state, b.grid.nu // 2
    # the ball's top is 0.13 below the surface: layers 0 to 6 lie over it, 7 and below inside
    assert (s.opacity[:7, c, c] > 0).any(), "sand ran back over the ball"
    assert (s.opacity[7:17, c, c] == 0).all(), "the ball is still in the ground"
    assert sum(f.settled_volume_new for f in report.frames) > 0


def test_a_settling_bake_splits_into_regions_like_the_rest(tmp_path):
    st = A.new_stage(str(tmp_path / "crowd.usda"), up="Z", start=1, end=16)
    A.add_ground(st, "/World/Ground", size=(6.0, 6.0))
    for i, (x, y) in enumerate([(-2.2, -2.2), (2.0, -2.2), (-2.2, 2.0), (0.1, 0.2)]):
        A.add_sphere(st, f"/World/B{i}", 0.25, [(1, (x, y, 0.5)), (8, (x + 0.3, y, 0.0)), (16, (x + 0.6, y, 0.5))])
    st.Save()
    inp = tmp_path / "crowd.usda"
    kw = {"preset": "sand", "cell_size": 0.05, "layer_count": 6, "tile_size": 8}
    Baker(_req(inp, tmp_path / "serial.usdc", **kw)).run()
    _three_regions_are_the_serial_bake(inp, tmp_path, kw)


def test_a_settling_bake_stopped_and_resumed_is_the_uninterrupted_bake(tmp_path):
    """The tiles settling acts on are in the resume record, and the steps fall at
    shot times: a sand bake stopped mid-shot and resumed equals one baked straight."""
    import signal

    from usd_layered_ground.errors import Interrupted

    for f in ("sand_burrow.usda",):
        shutil.copy(SAMPLES / f, tmp_path / f)
    inp = tmp_path / "sand_burrow.usda"
    Baker(_req(inp, tmp_path / "straight.usdc", save_every=5)).run()
    b = Baker(_req(inp, tmp_path / "resumed.usdc", save_every=5))
    with pytest.raises(Interrupted):
        b.run(lambda done, total, t: done == 33 and b.request_stop(signal.SIGTERM))
    report = Baker(_req(inp, tmp_path / "resumed.usdc", save_every=5)).run()
    assert report.resumed_at == 33 and sum(f.settled_volume_new for f in report.frames) > 0
    d = diff_files(str(tmp_path / "straight.usdc"), str(tmp_path / "resumed.usdc"), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)


def test_fast_settling_on_a_slope_splits_into_regions_like_the_serial_bake(tmp_path, monkeypatch):
    """Several settling steps a frame (settleRate 60 at 24 fps), on a tilted, bumpy
    ground steeper in places than the angle of repose, with colliders far apart: the
    region bakes, and a serial bake over its colliders' reach alone, are the bake of
    the whole ground."""
    st = A.new_stage(str(tmp_path / "slope.usda"), up="Z", start=1, end=14)
    A.add_ground(st, "/World/Ground", size=(6.0, 6.0), divisions=30,
                 heights=lambda x, y: 0.9 * x + 0.08 * np.sin(3 * y))
    for i, (x, y) in enumerate([(-2.2, -2.2), (2.0, 2.1), (-2.0, 2.0)]):
        z = 0.9 * x + 0.08 * np.sin(3 * y)
        A.add_sphere(st, f"/World/B{i}", 0.3, [(1, (x, y, z + 0.5)), (7, (x + 0.2, y, z - 0.05)),
                                              (14, (x + 0.5, y, z + 0.6))])
    st.Save()
    inp = tmp_path / "slope.usda"
    kw = {"preset": "sand", "settle_rate": 60.0, "cell_size": 0.05, "layer_count": 6, "tile_size": 8,
          "rest_surface": "mesh", "rest_mesh": "/World/Ground", "ground": "/World/Ground"}
    report = Baker(_req(inp, tmp_path / "serial.usdc", **kw)).run()
    assert sum(f.settled_volume_new for f in report.frames) > 0
    _three_regions_are_the_serial_bake(inp, tmp_path, kw)
    monkeypatch.setattr(regions, "LARGE_GROUND_CELLS", 1)
    Baker(_req(inp, tmp_path / "reach.usdc", **kw)).run()
    d = diff_files(str(tmp_path / "serial.usdc"), str(tmp_path / "reach.usdc"), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)
