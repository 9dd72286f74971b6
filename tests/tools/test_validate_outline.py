"""usdlayer validate on outline 'contour' bakes (contract v9): no folded face and whole seams
in every layer, lower layers' time-sampled points too.

Contour bakes of a Z-up and a Y-up sample validate clean; copies with one lower-layer
points sample edited through Sdf (a face folded, a seam opened) fail with one line naming
the tile, the time and what is wrong.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdValidation, Vt

from tests.conftest import ROOT
from usd_layered_ground.cli import main
from usd_layered_ground.tools.tile_checks import Tile, check_no_folded_faces
from usd_layered_ground.tools.validate import validate_file
from usd_layered_ground.usd import contract

SMALL = ["--cell-size", "0.05", "--layer-count", "3", "--tile-size", "16", "--frames", "1:40"]


def _bake(root: Path, sample: Path, name: str, flags: list[str]) -> Path:
    src = root / sample.name
    shutil.copy(sample, src)
    out = root / name
    assert main(["bake", str(src), str(out), "-q", "--outline", "contour", *flags]) == 0
    return out


@pytest.fixture(scope="module")
def contour(tmp_path_factory) -> Path:
    return _bake(tmp_path_factory.mktemp("contour"), ROOT / "samples" / "ball_tunnel.usda", "c.usdc", SMALL)


@pytest.fixture(scope="module")
def contour_yup(tmp_path_factory) -> Path:
    return _bake(tmp_path_factory.mktemp("contour_yup"), ROOT / "tests" / "reference" / "inputs" / "yup_cm_mesh.usda",
                 "y.usdc", ["--cell-size", "8cm", "--layer-count", "4", "--tile-size", "8"])


def lower_sampled(path: Path) -> tuple[contract.Bake, int, int, int, float]:
    """(bake, r, c, t): a Layer_001 tile with points samples of its own, all four neighbours on
    the grid where there is one, and the time of its last points sample."""
    bake = contract.open_bake(path)
    assert bake.version == contract.OUTLINE_VERSION
    g = bake.grid
    cands = [(r, c) for r, c, _ in bake.tile_specs(1)
             if bake.layer.ListTimeSamplesForPath(f"{contract.tile_path(1, r, c)}.points")]
    assert cands, "the contour bake holds no lower-layer points samples: nothing to test"
    r, c = max(cands, key=lambda rc: (0 < rc[0] < g.tiles_v - 1) + (0 < rc[1] < g.tiles_u - 1))
    t = bake.layer.ListTimeSamplesForPath(f"{contract.tile_path(1, r, c)}.points")[-1]
    return bake, r, c, t


def edited(path: Path, r: int, c: int, t: float, edit, name: str) -> Path:
    """A copy of the bake beside it after edit(points (fh + 1, fw + 1, 3)) of Layer_001's tile
    (r, c) at t."""
    layer = Sdf.Layer.OpenAsAnonymous(str(path))
    where = Sdf.Path(f"{contract.tile_path(1, r, c)}.points")
    bake = contract.open_bake(path)
    j0, j1, i0, i1 = bake.grid.tile_faces(r, c)
    pts = np.asarray(layer.QueryTimeSample(where, t), dtype=np.float32).reshape(j1 - j0 + 1, i1 - i0 + 1, 3).copy()
    edit(pts, bake)
    layer.SetTimeSample(where, t, Vt.Vec3fArray.FromNumpy(pts.reshape(-1, 3)))
    out = path.with_name(name)
    assert layer.Export(str(out))
    return out


def _across(bake: contract.Bake) -> tuple[int, int]:
    """Stage axes of ground x and y: (0, 1) on a Z-up stage, (0, 2) (ground y = -Z) on a Y-up one."""
    return (0, 1) if bake.up == "Z" else (0, 2)


@pytest.mark.parametrize("which", ["contour", "contour_yup"])
def test_contour_bakes_validate_clean(which, request):
    path = request.getfixturevalue(which)
    lower_sampled(path)  # (it holds lower-layer points samples)
    assert validate_file(path) == []


@pytest.mark.parametrize("which", ["contour", "contour_yup"])
def test_a_folded_lower_layer_face_fails_naming_the_tile_and_time(which, request):
    path = request.getfixturevalue(which)
    bake, r, c, t = lower_sampled(path)

    def fold(pts, bake):  # an inner vertex past its left neighbour along ground x
        x, _ = _across(bake)
        pts[2, 3, x] = pts[2, 1, x] - 0.3 * bake.grid.du

    bad = edited(path, r, c, t, fold, f"folded_{which}.usdc")
    problems = validate_file(bad)
    assert len(problems) == 1, problems
    assert problems[0].startswith(f"<{contract.tile_path(1, r, c)}.points> at t={t:g}: face "), problems
    assert "folds" in problems[0] and "\n" not in problems[0]
    assert main(["validate", str(bad)]) == 1


def test_an_open_lower_layer_seam_fails_naming_the_tiles_and_time(contour):
    bake, r, c, t = lower_sampled(contour)
    g = bake.grid
    right = c + 1 < g.tiles_u
    assert right or r + 1 < g.tiles_v

    def gap(pts, bake):  # a seam vertex slid along the seam, 0.2 cell: no face folds
        x, y = _across(bake)
        if right:
            pts[3, -1, y] += 0.2 * g.dv
        else:
            pts[-1, 3, x] += 0.2 * g.du

    bad = edited(contour, r, c, t, gap, "gap.usdc")
    problems = validate_file(bad)
    other = contract.tile_path(1, r, c + 1) if right else contract.tile_path(1, r + 1, c)
    assert problems == [p for p in problems if "seam" in p] and len(problems) == 1, problems
    assert problems[0].startswith(f"<{contract.tile_path(1, r, c)}> at t={t:g}: its "
                                  f"{'right' if right else 'top'} seam with <{other}> is open: seam vertex 3 "), \
        problems


def test_the_fold_check_reads_the_ground_plane_of_a_y_up_stage():
    """One quad counter-clockwise seen from above on a Y-up stage (ground y = -stage Z): no
    fold; the same points on a Z-up stage are seen edge-on (every area 0): folded."""
    for up, folded in ((UsdGeom.Tokens.y, False), (UsdGeom.Tokens.z, True)):
        stage = Usd.Stage.CreateInMemory()
        UsdGeom.SetStageUpAxis(stage, up)
        mesh = UsdGeom.Mesh.Define(stage, "/Quad")
        ground = [(0, 0), (1, 0), (1, 1), (0, 1)]  # (x, y): counter-clockwise from above
        mesh.CreatePointsAttr([(x, 0.0, -y) for x, y in ground])
        mesh.CreateFaceVertexCountsAttr([4])
        mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        problems = list(check_no_folded_faces(Tile(mesh.GetPrim(), UsdValidation.ValidationTimeRange())))
        assert bool(problems) == folded, (up, problems)
