"""The three kinds of art direction in one bake: painted softness, a collider's own rule
parameters and accumulationRate together, as ``usdlayer info`` and ``validate`` read them."""

from __future__ import annotations

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

from samples import authoring as A
from usd_layered_ground.cli import main
from usd_layered_ground.tools.info import info_text
from usd_layered_ground.usd import contract as C

from ..conftest import read_layer

FLAGS = ["--cell-size", "0.05", "--layer-count", "4", "--tile-size", "8", "-qq"]


def _shot(path):
    """A heavy ball (its own displacementScale 0) at x = -0.6 and a light one at x = 0.6 sink
    in and leave by frame 10, on a 3 x 1 ground of 30 x 30 quads, rigid for |x| <= 0.1 (a
    road between them) and for x > 0.55 (under half the light ball); fresh matter falls at
    3 layer spacings a second."""
    st = A.new_stage(str(path), up="Z", start=1, end=20)
    g = A.add_ground(st, "/World/Ground", size=(3.0, 1.0), divisions=30)
    x = np.asarray(g.GetPointsAttr().Get(), dtype=np.float64)[:, 0]
    soft = np.where((np.abs(x) <= 0.1 + 1e-9) | (x > 0.55), 0.0, 1.0)
    UsdGeom.PrimvarsAPI(g).CreatePrimvar("layeredGround:softness", Sdf.ValueTypeNames.FloatArray,
                                         UsdGeom.Tokens.vertex).Set(Vt.FloatArray(soft.tolist()))
    g.GetPrim().CreateAttribute("layeredGround:accumulationRate", Sdf.ValueTypeNames.Float).Set(3.0)
    for name, at in (("Heavy", -0.6), ("Light", 0.6)):
        A.add_sphere(st, f"/World/{name}", 0.15, [(1, (at, 0.0, 0.3)), (6, (at, 0.0, 0.02)), (10, (at, 0.0, 0.5))])
    heavy = st.GetPrimAtPath("/World/Heavy")
    heavy.AddAppliedSchema("LayeredGroundColliderAPI")
    heavy.CreateAttribute("layeredGround:displacementScale", Sdf.ValueTypeNames.Float).Set(0.0)
    st.Save()
    return path


def test_softness_own_rules_and_accumulation_bake_together_and_info_names_each(tmp_path):
    """Stamped v8 and valid; info names each kind; no rigid face is carved at any frame in
    any layer, while both balls carve the soft ground; the heavy ball, whose own scale is 0,
    raises nothing; the holes fill back in once the balls are gone."""
    inp, out = _shot(tmp_path / "shot.usda"), tmp_path / "out.usdc"
    assert main(["bake", str(inp), str(out), *FLAGS]) == 0
    assert main(["validate", str(out)]) == 0
    b = C.open_bake(str(out))
    assert b.version == C.ART_VERSION
    line = next(x for x in info_text(str(out)).splitlines() if x.startswith("art direction: "))
    assert line == ("art direction: painted softness (primvars:layeredGround:softness); 1 collider with "
                    "rules of its own (displacementScale); accumulationRate 3 layer spacings a second")
    g = b.grid
    xf = g.x0 + (np.arange(g.nu) + 0.5) * g.du  # face centres
    xv = g.x0 + np.arange(g.nu + 1) * g.du  # vertices
    rigid = (np.abs(xf) < 0.1) | (xf > 0.55)
    stage = Usd.Stage.Open(str(out))
    open_at = {}
    for t in range(1, 21):
        open_ = np.stack([read_layer(stage, k, t)[1] for k in range(4)])
        assert not open_[:, :, rigid].any(), t  # softness 0: never carved, whatever else acts
        open_at[t] = int(open_.sum())
        heights = read_layer(stage, 0, t)[0]
        assert np.all(heights[:, np.abs(xv + 0.6) < 0.45] <= 0.0), t  # the heavy ball's rise: none
    assert open_at[6] > 0 and open_at[20] < open_at[10], open_at  # carved, then filled back in
