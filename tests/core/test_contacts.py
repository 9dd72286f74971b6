"""Motion per contact (core/contact.py): a deforming collider's motion case, rim gating and
sub-steps come from its own points where it touches the ground, not from its centre."""

from __future__ import annotations

import math

import numpy as np

from samples import authoring as A
from tests.conftest import run_bake
from usd_layered_ground.core.motion import ANGLED, DOWNWARD, LATERAL

_CUBE = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], dtype=float)
_QUADS = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
_TRIS = np.array([t for a, b, c, d in _QUADS for t in ((a, b, c), (a, c, d))])


def _box(centre, half):
    return _CUBE * np.asarray(half) + np.asarray(centre)


def _walker(path, frames=10):
    """One deforming mesh, three closed boxes: a heel pressing straight down, a toe pushing
    forward and down at 30 degrees, and a body high above the ground gliding fast forward."""
    st = A.new_stage(str(path), up="Z", start=1, end=frames)
    A.add_ground(st, "/World/Ground", size=(3.0, 2.0))
    slope = math.tan(math.radians(30))
    points = {}
    for t in range(1, frames + 1):
        heel = _box((-0.6, 0.0, 0.10 - 0.02 * t), (0.1, 0.1, 0.1))
        toe = _box((0.3 + 0.02 * t, 0.0, 0.08 - 0.02 * slope * t), (0.1, 0.1, 0.1))
        body = _box((-1.0 + 0.25 * t, 0.0, 1.2), (0.2, 0.2, 0.3))
        points[t] = np.concatenate([heel, toe, body])
    faces = np.concatenate([_TRIS, _TRIS + 8, _TRIS + 16])
    A.add_mesh(st, "/World/Walker", points[1], faces, points_by_time=points)
    st.Save()
    return path


def test_each_contact_takes_its_own_motion_case(tmp_path):
    report = run_bake(_walker(tmp_path / "in.usda"), tmp_path / "o.usdc", cell_size=0.05, layer_count=6, tile_size=8)
    # The body's centre glides forward: the whole collider's own velocity is lateral ...
    whole = report.frames[5].cases
    heel, toe = "/World/Walker (contact 1)", "/World/Walker (contact 2)"
    assert set(whole) == {heel, toe}, whole
    # ... but the heel presses straight down and the toe pushes forward at 30 degrees.
    assert [f.cases[heel] for f in report.frames[3:]] == [DOWNWARD] * (len(report.frames) - 3)
    assert [f.cases[toe] for f in report.frames[3:]] == [ANGLED] * (len(report.frames) - 3)
    assert LATERAL not in {c for f in report.frames[3:] for c in f.cases.values()}


def test_a_fast_body_above_the_ground_does_not_sub_step_the_feet(tmp_path):
    """The body moves 5 cells a frame, the feet under one: only the points in the ground count."""
    report = run_bake(_walker(tmp_path / "in.usda"), tmp_path / "o.usdc", cell_size=0.05, layer_count=6, tile_size=8)
    assert max(len(f.sample_times["/World/Walker"]) for f in report.frames) == 1
