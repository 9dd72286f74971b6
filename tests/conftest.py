"""Shared helpers: build small stages, bake them, and read bakes back."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, settings
from pxr import Usd, UsdGeom

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from usd_layered_ground.baking.baker import BakeRequest, bake  # noqa: E402
from usd_layered_ground.params import ParamSources  # noqa: E402
from samples import copy_sample  # noqa: E402

SAMPLES = ROOT / "samples"

# Hypothesis profiles (tests/baking/test_fuzz.py). A fuzzed case bakes small grids a
# few times (tens of ms each), so no per-example deadline: the budget is the
# example count. "ci" (30 examples) is what a plain run loads, the suite's time
# budget; "full" (100, the earlier default; "default" names it too) and "long"
# (1,000) search further. Pick one with HYPOTHESIS_PROFILE=NAME or
# --hypothesis-profile=NAME (docs/development.md).
# The "explain" phase re-runs a failing case hundreds of times: left out.
settings.register_profile("full", max_examples=100, deadline=None, print_blob=True,
                          phases=[p for p in Phase if p is not Phase.explain],
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile("default", settings.get_profile("full"))
settings.register_profile("ci", settings.get_profile("full"), max_examples=30)
settings.register_profile("long", settings.get_profile("full"), max_examples=1000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def pytest_collection_finish(session):
    """The benchmarks' smoke runs start now, one at a time beside the rest of the suite
    (tests/test_benchmarks_smoke.py)."""
    from tests import test_benchmarks_smoke

    test_benchmarks_smoke.start(session.items)


def pytest_sessionfinish(session):
    if "tests.test_benchmarks_smoke" in sys.modules:
        sys.modules["tests.test_benchmarks_smoke"].stop()


def run_bake(inp, out, *, ground=None, colliders=None, frames=None, **params):
    """Bake with parameters given as keyword arguments; returns the BakeReport."""
    p = ParamSources(above=[("test", params)])
    return bake(BakeRequest(str(inp), str(out), p, stage_params=False, ground=ground, colliders=colliders,
                            frames=frames, overwrite=True))


def tiles(stage: Usd.Stage, layer: int):
    """Tile meshes of one layer, in name order (not a v7 bake's cover blocks: :func:`covers`)."""
    prim = stage.GetPrimAtPath(f"/LayeredGround/Layer_{layer:03d}")
    return [UsdGeom.Mesh(c) for c in prim.GetChildren() if c.IsA(UsdGeom.Mesh) and c.GetName().startswith("Tile_")]


def covers(stage: Usd.Stage, layer: int):
    """The rest cover's block meshes of one layer of a v7 bake, in name order."""
    prim = stage.GetPrimAtPath(f"/LayeredGround/Layer_{layer:03d}")
    return [UsdGeom.Mesh(c) for c in prim.GetChildren() if c.IsA(UsdGeom.Mesh) and c.GetName().startswith("Cover_")]


def world_points(mesh: UsdGeom.Mesh, t=Usd.TimeCode.EarliestTime()) -> np.ndarray:
    """(N, 3) float64 — the mesh's points at t in world space (its layer's translate applied)."""
    pts = np.asarray(mesh.GetPointsAttr().Get(t), dtype=np.float64)
    m = np.array(mesh.ComputeLocalToWorldTransform(t), dtype=np.float64)  # row-vector convention
    return pts @ m[:3, :3] + m[3, :3]


def face_centres(mesh: UsdGeom.Mesh, t=Usd.TimeCode.EarliestTime()) -> np.ndarray:
    """(F, 3) float64 — centre of each quad, world space."""
    pts = world_points(mesh, t)
    idx = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), dtype=np.int64).reshape(-1, 4)
    return pts[idx].mean(axis=1)


def carved_faces(mesh: UsdGeom.Mesh, t) -> np.ndarray:
    """(F,) bool — faces carved at time t, from holeIndices."""
    n = len(mesh.GetFaceVertexCountsAttr().Get())
    out = np.zeros(n, dtype=bool)
    holes = mesh.GetHoleIndicesAttr().Get(t)
    if holes:
        out[np.asarray(holes)] = True
    return out


def first_time(mesh_attr) -> float:
    return mesh_attr.GetTimeSamples()[0]


@pytest.fixture
def sample(tmp_path):
    """Copy a sample stage into tmp_path and return its path."""
    def _copy(name: str) -> Path:
        dst = tmp_path / f"{name}.usda"
        copy_sample(name, dst)  # with its crate cache, if it sublayers one
        return dst
    return _copy


def read_layer(stage: Usd.Stage, layer: int, t: float):
    """Assemble one layer at time t from its tiles, in the ground frame of a Z-up stage.

    Returns (heights (nv + 1, nu + 1), carved (nv, nu) bool, normals (nv + 1, nu + 1, 3)).
    """
    grid = stage.GetPrimAtPath("/LayeredGround").GetCustomDataByKey("layeredGround:grid")
    nu, nv, T = grid["nu"], grid["nv"], grid["tile"]
    h = np.full((nv + 1, nu + 1), np.nan)
    n = np.full((nv + 1, nu + 1, 3), np.nan)
    carved = np.zeros((nv, nu), dtype=bool)
    for mesh in tiles(stage, layer):
        r, c = (int(x) for x in mesh.GetPrim().GetName().split("_")[1:])
        j0, i0 = r * T, c * T
        fh, fw = min(T, nv - j0), min(T, nu - i0)
        pts = world_points(mesh, t).reshape(fh + 1, fw + 1, 3)
        h[j0:j0 + fh + 1, i0:i0 + fw + 1] = pts[..., 2]
        nn = np.asarray(UsdGeom.PrimvarsAPI(mesh).GetPrimvar("normals").Get(t)).reshape(fh + 1, fw + 1, 3)
        n[j0:j0 + fh + 1, i0:i0 + fw + 1] = nn
        carved[j0:j0 + fh, i0:i0 + fw] = carved_faces(mesh, t).reshape(fh, fw)
    if np.isnan(h).any():  # v7: the tiles under the rest cover, from its blocks' vertices
        x0, y0, du, dv = (grid[k] for k in ("x0", "y0", "du", "dv"))
        for mesh in covers(stage, layer):
            pts = world_points(mesh, t)
            nn = np.asarray(UsdGeom.PrimvarsAPI(mesh).GetPrimvar("normals").Get(t)).reshape(-1, 3)
            fi, fj = (pts[:, 0] - x0) / du, (pts[:, 1] - y0) / dv
            on = (np.abs(fi - np.round(fi)) < 1e-3) & (np.abs(fj - np.round(fj)) < 1e-3)  # not a fan's centre
            i, j = np.round(fi[on]).astype(int), np.round(fj[on]).astype(int)
            h[j, i], n[j, i] = pts[on, 2], nn[on]
        for r in range(-(-nv // T)):  # a coarse block holds a flat tile's corners: one height, one normal
            for c in range(-(-nu // T)):
                block = (slice(r * T, min(nv, r * T + T) + 1), slice(c * T, min(nu, c * T + T) + 1))
                if np.isnan(h[block]).any():
                    known = ~np.isnan(h[block])
                    assert known.any() and np.ptp(h[block][known]) == 0, f"tile {r}, {c} is not covered flat"
                    n[block] = n[block][known][0]
                    h[block] = h[block][known][0]
    return h, carved, n
