"""A TD's real-shot cases: an OUT the shot composes, a partial bake's info and
validate, an instanced ground, a resumed run's report, a metre asset in a cm
shot, PointInstancer instances named back, and --collider hints."""

from __future__ import annotations

import json
import shutil
import signal
from pathlib import Path

import pytest
from pxr import Sdf, Usd, UsdGeom

from samples import authoring as A

from .test_faults import FAST, cli, digest, leftovers, one_error_line, shot


# ----------------------------------------------------------------------
# 1. An OUT the input composes is refused


def _asset(path: Path) -> Path:
    st = A.new_stage(str(path), start=1, end=12)
    A.add_sphere(st, "/Ball", 0.15, [(1, (-0.25, 0.0, 0.25)), (12, (0.25, 0.05, -0.08))])
    st.SetDefaultPrim(st.GetPrimAtPath("/Ball"))
    st.Save()
    return path


@pytest.mark.parametrize("arc", ["reference", "payload", "sublayer"])
def test_an_out_that_the_input_composes_is_refused_before_anything_is_written(tmp_path, arc):
    asset = _asset(tmp_path / "ball_asset.usda")
    inp = shot(tmp_path / "ref.usda", collider=None)
    layer = Sdf.Layer.FindOrOpen(str(inp))
    if arc == "sublayer":
        layer.subLayerPaths.append("ball_asset.usda")
    else:
        prim = Sdf.CreatePrimInLayer(layer, "/World/Ball")
        prim.specifier = Sdf.SpecifierDef
        items = prim.referenceList if arc == "reference" else prim.payloadList
        items.Prepend(Sdf.Reference("ball_asset.usda") if arc == "reference" else Sdf.Payload("ball_asset.usda"))
    layer.Save()
    before, shot_before = digest(asset), digest(inp)
    code, err = cli("bake", inp, asset, *FAST, "--overwrite")
    assert code == 2, err
    line = one_error_line(err)
    assert "ball_asset.usda@" in line and "composes" in line and "ref.usda@" in line, line
    assert digest(asset) == before and digest(inp) == shot_before
    assert leftovers(tmp_path, inp, asset) == set()
    out = tmp_path / "out.usdc"  # any other OUT bakes
    code, err = cli("bake", inp, out, *FAST)
    assert code == 0, err
