"""A still collider (the same pose as at the previous frame) costs no inside test once its
result is in the ground, and the bake is identical to one that tests it at every frame."""

from __future__ import annotations

import pytest
import trimesh
from pxr import Gf

from samples import authoring as A
from tests.conftest import run_bake
from usd_layered_ground.baking import baker
from usd_layered_ground.tools.diff import diff_files

SMALL = {"cell_size": 0.05, "layer_count": 4, "tile_size": 8}


def _stage(path, *, rock="sphere", ball_y=1.2, frames=12, half=2.0):
    """A rock pressed into the ground at y = -1.2, still, and a ball sliding past at y = ball_y
    (at 1.2, the two windows that the rules may reach, 12 faces and 2 more around each, stay apart)."""
    st = A.new_stage(str(path), up="Z", start=1, end=frames)
    A.add_ground(st, "/World/Ground", size=(2 * half, 4.0))
    if rock == "sphere":
        A.add_sphere(st, "/World/Rock", 0.2, [(1, (-0.3, -1.2, 0.05))])
    else:
        ico = trimesh.creation.icosphere(subdivisions=2, radius=0.2)
        m = A.add_mesh(st, "/World/Rock", ico.vertices, ico.faces)
        m.AddTranslateOp().Set(Gf.Vec3d(-0.3, -1.2, 0.05))
    A.add_sphere(st, "/World/Ball", 0.15, [(1, (0.4 - half, ball_y, 0.05)), (frames, (half - 0.4, ball_y, 0.05))])
    st.Save()
    return path


def _bake_without_the_shortcut(monkeypatch, inp, out, **params):
    with monkeypatch.context() as m:
        m.setattr(baker, "same_pose", lambda a, b: False)  # every collider tested at every frame
        return run_bake(inp, out, **params)


@pytest.mark.parametrize("rock", ["sphere", "mesh"])
def test_a_still_rock_far_from_the_ball_is_tested_once_and_bakes_the_same(tmp_path, monkeypatch, rock):
    inp = _stage(tmp_path / "in.usda", rock=rock)
    fast = run_bake(inp, tmp_path / "fast.usdc", **SMALL)
    slow = _bake_without_the_shortcut(monkeypatch, inp, tmp_path / "slow.usdc", **SMALL)
    rock_q = [f.inside_queries["/World/Rock"] for f in fast.frames]
    assert rock_q == [1] + [0] * (len(fast.frames) - 1)
    assert all(f.inside_queries["/World/Rock"] == 1 for f in slow.frames)
    assert all(f.inside_queries["/World/Ball"] >= 1 for f in fast.frames)
    assert fast.frames[0].carved_faces_new > 0
    assert [f.cases["/World/Rock"] for f in fast.frames] == [f.cases["/World/Rock"] for f in slow.frames]
    d = diff_files(str(tmp_path / "fast.usdc"), str(tmp_path / "slow.usdc"), rtol=0, atol=0)
    assert d.count == 0, d.lines


def test_a_ball_passing_close_to_the_rock_brings_its_tests_back(tmp_path, monkeypatch):
    """While the ball's window reaches the rock's, the rock is tested; the bake is the same."""
    inp = _stage(tmp_path / "in.usda", ball_y=-1.0, frames=16, half=4.0)
    fast = run_bake(inp, tmp_path / "fast.usdc", **SMALL)
    _bake_without_the_shortcut(monkeypatch, inp, tmp_path / "slow.usdc", **SMALL)
    rock_q = [f.inside_queries["/World/Rock"] for f in fast.frames]
    assert 0 in rock_q and rock_q.count(1) > 1  # skipped while apart, tested while close
    d = diff_files(str(tmp_path / "fast.usdc"), str(tmp_path / "slow.usdc"), rtol=0, atol=0)
    assert d.count == 0, d.lines


def test_conserve_mode_tests_every_collider_at_every_frame(tmp_path):
    """Conserve mode's gain couples every collider's rise: nothing is left out."""
    inp = _stage(tmp_path / "in.usda")
    report = run_bake(inp, tmp_path / "o.usdc", preset="sand", **SMALL)
    assert all(f.inside_queries["/World/Rock"] == 1 for f in report.frames)
