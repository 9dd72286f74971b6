"""Bad UsdSkel input: one line naming the prim (and the time), SceneError at
detection when it can never work, ColliderFrameError at the frame it breaks
(so ``--skip-bad-frames`` skips it); no traceback, no USD noise, no output."""

from __future__ import annotations

import subprocess
import sys

import pytest
from pxr import Gf, UsdSkel

from usd_layered_ground.baking.baker import BakeRequest, bake
from usd_layered_ground.errors import ColliderFrameError, SceneError
from usd_layered_ground.params import ParamSources
from usd_layered_ground.shot.read import read_input

from ..conftest import ROOT
from .test_skel import GRID, skinned_stage


def _broken(path, case):
    stage = skinned_stage(path)
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/World/Char/Skel"))
    body = UsdSkel.BindingAPI(stage.GetPrimAtPath("/World/Char/Body"))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/World/Char/Skel/Anim"))
    if case == "no joints":
        skel.GetJointsAttr().Set([])
    elif case == "animation missing":
        UsdSkel.BindingAPI(skel.GetPrim()).GetAnimationSourceRel().SetTargets(["/World/Char/Nope"])
    elif case == "animation without rotations":
        anim.GetRotationsAttr().Clear()
    elif case == "no pose at all":
        UsdSkel.BindingAPI(skel.GetPrim()).GetAnimationSourceRel().ClearTargets(True)
        skel.GetRestTransformsAttr().Clear()
    elif case == "skeleton missing":
        body.GetSkeletonRel().SetTargets(["/World/Char/NoSkel"])
    elif case == "joint index out of range":
        pv = body.GetJointIndicesPrimvar()
        v = list(pv.Get())
        v[5] = 7
        pv.Set(v)
    elif case == "nan":
        t = list(anim.GetTranslationsAttr().Get(3))
        t[1] = Gf.Vec3f(float("nan"), 0, 0)
        anim.GetTranslationsAttr().Set(t, 3)
    elif case == "index out of range at frame 3":
        pv = body.GetJointIndicesPrimvar()
        good = list(pv.Get())
        bad = list(good)
        bad[5] = 3
        pv.Set(good, 1)
        pv.Set(good, 2)
        pv.Set(bad, 3)
        pv.Set(good, 4)
    stage.Save()
    return path


AT_DETECTION = {
    "no joints": "skeleton </World/Char/Skel> has no joints",
    "animation missing": "skeleton </World/Char/Skel>: skel:animationSource targets </World/Char/Nope>, "
                         "which is not a SkelAnimation",
    "animation without rotations": "animation </World/Char/Skel/Anim> of skeleton </World/Char/Skel> "
                                   "has no rotations",
    "no pose at all": "skeleton </World/Char/Skel> has no animation (skel:animationSource) and no "
                      "restTransforms",
    "skeleton missing": "</World/Char/Body> is bound (skel:skeleton) to </World/Char/NoSkel>, which is not "
                        "a Skeleton",
    "joint index out of range": "skinned mesh </World/Char/Body> has joint index 7 "
                                "(primvars:skel:jointIndices[5]), out of range of its 3 joints (0..2)",
}


@pytest.mark.parametrize("case", list(AT_DETECTION))
def test_a_skeleton_that_can_never_pose_is_a_scene_error_at_detection(tmp_path, case):
    inp = _broken(tmp_path / "in.usda", case)
    with pytest.raises(SceneError) as got:
        read_input(str(inp))
    assert not isinstance(got.value, ColliderFrameError)
    msg = str(got.value)
    assert AT_DETECTION[case] in msg and "\n" not in msg


@pytest.mark.parametrize("case, what", [
    ("nan", "has a non-finite transform for joint 'hip/knee' at time 3 (animation </World/Char/Skel/Anim>)"),
    ("index out of range at frame 3", "has joint index 3 (primvars:skel:jointIndices[5]) at time 3, out of "
                                      "range of its 3 joints"),
])
def test_a_bad_frame_is_a_collider_frame_error_at_that_time(tmp_path, case, what):
    inp = _broken(tmp_path / "in.usda", case)
    src = read_input(str(inp)).colliders[0]
    src.pose(2.0)
    src.pose(4.0)
    with pytest.raises(ColliderFrameError) as got:
        src.pose(3.0)
    assert got.value.path == "/World/Char/Body" and got.value.time == 3.0
    assert what in str(got.value) and "</World/Char/Body>" in str(got.value)
    # --skip-bad-frames: the collider is left out at that frame only
    with pytest.warns(UserWarning, match=r"at time 3\b.*; collider </World/Char/Body> is ignored at that frame"):
        report = _bake_skipping(inp, tmp_path / "o.usdc")
    sampled = {f.time for f in report.frames if "/World/Char/Body" in f.sample_times}
    assert sampled == {1.0, 2.0, 4.0, 5.0, 6.0}


def _bake_skipping(inp, out):
    p = ParamSources(above=[("test", GRID)])
    return bake(BakeRequest(str(inp), str(out), p, stage_params=False, overwrite=True, skip_bad_frames=True))


@pytest.mark.parametrize("case", ["nan", "skeleton missing"])
def test_the_cli_says_one_line_and_leaves_nothing(tmp_path, case):
    inp = _broken(tmp_path / "in.usda", case)
    out = tmp_path / "o.usdc"
    proc = subprocess.run([sys.executable, "-m", "usd_layered_ground.cli", "bake", str(inp), str(out),
                           "--cell-size", "0.05", "--layer-count", "3", "--tile-size", "8", "-q"],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 1
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr and "Warning: in " not in proc.stderr
    assert "</World/Char/" in lines[0] and ("at time 3" in lines[0] or case != "nan")
    assert {p.name for p in tmp_path.iterdir()} == {"in.usda"}
