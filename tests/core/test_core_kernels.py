"""Unit tests of the pure core's kernels, by hand: rings and the adaptive
filter on a 5 x 5 vertex window, the motion cases at their boundaries, and the
lateral rule's front cone. No USD, no bake."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usd_layered_ground.core.motion import (ANGLED, DOWNWARD, LATERAL, NONE, STILL, UPWARD, classify,
                                            gate_heights, motion_gate)
from usd_layered_ground.core.rings import adaptive_filter, grid_rings, ring_lift
from usd_layered_ground.core.rule_params import RuleParams, max_height


def _centre_contact() -> np.ndarray:
    contact = np.zeros((5, 5), dtype=bool)
    contact[2, 2] = True
    return contact


def test_a_single_ring_on_a_5x5_window_by_hand():
    rings = grid_rings(_centre_contact(), 1)
    assert rings.tolist() == [[-1, -1, -1, -1, -1],
                              [-1, 1, 1, 1, -1],
                              [-1, 1, 0, 1, -1],
                              [-1, 1, 1, 1, -1],
                              [-1, -1, -1, -1, -1]]
    lift = ring_lift(rings, [9.0], euclidean=False)
    assert lift.tolist() == [[0, 0, 0, 0, 0], [0, 9, 9, 9, 0], [0, 9, 0, 9, 0], [0, 9, 9, 9, 0], [0, 0, 0, 0, 0]]
    out = adaptive_filter(lift, rings, filter_sizes=[1])
    # A corner of the ring sees three 9s in its 3 x 3 box, an edge five; the
    # contact vertex and the vertices beyond the ring keep their height.
    assert out.tolist() == [[0, 0, 0, 0, 0],
                            [0, 3, 5, 3, 0],
                            [0, 5, 0, 5, 0],
                            [0, 3, 5, 3, 0],
                            [0, 0, 0, 0, 0]]


def test_two_rings_filter_with_boxes_clipped_at_the_border():
    rings = grid_rings(_centre_contact(), 2)
    assert rings.tolist() == [[2, 2, 2, 2, 2], [2, 1, 1, 1, 2], [2, 1, 0, 1, 2], [2, 1, 1, 1, 2], [2, 2, 2, 2, 2]]
    lift = ring_lift(rings, [9.0, 3.0], euclidean=False)
    out = adaptive_filter(lift, rings, filter_sizes=[1, 1])
    # Ring 2's boxes are clipped to the window: 4 vertices at a corner, 6 on an edge.
    corner, edge, mid = 18 / 4, 30 / 6, 36 / 6  # 3+3+3+9, 4x3+2x9, 3x3+3x9
    inner_corner, inner_edge = 42 / 9, 54 / 9  # 5x3+3x9, 3x3+5x9
    assert out.tolist() == [[corner, edge, mid, edge, corner],
                            [edge, inner_corner, inner_edge, inner_corner, edge],
                            [mid, inner_edge, 0.0, inner_edge, mid],
                            [edge, inner_corner, inner_edge, inner_corner, edge],
                            [corner, edge, mid, edge, corner]]


def _at_elevation(degrees: float) -> np.ndarray:
    """A unit velocity ``degrees`` below the horizontal, along x."""
    e = math.radians(degrees)
    return np.array([math.cos(e), 0.0, -math.sin(e)])


@pytest.mark.parametrize("degrees, case", [
    (90.0, DOWNWARD), (45.0 + 1e-9, DOWNWARD), (45.0 - 1e-9, ANGLED),
    (15.0 + 1e-9, ANGLED), (15.0 - 1e-9, LATERAL), (0.0, LATERAL),
    (-15.0 + 1e-9, LATERAL), (-15.0 - 1e-9, UPWARD), (-90.0, UPWARD)])
def test_classify_at_the_15_and_45_degree_boundaries(degrees, case):
    assert classify(_at_elevation(degrees), 0.01, downward_angle=45.0) == case


def test_classify_downward_angle_moves_the_boundary_and_stillness_is_relative_to_the_cell():
    assert classify(_at_elevation(50.0), 0.01, downward_angle=60.0) == ANGLED
    assert classify(_at_elevation(60.0 + 1e-9), 0.01, downward_angle=60.0) == DOWNWARD
    cell = 0.02
    assert classify(np.array([0.0, 0.0, -0.99 * STILL * cell]), cell, downward_angle=45.0) == NONE
    assert classify(np.array([0.0, 0.0, -1.01 * STILL * cell]), cell, downward_angle=45.0) == DOWNWARD


def test_lateral_front_cone_rises_fully_sides_partly_and_behind_not_at_all():
    xs = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    ys = np.array([-1.5, -0.5, 0.5, 1.5])  # no vertex exactly on the cone's 45-degree edge
    prev = np.zeros((4, 5))
    target = np.ones((4, 5))
    out = gate_heights(prev, target, LATERAL, xs, ys, np.zeros(3), np.array([1.0, 0.0, 0.0]), 0.5)
    F, S = 1.0, 0.25  # front: the target; side: mean of prev (0) and blend (0.5) x target
    assert out.tolist() == [[0, 0, S, S, F],
                            [0, 0, S, F, F],
                            [0, 0, S, F, F],
                            [0, 0, S, S, F]]


def test_lateral_gate_keeps_higher_previous_heights_and_never_lowers():
    xs, ys = np.array([-1.0, 1.0]), np.array([0.0])
    prev = np.array([[0.7, 0.2]])
    out = gate_heights(prev, np.array([[1.0, 0.1]]), LATERAL, xs, ys, np.zeros(3), np.array([1.0, 0, 0]), 0.5)
    assert out.tolist() == [[0.7, 0.2]]  # behind: unchanged; front: max(0.2, 0.1)


def test_angled_gate_blends_from_behind_to_the_front():
    xs, ys = np.array([-1.0, 0.0, 1.0]), np.array([0.0])
    out = gate_heights(np.zeros((1, 3)), np.full((1, 3), 4.0), ANGLED, xs, ys, np.zeros(3),
                       np.array([1.0, 0.0, -1.0]), 0.25)
    # gain = blend + (1 - blend) (1 + cos) / 2: cos -1 behind, 1 at the centre and in front
    assert out.tolist() == [[1.0, 4.0, 4.0]]


def test_motion_gate_keeps_vertices_within_90_degrees_of_the_motion():
    p = np.array([[1.0, 0, 0], [0.0, 1, 0], [-1.0, 0, 0], [-0.1, 5, 0]])
    assert motion_gate(p, np.zeros(3), np.array([1.0, 0, 0])).tolist() == [True, True, False, False]
    assert motion_gate(p, np.zeros(3), np.zeros(3)).all()


class _Params:
    ring_heights, filter_sizes = (0.1, 0.3), (1, 2)
    displacement_scale, displacement_max, ring_metric = 2.0, 3.0, "euclidean"
    blend_fraction, downward_angle, compression, conserve = 0.5, 45.0, 0.25, True


def test_rule_params_convert_displacement_max_from_layer_spacings_to_stage_units():
    class G:
        spacing = 0.02
    rp = RuleParams.from_params(_Params, G)
    assert rp.max_height == 3.0 * 0.02 == max_height(3.0, 0.02)
    assert rp.euclidean is True and rp.scale == 2.0 and rp.compression == 0.25 and rp.conserve
    assert rp.ring_heights.tolist() == [0.1, 0.3] and rp.filter_sizes.tolist() == [1, 2]
    assert rp.margin == 2 + 2 + 2  # rings + widest filter + 2


@pytest.mark.parametrize("spread", [0.05, 3.0])
def test_centroid_index_near_a_contact_answers_as_a_tree_over_every_centroid(spread):
    """The local index (a deforming mesh's) finds the same k nearest triangles,
    in the same order, as a brute-force sort of every centroid by (distance,
    index): queries bunched near one spot, and queries spread so far that the
    margin has to grow."""
    from usd_layered_ground.core.nearest import CentroidIndex

    rng = np.random.default_rng(7)
    v = rng.random((400, 3))
    t = rng.integers(0, 400, size=(700, 3))
    p = 0.5 + spread * (rng.random((60, 3)) - 0.5)
    c = (v[t[:, 0]] + v[t[:, 1]] + v[t[:, 2]]) / 3.0
    d = np.linalg.norm(p[:, None, :] - c[None, :, :], axis=2)
    order = np.lexsort((np.broadcast_to(np.arange(len(t)), d.shape), d), axis=-1)[:, :16]
    for local in (True, False):
        got = CentroidIndex(v, t, local=local).nearest(p, 16)
        assert np.array_equal(got, order)


def test_column_weights_in_small_chunks_are_those_in_one(monkeypatch):
    """Layered, overlapping triangles (three heights, ties among them) asked in chunks of a few
    crossings give the triangle and weights one pass over them all gives: the highest, the
    later triangle of equal heights; and the weights mix its corners back to the column."""
    from usd_layered_ground.core import scanline

    rng = np.random.default_rng(7)
    tris = []
    for z in (0.0, 0.5, 0.5, 1.0, 0.5):
        for _ in range(6):
            c = rng.uniform(-1, 1, (3, 2))
            tris.append(np.column_stack([c, np.full(3, z)]))
    tris = np.array(tris)
    xs, ys = np.linspace(-1, 1, 23), np.linspace(-1, 1, 19)
    whole = scanline.column_weights(tris, xs, ys)
    monkeypatch.setattr(scanline, "_TOPS_CHUNK", 7)
    tri, w = scanline.column_weights(tris, xs, ys)
    assert np.array_equal(tri, whole[0]) and np.array_equal(w, whole[1])
    top, hit = scanline.column_tops(tris, xs, ys)
    assert np.array_equal(tri >= 0, hit) and hit.any()
    jj, ii = np.nonzero(hit)
    assert np.array_equal(tris[tri[jj, ii], 0, 2], top[jj, ii])  # the highest crossing's triangle
    xy = np.einsum("nk,nkd->nd", w[jj, ii], tris[tri[jj, ii], :, :2])
    assert np.allclose(xy, np.column_stack([xs[ii], ys[jj]]), atol=1e-12)
    for j, i in zip(jj.tolist(), ii.tolist()):  # of equal heights, the last triangle covering it
        t = tri[j, i]
        same = [k for k in range(len(tris)) if tris[k, 0, 2] == tris[t, 0, 2] and
                scanline.column_weights(tris[k:k + 1], xs[i:i + 1], ys[j:j + 1])[0][0, 0] == 0]
        assert t == max(same)
