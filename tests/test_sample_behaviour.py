"""What the art-direction samples show, read from their goldens: each golden holds the
behaviour its sample is for, checked here against the sample's own geometry (its road,
its two balls, its snowfall, its cart's path), not against another bake.

The goldens are baked with tests/goldens.py's PARAMS (0.05 faces, 6 layers; the cart's with
0.025 faces, ``OWN``)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.goldens import GOLDEN
from usd_layered_ground.tools.preview import layer_heights, layer_opacity
from usd_layered_ground.usd import contract as C

LAYERS = 6


def _bake(name):
    return C.open_bake(str(GOLDEN / f"{name}.usdc"))


def _faces(b):
    """Face-centre x (nu,) and y (nv,)."""
    g = b.grid
    return g.x0 + (np.arange(g.nu) + 0.5) * g.du, g.y0 + (np.arange(g.nv) + 0.5) * g.dv


def _carved(b, t):
    """(layers, nv, nu) bool — the faces open at t."""
    return np.stack([layer_opacity(b, k, t) == 0 for k in range(LAYERS)])


def test_road_crossing_leaves_the_painted_road_whole_and_unmoved():
    """The road (softness 0 for x in [0, 0.7]): no face on it carved in any layer and no
    top-layer vertex on it moved, at any frame; the walker's prints either side of it are."""
    b = _bake("road_crossing")
    assert b.version == C.ART_VERSION
    xf, _ = _faces(b)
    g = b.grid
    xv = g.x0 + np.arange(g.nu + 1) * g.du
    on_road_faces = (xf - 0.5 * g.du >= 0.0 - 1e-9) & (xf + 0.5 * g.du <= 0.7 + 1e-9)
    on_road = (xv >= -1e-9) & (xv <= 0.7 + 1e-9)
    off_road = 0
    for t in range(1, 73, 3):
        carved = _carved(b, t)
        assert not carved[:, :, on_road_faces].any(), t
        assert np.all(layer_heights(b, 0, t)[:, on_road] == 0.0), t
        off_road = max(off_road, int(carved[:, :, (xf < -0.1) | (xf > 0.8)].sum()))
    assert off_road > 0


def test_two_weights_the_heavy_ball_raises_a_high_rim_the_light_one_hardly_any():
    """Both balls carve alike (the same depth); the heavy one's rim (displacementScale 3,
    displacementMax 6) stands several times the light one's (0.5, compression 0.5)."""
    b = _bake("two_weights")
    assert b.version == C.ART_VERSION
    _, yf = _faces(b)
    carved = _carved(b, 48)
    heavy, light = carved[:, yf < 0].sum(), carved[:, yf > 0].sum()
    assert heavy > 0 and abs(heavy - light) <= 0.1 * heavy
    g = b.grid
    yv = g.y0 + np.arange(g.nv + 1) * g.dv
    top = layer_heights(b, 0, 48)
    rise_heavy, rise_light = top[yv < 0].max(), top[yv > 0].max()
    assert rise_light > 0 and rise_heavy > 4 * rise_light


def test_snowfall_fills_the_trail_oldest_first_and_by_the_end():
    """Once the ball has lifted out (frame 36) the open faces only fall, the trail's start
    (the oldest, at low x) filling first: the open region's far end moves up the trail; by
    frame 120 nothing is open and the rim has settled to rest."""
    b = _bake("snowfall")
    assert b.version == C.ART_VERSION
    xf, _ = _faces(b)
    counts, starts = [], []
    for t in (36, 44, 52, 120):
        carved = _carved(b, t)
        counts.append(int(carved.sum()))
        cols = np.flatnonzero(carved.any(axis=(0, 1)))
        starts.append(xf[cols].min() if len(cols) else np.inf)
    assert counts[0] > counts[1] > counts[2] > counts[3] == 0
    assert starts[0] < starts[1] < starts[2]
    assert np.all(layer_heights(b, 0, 120) == 0.0)


@pytest.mark.parametrize("first, second", [((0.0, -0.45), (-0.45, -0.3))])
def test_cart_leaves_two_ruts_and_crosses_its_first_ones(first, second):
    """The rear wheels' first rut (y = -0.45, carved on the first straight, at x = 0) is open
    before the last straight's rut (x = -0.45, between the first ruts, at y = -0.3), and both,
    and their crossing (-0.45, -0.45), are open at the end."""
    b = _bake("cart")
    assert b.version < C.ART_VERSION  # refill alone: no art direction
    xf, yf = _faces(b)

    def open_at(t, x, y):
        i, j = int(np.argmin(abs(xf - x))), int(np.argmin(abs(yf - y)))
        return bool((layer_opacity(b, 0, t)[j - 1:j + 2, i - 1:i + 2] == 0).any())

    frames = range(1, 97, 4)
    t_first = next(t for t in frames if open_at(t, *first))
    t_second = next(t for t in frames if open_at(t, *second))
    assert t_first < t_second
    assert open_at(96, *first) and open_at(96, *second) and open_at(96, -0.45, -0.45)
