"""``--resume``: a bake stopped, crashed or killed partway, then resumed, is
the same file as a bake that was never interrupted (``diff`` with zero
tolerance), and a partial file that does not belong to the bake is refused.
"""

from __future__ import annotations

import math
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdGeom

from usd_layered_ground.baking.baker import Baker, BakeRequest
from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.errors import Interrupted
from usd_layered_ground.params import ParamSources
from samples import authoring as A
from usd_layered_ground.usd.contract import RESUME_PATH
from usd_layered_ground.output.partial import read_record
from usd_layered_ground.tools.validate import validate_file

from ..conftest import ROOT, SAMPLES
from ..helpers import FAST, cli, digest, leftovers, one_error_line, shot, start


def request(inp, out, *, resume=False, skip=False, frames=None, **params):
    p = {"cell_size": 0.05, "layer_count": 5, "tile_size": 8, "save_every": 4, **params}
    return BakeRequest(str(inp), str(out), ParamSources(above=[("test", p)]), stage_params=False, frames=frames, overwrite=True,
                       resume=resume, skip_bad_frames=skip)


def bake_stopped(req: BakeRequest, after: int) -> Interrupted:
    """Bake, asking to stop (as SIGTERM does) once frame number ``after`` is done."""
    baker = Baker(req)

    def progress(done, total, t):
        if done == after:
            baker.request_stop(signal.SIGTERM)

    with pytest.raises(Interrupted) as info:
        baker.run(progress)
    return info.value


def reference(tmp_path, inp, out_name, **kw):
    """The uninterrupted bake, made in a sibling folder so relative paths match."""
    folder = tmp_path / "ref"
    folder.mkdir(exist_ok=True)
    src = folder / inp.name
    if not src.exists():
        shutil.copy(inp, src)
    ref = folder / out_name
    Baker(request(src, ref, **kw)).run()
    return ref


def same(a, b) -> bool:
    d = diff_files(a, b, rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)
    return True


def y_up_mesh_shot(path):
    """A Y-up, centimetre stage: a deforming mesh worm and a ball, crossing."""
    import trimesh

    st = A.new_stage(str(path), start=1, end=14, up="Y", meters_per_unit=0.01)
    A.add_ground(st, "/World/Ground", size=(100, 100))
    A.add_sphere(st, "/World/Ball", 14, [(1, (-35, 10, 20)), (7, (0, 0, -8)), (14, (35, -10, 12))])
    ico = trimesh.creation.icosphere(subdivisions=1, radius=12)
    v = np.asarray(ico.vertices)
    frames = {t: v * [1.0 + 0.3 * math.sin(t), 1.0, 1.0] + [10.0 - 3 * t, -20 + 2 * t, 4 - t]
              for t in range(1, 15)}
    frames = {t: np.stack([p[:, 0], p[:, 2], -p[:, 1]], axis=1) for t, p in frames.items()}  # to Y up
    A.add_mesh(st, "/World/Worm", v, np.asarray(ico.faces), points_by_time=frames)
    st.Save()
    return path


SCENARIOS = {
    # name: (stage maker, output name, stop after frame, bake parameters)
    "tunnel-usdc": ("ball_tunnel", "o.usdc", 10, {}),
    "tunnel-usda": ("ball_tunnel", "o.usda", 9, {"save_every": 9}),
    "at-a-checkpoint": ("ball_tunnel", "o.usdc", 12, {}),
    "one-frame-left": ("ball_drop", "o.usdc", 35, {"save_every": 5}),
    "every-frame": ("ball_angle", "o.usdc", 5, {"save_every": 1}),
    "y-up-mesh-sand": ("y_up_mesh", "o.usdc", 7, {"preset": "sand", "cell_size": 5, "save_every": 3}),
    "surface-euclidean": ("ball_surface", "o.usdc", 20, {"ring_metric": "euclidean", "save_every": 6}),
    "tunnel-holes-topology": ("ball_tunnel", "o.usdc", 40, {"holes": "topology", "save_every": 7}),
    "tunnel-holes-both": ("ball_tunnel", "o.usda", 40, {"holes": "both", "save_every": 7}),
}


@pytest.mark.parametrize("name", SCENARIOS)
def test_stopped_then_resumed_equals_uninterrupted(tmp_path, name):
    stage, out_name, after, params = SCENARIOS[name]
    inp = tmp_path / "in.usda"
    if stage == "y_up_mesh":
        y_up_mesh_shot(inp)
    else:
        shutil.copy(SAMPLES / f"{stage}.usda", inp)
    out = tmp_path / out_name
    exc = bake_stopped(request(inp, out, **params), after)
    assert exc.exit_code == 143 and "is kept with frames" in str(exc)
    partial = tmp_path / out_name.replace(".", ".partial.")
    assert not out.exists() and partial.exists()
    record = read_record(partial)
    assert record["next"] == after, "a stop saves the frame it finished"
    report = Baker(request(inp, out, resume=True, **params)).run()
    assert report.resumed_at == after
    assert not partial.exists() and not (tmp_path / f"{out_name}.lock").exists()
    ref = reference(tmp_path, inp, out_name, **params)
    assert same(out, ref)
    assert Sdf.Layer.OpenAsAnonymous(str(out)).GetPrimAtPath(RESUME_PATH) is None
    assert validate_file(out) == []


def test_a_failed_final_save_resumes_to_just_the_final_save(tmp_path, monkeypatch):
    from usd_layered_ground.errors import WriteError
    from usd_layered_ground.output import writer

    inp = tmp_path / "in.usda"
    shutil.copy(SAMPLES / "ball_drop.usda", inp)
    out = tmp_path / "o.usdc"

    def full(self):
        raise OSError(28, "No space left on device", str(self.partial))

    monkeypatch.setattr(writer.Writer, "finish", full)
    with pytest.raises(WriteError, match="No space left on device; the partial bake .* is kept with "
                                         "frames 1 to 36"):
        Baker(request(inp, out, save_every=6)).run()
    monkeypatch.undo()
    report = Baker(request(inp, out, resume=True, save_every=6)).run()
    assert report.resumed_at == 36 and report.frames == []
    assert same(out, reference(tmp_path, inp, "o.usdc", save_every=6))


def test_stopped_twice_and_resumed_twice(tmp_path):
    inp = tmp_path / "in.usda"
    shutil.copy(SAMPLES / "ball_slide.usda", inp)
    out = tmp_path / "o.usdc"
    bake_stopped(request(inp, out, save_every=5), 7)
    bake_stopped(request(inp, out, resume=True, save_every=5), 19)
    Baker(request(inp, out, resume=True, save_every=5)).run()
    assert same(out, reference(tmp_path, inp, "o.usdc", save_every=5))


def test_resume_after_skipped_frames_remembers_them(tmp_path):
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), start=1, end=12)
    A.add_ground(st, "/World/Ground", size=(1, 1))
    ball = A.add_sphere(st, "/World/Ball", 0.15, [(t, (-0.3 + 0.05 * t, 0, 0.1)) for t in range(1, 13)])
    UsdGeom.Xformable(ball).GetOrderedXformOps()[0].Set(Gf.Vec3d(math.nan, 0, 0), 6)
    st.Save()
    out = tmp_path / "o.usdc"
    with pytest.warns(UserWarning, match="at time 6"):
        bake_stopped(request(inp, out, skip=True, save_every=2), 6)
    record = read_record(tmp_path / "o.partial.usdc")
    assert record["skipped"] == {"/World/Ball": [1, 6.0, 6.0]} and record["prev"] == []
    Baker(request(inp, out, skip=True, resume=True, save_every=2)).run()
    with pytest.warns(UserWarning, match="at time 6"):
        ref = reference(tmp_path, inp, "o.usdc", skip=True, save_every=2)
    assert same(out, ref)


# ----------------------------------------------------------------------
# Refusals


@pytest.fixture
def stopped(tmp_path):
    """ball_tunnel stopped after frame 10; returns (in, out, partial, digest of the partial)."""
    inp = tmp_path / "in.usda"
    shutil.copy(SAMPLES / "ball_tunnel.usda", inp)
    out = tmp_path / "o.usdc"
    bake_stopped(request(inp, out, layer_count=4, save_every=4), 10)
    partial = tmp_path / "o.partial.usdc"
    return inp, out, partial, digest(partial)


BASE = ["--cell-size", "0.05", "--layer-count", "4", "--tile-size", "8", "-q"]


def _params(tmp_path, text="save_every = 4\n"):
    p = tmp_path / "p.toml"
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize("case, needle", [
    ("layers", "it was baked with layers = 4, not 5"),
    ("frames", "it was baked with frames = [1.0, 72.0], not [1.0, 60.0]"),
    ("save_every", "it was baked with save_every = 4, not 5"),
    ("skip", "it was baked with skip_bad_frames = false, not true"),
    ("input-changed", "changed since the partial bake began"),
    ("other-input", "it was baked from @in.usda@, not @other.usda@"),
    ("damaged", "is damaged"),
])
def test_resume_refuses_a_partial_of_another_bake(tmp_path, stopped, case, needle):
    inp, out, partial, before = stopped
    flags = [*BASE, "--params", _params(tmp_path), "--resume"]
    src = inp
    if case == "layers":
        flags[3] = "5"
    elif case == "frames":
        flags += ["--frames", "1:60"]
    elif case == "save_every":
        flags[flags.index("--params") + 1] = _params(tmp_path, "save_every = 5\n")
    elif case == "skip":
        flags.append("--skip-bad-frames")
    elif case == "input-changed":
        text = inp.read_text()
        assert "(-0.45, 0, -0.12)" in text  # the ball's key at frame 18, moved 1 cm down
        inp.write_text(text.replace("(-0.45, 0, -0.12)", "(-0.45, 0, -0.13)", 1))
    elif case == "other-input":
        src = tmp_path / "other.usda"
        shutil.copy(inp, src)
    elif case == "damaged":
        data = partial.read_bytes()
        partial.write_bytes(data[: len(data) // 2])
        before = digest(partial)
    code, err = cli("bake", src, out, *flags)
    assert code == 2, err
    line = one_error_line(err)
    assert line.startswith(f"usdlayer: error: the partial bake @{partial}@ is not this bake's: ") or \
        (case == "damaged" and f"the partial bake @{partial}@ is damaged" in line)
    assert needle in line, line
    assert line.endswith("pass --restart to bake from the first frame"), line
    assert digest(partial) == before, "a refused resume leaves the partial file as it was"
    assert not out.exists() and not (tmp_path / "o.usdc.lock").exists()
    # Without --resume, and with --overwrite (which concerns OUT only), the same refusal.
    flags.remove("--resume")
    code, again = cli("bake", src, out, *flags, "--overwrite")
    assert code == 2 and one_error_line(again) == line
    assert digest(partial) == before


def test_resume_with_the_same_command_continues(tmp_path, stopped):
    inp, out, partial, _ = stopped
    code, err = cli("bake", inp, out, *BASE, "--params", _params(tmp_path), "--resume")
    assert code == 0, err
    assert same(out, reference(tmp_path, inp, "o.usdc", layer_count=4, save_every=4))


def test_resume_without_a_partial_bakes_from_the_first_frame(tmp_path):
    inp = shot(tmp_path / "in.usda")
    out = tmp_path / "o.usdc"
    code, err = cli("bake", inp, out, *FAST, "--resume")
    assert code == 0
    assert err == f"usdlayer: warning: --resume: the partial bake @{tmp_path / 'o.partial.usdc'}@ " \
                  f"does not exist; baking from the first frame\n"
    code, err = cli("bake", inp, tmp_path / "p.usdc", *FAST)
    assert code == 0 and same(out, tmp_path / "p.usdc")


def test_the_same_command_again_continues_its_partial_and_says_so(tmp_path, stopped):
    """A farm's retry that forgets --resume, and passes --overwrite on every attempt, loses nothing."""
    inp, out, partial, _ = stopped
    code, err = cli("bake", inp, out, *BASE, "--params", _params(tmp_path), "--overwrite")
    assert code == 0, err
    assert f"usdlayer: warning: continuing the partial bake @{partial}@ after frame 10, which an " \
           f"earlier run of this bake left (pass --restart to bake from the first frame instead)" in err
    assert "resumed at frame 11, 62 frames this run" in err
    assert leftovers(tmp_path, inp, out, tmp_path / "p.toml") == set()
    code, _ = cli("bake", inp, tmp_path / "whole.usdc", *BASE, "--params", _params(tmp_path))
    assert code == 0 and same(out, tmp_path / "whole.usdc")


def test_restart_discards_the_partial_and_bakes_from_the_first_frame(tmp_path, stopped):
    inp, out, partial, _ = stopped
    code, err = cli("bake", inp, out, *BASE, "--params", _params(tmp_path), "--restart")
    assert code == 0, err
    assert f"usdlayer: warning: --restart: discarding the partial bake @{partial}@, which holds frames " \
           f"up to 10" in err
    assert "resumed" not in err
    assert leftovers(tmp_path, inp, out, tmp_path / "p.toml") == set()


# ----------------------------------------------------------------------
# Issue 5: SIGKILL from a subprocess, resume, diff


def test_sigkill_mid_bake_then_resume_equals_an_uninterrupted_bake(tmp_path):
    inp = tmp_path / "in.usda"
    shutil.copy(SAMPLES / "ball_tunnel.usda", inp)
    out = tmp_path / "o.usdc"
    params = _params(tmp_path, "save_every = 5\n")
    flags = ["--cell-size", "0.05", "--layer-count", "6", "--tile-size", "8", "--params", params, "-q"]
    # Hang inside frame 23 (after checkpoints at 5, 10, 15, 20), then SIGKILL.
    proc = start("bake", inp, out, *flags, env={"DRIVER_AT": "frame:23", "DRIVER_DO": "hang"})
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(30) == -signal.SIGKILL
    partial = tmp_path / "o.partial.usdc"
    assert not out.exists() and partial.exists() and (tmp_path / "o.usdc.lock").exists()
    assert read_record(partial)["next"] == 20
    res = subprocess.run([sys.executable, "-m", "usd_layered_ground.cli", "bake", str(inp), str(out),
                          *flags[:-1], "--resume"], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert "took over the stale lock" in res.stderr and "resumed at frame 21, " in res.stderr
    ref = reference(tmp_path, inp, "o.usdc", layer_count=6, save_every=5)
    assert same(out, ref)
    res = subprocess.run([sys.executable, "-m", "usd_layered_ground.cli", "diff", str(out), str(ref),
                          "--rtol", "0", "--atol", "0"], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stdout
    assert leftovers(tmp_path, inp, out, tmp_path / "p.toml", tmp_path / "ref") == set()


def test_sigkill_before_the_first_checkpoint_bakes_again_from_the_start(tmp_path):
    inp = shot(tmp_path / "in.usda")
    out = tmp_path / "o.usdc"
    proc = start("bake", inp, out, *FAST, env={"DRIVER_AT": "frame:2", "DRIVER_DO": "hang"})
    proc.kill()
    proc.wait(30)
    partial = tmp_path / "o.partial.usdc"
    assert partial.exists() and read_record(partial) is None
    code, err = cli("bake", inp, out, *FAST, "--resume")
    assert code == 0
    assert "holds no complete frame yet; baking from the first frame" in err
    code, _ = cli("bake", inp, tmp_path / "p.usdc", *FAST)
    assert same(out, tmp_path / "p.usdc")
