"""The crowd (benchmark W8, samples/crowd.py): instanceable SkelRoots of one
walker asset, each binding its own offset reference of one walk cycle on its
instance root, bake as usd-core's UsdSkel skins each instance: the bake equals
the bake of the crowd made plain (not instanced) and skinned by
``UsdSkel.BakeSkinning``, and no two instances share a pose."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdSkel

from samples.crowd import make_crowd, production_body
from usd_layered_ground.shot.read import read_input
from usd_layered_ground.shot.skinning import SkinnedGprim
from usd_layered_ground.tools.diff import diff_files

from ..conftest import run_bake

GRID = dict(cell_size=0.02, layer_count=4, layer_spacing=0.01, tile_size=16, max_substeps=1)
WALKERS = 3


def _crowd(path, frames=5):
    """Three half-metre walkers on a 1.6 m ground, their feet 2 cm deep."""
    return make_crowd(str(path), walkers=WALKERS, frames=frames, triangles=800, height=0.5, speed=0.35,
                      ground=(1.6, 1.6), sink=0.02)


def _plain_baked_copy(src, dst):
    """The crowd with its instance roots not instanceable, then ``UsdSkel.BakeSkinning``:
    plain meshes with time-sampled points, the instances' walk and offsets applied by UsdSkel."""
    dst.write_bytes(src.read_bytes())
    for asset in ("_walker.usdc", "_walk.usdc"):
        (dst.parent / (dst.stem + asset)).write_bytes((src.parent / (src.stem + asset)).read_bytes())
    stage = Usd.Stage.Open(str(dst))
    for k in range(WALKERS):
        stage.GetPrimAtPath(f"/World/Crowd/Walker_{k:02d}").SetInstanceable(False)
    assert UsdSkel.BakeSkinning(stage.Traverse())
    stage.Save()
    assert stage.GetPrimAtPath("/World/Crowd/Walker_00").GetTypeName() == "Xform"


def test_the_crowd_is_instanced_one_prototype_each_its_own_animation(tmp_path):
    _crowd(tmp_path / "crowd.usda")
    got = read_input(str(tmp_path / "crowd.usda"))
    stage = got.scene.stage
    assert len(stage.GetPrototypes()) == 1
    assert [c.path for c in got.colliders] == [f"/World/Crowd/Walker_{k:02d}/Body" for k in range(WALKERS)]
    for k, c in enumerate(got.colliders):
        assert isinstance(c, SkinnedGprim) and c.prim.IsInstanceProxy()
        assert c.skel_query.GetAnimQuery().GetPrim().GetPath() == f"/World/Anims/Walk_{k:02d}"


@pytest.mark.filterwarnings("ignore:collider")
def test_the_crowds_bake_equals_the_bake_of_its_plain_bakeskinning_copy(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    inp, copy = tmp_path / "a" / "crowd.usda", tmp_path / "b" / "crowd.usda"
    _crowd(inp)
    _plain_baked_copy(inp, copy)
    ra = run_bake(inp, tmp_path / "a" / "out.usdc", **GRID)
    rb = run_bake(copy, tmp_path / "b" / "out.usdc", **GRID)
    assert ra.colliders == rb.colliders == [f"/World/Crowd/Walker_{k:02d}/Body" for k in range(WALKERS)]
    assert ra.seconds["skinning"] > 0 and rb.seconds["skinning"] == 0  # the copy skins nothing
    assert sum(f.carved_faces_new for f in ra.frames) > 0  # the oracle has something to compare
    d = diff_files(str(tmp_path / "a" / "out.usdc"), str(tmp_path / "b" / "out.usdc"), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)


@pytest.mark.filterwarnings("ignore:collider")
def test_each_instance_is_the_one_walk_cycle_at_its_own_offset_and_no_two_share_a_pose(tmp_path):
    info = _crowd(tmp_path / "crowd.usda", frames=8)
    got = read_input(str(tmp_path / "crowd.usda")).colliders
    for t in (2.0, 3.5, 5.25):
        xf = UsdGeom.XformCache(t)
        local = [c.points(t, xf) for c in got]  # each in its own (the prototype's) mesh frame
        for a, b in itertools.combinations(local, 2):
            assert np.abs(a - b).max() > 1e-3
        for k in range(1, WALKERS):
            # instance k at t poses as instance 0 at t + its offset: one cycle, offset in time
            t0 = t + info["offsets"][k]
            np.testing.assert_allclose(local[k], got[0].points(t0, UsdGeom.XformCache(t0)), rtol=0, atol=1e-6)
        world = [c.pose(t).ground_vertices for c in got]
        for a, b in itertools.combinations(world, 2):  # each on its own path, apart
            assert np.linalg.norm(a.mean(0) - b.mean(0)) > 0.3


@pytest.mark.filterwarnings("ignore:collider")
def test_a_production_body_has_faces_flipped_and_non_manifold_vertices(tmp_path):
    from samples.make_samples import make_walk

    make_walk(str(tmp_path / "w.usda"), frames=2)
    before = read_input(str(tmp_path / "w.usda")).colliders[0].pose(1.0).shape
    info = production_body(str(tmp_path / "w.usda"))
    with pytest.warns(UserWarning, match="face.s. wound against the rest of their surface"):
        after = read_input(str(tmp_path / "w.usda")).colliders[0].pose(1.0).shape
    assert info["flipped"] == len(before.triangles[::10])
    assert len(after.triangles) == len(before.triangles) + info["fins"] + 4
    # an edge that three or more faces share: the fins'
    e = np.sort(after.triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, n = np.unique(e, axis=0, return_counts=True)
    assert (n >= 3).sum() >= info["fins"]
    # the flipped faces are turned back before the inside test (core.mesh.rewound_faces): the
    # body's loops are its holes' and the fins' few, not one around every flipped face
    assert after.rewound_faces == info["flipped"]
    assert before.boundary.count < after.boundary.count < 2 * before.boundary.count
