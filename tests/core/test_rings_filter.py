"""Kernel tests for rings and the adaptive filter: hand cases, invariants, errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from usd_layered_ground.core.rings import adaptive_filter, box_means, euclidean_distance, grid_rings, ring_lift


def box_means_reference(values: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """The slow, obvious loop that :func:`box_means` must agree with."""
    v = np.asarray(values, dtype=np.float64)
    out = v.copy()
    nj, ni = v.shape
    for j in range(nj):
        for i in range(ni):
            s = int(sizes[j, i])
            if s > 0:
                out[j, i] = v[max(j - s, 0):j + s + 1, max(i - s, 0):i + s + 1].mean()
    return out


def test_rings_on_a_5x5_grid_by_hand():
    contact = np.zeros((5, 5), dtype=bool)
    contact[2, 2] = True
    assert grid_rings(contact, 2).tolist() == [
        [2, 2, 2, 2, 2],
        [2, 1, 1, 1, 2],
        [2, 1, 0, 1, 2],
        [2, 1, 1, 1, 2],
        [2, 2, 2, 2, 2]]
    # beyond the ring count: -1
    corner = np.zeros((5, 5), dtype=bool)
    corner[0, 0] = True
    r = grid_rings(corner, 2)
    assert r[0, 0] == 0 and r[1, 1] == 1 and r[2, 0] == 2 and r[3, 3] == -1 and r[4, 4] == -1


def test_rings_grow_as_repeated_selection_growth():
    rng = np.random.default_rng(3)
    contact = rng.random((20, 24)) > 0.97
    rings = grid_rings(contact, 5)
    grown = contact.copy()
    for r in range(1, 6):
        nxt = ndimage.binary_dilation(grown, structure=np.ones((3, 3), bool))
        assert np.array_equal(rings == r, nxt & ~grown), f"ring {r}"
        grown = nxt


def test_ring_errors_and_empty_contact():
    with pytest.raises(ValueError):
        grid_rings(np.ones((3, 3), bool), -1)
    assert (grid_rings(np.zeros((3, 3), bool), 3) == -1).all()
    with pytest.raises(ValueError):
        adaptive_filter(np.zeros((3, 3)), np.zeros((3, 3), int), filter_sizes=[0, 1])


def test_filter_on_a_delta():
    # A vertex of height 1 among zeros, all in ring 1 of filter size 1: the
    # thesis's own example (III.2.5): the vertex becomes 1/9.
    h = np.zeros((7, 7))
    h[3, 3] = 1.0
    rings = np.ones((7, 7), dtype=int)
    out = adaptive_filter(h, rings, filter_sizes=[1])
    assert out[3, 3] == pytest.approx(1 / 9)
    assert out[2, 2] == pytest.approx(1 / 9) and out[1, 1] == 0.0
    assert out.sum() == pytest.approx(1.0), "an interior box filter conserves the total"
    # ring 2 with size 2 spreads it over 25 vertices
    out2 = adaptive_filter(h, np.full((7, 7), 2), filter_sizes=[1, 2])
    assert out2[3, 3] == pytest.approx(1 / 25) and out2[2, 2] == pytest.approx(1 / 25)
    assert out2[1, 1] == pytest.approx(1 / 16), "boxes clip at the border and average what they hold"


def test_filter_leaves_contact_and_outside_untouched():
    rng = np.random.default_rng(0)
    h = rng.random((9, 9))
    rings = np.full((9, 9), -1)
    rings[3:6, 3:6] = 1
    rings[4, 4] = 0
    out = adaptive_filter(h, rings, filter_sizes=[2])
    untouched = rings <= 0
    assert np.array_equal(out[untouched], h[untouched])
    assert not np.allclose(out[rings == 1], h[rings == 1])


def test_fast_box_means_equal_the_slow_loop_and_scipy():
    rng = np.random.default_rng(7)
    v = rng.normal(size=(23, 31)) * 100.0
    s = rng.integers(0, 5, size=v.shape)
    assert np.allclose(box_means(v, s), box_means_reference(v, s), rtol=0, atol=1e-9)
    # away from the border, a constant size equals scipy's uniform filter
    s3 = np.full(v.shape, 3)
    ref = ndimage.uniform_filter(v, size=7, mode="constant")
    assert np.allclose(box_means(v, s3)[3:-3, 3:-3], ref[3:-3, 3:-3], atol=1e-9)


def test_euclidean_lift_interpolates_ring_heights():
    contact = np.zeros((1, 12), dtype=bool)
    contact[0, 0] = True
    d = euclidean_distance(contact, 1.0, 1.0, 1.0)
    assert d[0].tolist() == list(range(12))
    lift = ring_lift(d, [0.1, 0.3, 0.1], euclidean=True)
    assert lift[0, 0] == 0 and lift[0, 1] == pytest.approx(0.1) and lift[0, 2] == pytest.approx(0.3)
    assert lift[0, 4] == 0 and lift[0, 5] == 0
    half = ring_lift(np.array([[1.5, 2.5, 3.5]]), [0.1, 0.3, 0.1], euclidean=True)
    assert half[0].tolist() == pytest.approx([0.2, 0.2, 0.05])
    grid = ring_lift(np.array([[0, 1, 2, 3, -1]]), [0.1, 0.3, 0.1], euclidean=False)
    assert grid.tolist() == [[0.0, 0.1, 0.3, 0.1, 0.0]]
