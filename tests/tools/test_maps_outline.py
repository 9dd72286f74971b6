"""The mask map of an outline 'contour' bake (tools.coverage): its hole edge at sub-cell place.

Oracle: a sphere pressed into the ground, whose hole in the top layer is a disc of known radius
(the sphere's section at the ground's height): the open area the mask shows (the sum of
1 - mask over the cells) against the disc's, with the contour bake's mask and the cells bake's;
and the coverage of a hand-made grid (one vertex moved into a 2 x 2 hole) computed by hand.
"""

from __future__ import annotations

import math

import numpy as np
import OpenImageIO as oiio

from tests.core.test_outline import PRESS, R, _shot
from tests.helpers import cli
from usd_layered_ground.tools.coverage import covered


def test_a_vertex_moved_into_a_hole_covers_the_triangle_it_sweeps():
    """A 2 x 2 hole (faces rows 2-3, columns 2-3); vertex (row 2, column 3) on its lower edge
    moved a quarter cell up into it: the two faces below now reach into the two hole cells over
    them, each by a triangle of half a cell's width times a quarter: 1/8 of a cell (to 1/256)."""
    jj, ii = np.mgrid[0:7, 0:7]
    xy = np.stack([ii, jj], -1).astype(float)
    opacity = np.ones((6, 6))
    opacity[2:4, 2:4] = 0
    assert np.array_equal(covered(xy, opacity), opacity)  # on the grid: the faces' own opacity
    xy[2, 3] += (0.0, 0.25)
    got = covered(xy, opacity)
    want = opacity.copy()
    want[2, 2] = want[2, 3] = 0.125
    assert np.allclose(got, want, atol=1 / 256)


def test_the_contour_mask_shows_the_discs_area_the_cells_mask_does_not(tmp_path):
    inp = _shot(tmp_path / "s" / "press.usda", PRESS)
    flags = ["--cell-size", "0.02", "--layer-count", "6", "--tile-size", "16", "-q"]
    area = {}
    for outline in ("cells", "contour"):
        out = tmp_path / f"{outline}.usdc"
        assert cli("bake", inp, out, *flags, "--outline", outline)[0] == 0
        assert cli("maps", out, "-o", tmp_path / outline, "--frames", "10:10", "-q")[0] == 0
        img = oiio.ImageInput.open(str(tmp_path / outline / "mask.0010.exr"))
        mask = img.read_image("float")
        img.close()
        area[outline] = float((1 - mask).sum())
        if outline == "contour":
            edge = int(((mask > 0) & (mask < 1)).sum())
            assert edge > 20  # the edge's cells partly covered
    r = math.sqrt(R * R - 0.05 ** 2) / 0.02  # the sphere's section at the ground, in cells
    disc = math.pi * r * r
    assert abs(area["contour"] - disc) < 0.01 * disc, (area, disc)
    assert abs(area["cells"] - disc) > 2 * abs(area["contour"] - disc)
