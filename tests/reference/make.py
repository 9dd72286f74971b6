"""The reference set: bakes made once, before a redesign, that the redesigned
code must reproduce bit for bit (``usdlayer diff --rtol 0 --atol 0``).

    python -m tests.reference.make          (from the repository root)

writes ``tests/reference/inputs/*.usda`` (only those missing: the inputs are
frozen once made) and ``tests/reference/baked/*.usdc``. Every bake goes
through the command line, so the set stays comparable whatever the code
inside looks like. ``tests/test_reference.py`` bakes every case again and
compares. Regenerate only on purpose, with the reason in the commit message.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
HERE = ROOT / "tests" / "reference"
INPUTS = HERE / "inputs"
BAKED = HERE / "baked"
SAMPLE_NAMES = ("ball_drop", "ball_angle", "ball_slide", "ball_surface", "ball_tunnel", "xing")
SMALL = ["--cell-size", "0.05", "--layer-count", "6", "--tile-size", "16"]

#: name -> (input file under inputs/, extra bake arguments, a --params TOML or None, stop after frame)
CASES: dict[str, tuple[str, list[str], str | None, int | None]] = {}
for _name in SAMPLE_NAMES:
    for _preset in ("mud", "snow", "sand"):
        CASES[f"{_name}-{_preset}"] = (f"{_name}.usda", SMALL + ["--preset", _preset], None, None)
CASES["ball_drop-euclidean"] = ("ball_drop.usda", SMALL, 'ring_metric = "euclidean"\n', None)
CASES["ball_drop-conserve"] = ("ball_drop.usda", SMALL, "conserve = true\ncompression = 0.2\n", None)
CASES["w1-small"] = ("w1_small.usda", ["--layer-count", "32"], None, None)
CASES["w3-small"] = ("w3_small.usda", ["--layer-count", "32"], None, None)
CASES["yup-cm-rigid-mesh"] = ("yup_cm_mesh.usda", ["--cell-size", "4cm", "--layer-count", "10", "--tile-size", "16"], None, None)
CASES["tunnel-sigterm-resumed"] = ("ball_tunnel.usda", SMALL, None, 30)
# hole outlines on the colliders' contours (contract v9): an analytic sphere and a rigid mesh
CASES["w1-small-contour"] = ("w1_small.usda", ["--layer-count", "32", "--outline", "contour"], None, None)
CASES["yup-cm-rigid-mesh-contour"] = ("yup_cm_mesh.usda", ["--cell-size", "4cm", "--layer-count", "10", "--tile-size", "16",
                                                           "--outline", "contour"], None, None)


def make_inputs() -> None:
    """Write every input that is missing (samples are copied, the rest built)."""
    sys.path.insert(0, str(ROOT))
    INPUTS.mkdir(parents=True, exist_ok=True)
    for name in SAMPLE_NAMES:
        if not (INPUTS / f"{name}.usda").exists():
            shutil.copy(ROOT / "samples" / f"{name}.usda", INPUTS / f"{name}.usda")
    from benchmarks import workloads as W
    if not (INPUTS / "w1_small.usda").exists():
        W.make_w1(INPUTS / "w1_small.usda", size=64, frames=24)
    if not (INPUTS / "w3_small.usda").exists():
        _make_w3_small(INPUTS / "w3_small.usda")
    if not (INPUTS / "yup_cm_mesh.usda").exists():
        _make_yup_cm_mesh(INPUTS / "yup_cm_mesh.usda")


def _make_w3_small(path: Path) -> None:
    """W1's tunnel path on a 64 x 64-face ground, with a small deforming capsule."""
    import numpy as np
    import trimesh
    from pxr import Vt

    from benchmarks import workloads as W
    from samples import authoring as A

    frames = 24
    st = A.new_stage(str(path), up="Z", start=1, end=frames)
    A.add_ground(st, "/World/Ground", size=(64 * W.CELL, 64 * W.CELL))
    blob = trimesh.creation.capsule(height=0.08, radius=W.RADIUS, count=[16, 16])
    keys = W.tunnel_path(256 * W.CELL / 2, frames)
    m = A.add_mesh(st, "/World/Blob", blob.vertices, blob.faces)
    attr = m.GetPointsAttr()
    attr.Clear()
    v0 = np.asarray(blob.vertices)
    for t in range(1, frames + 1):
        v = v0.copy()
        v[:, 0] *= 1.0 + 0.15 * math.sin(t / 3.0) * (v0[:, 2] / (W.RADIUS + 0.04))
        attr.Set(Vt.Vec3fArray.FromNumpy((v + W._lerp(keys, t)).astype(np.float32)), t)
    st.Save()


def _make_yup_cm_mesh(path: Path) -> None:
    """A Y-up centimetre stage: a rigid icosphere mesh under an animated, rotating parent."""
    import numpy as np
    import trimesh
    from pxr import Gf, UsdGeom

    from samples import authoring as A

    st = A.new_stage(str(path), up="Y", meters_per_unit=0.01, start=1, end=16)
    A.add_ground(st, "/World/Ground", size=(160.0, 160.0))
    rig = UsdGeom.Xform.Define(st, "/World/Rig")
    tr, rot = rig.AddTranslateOp(), rig.AddRotateYOp()
    for t in range(1, 17):
        tr.Set(Gf.Vec3d(-50 + 6 * t, 18 - 2.2 * t, 5 * math.sin(t / 4)), t)
        rot.Set(11.0 * t, t)
    ico = trimesh.creation.icosphere(subdivisions=2, radius=16)
    v = np.asarray(ico.vertices) * [1.3, 1.0, 0.8]
    A.add_mesh(st, "/World/Rig/Rock", v, np.asarray(ico.faces))
    st.Save()


def bake_case(name: str, out: Path, env: dict[str, str] | None = None) -> None:
    """Bake case NAME into ``out`` through the command line; the input is
    copied beside ``out`` so the relative sublayer path is the same everywhere.
    ``env``: variables set in the bake's process alone (numeric libraries'
    settings, by tests/baking/test_machine_numerics.py and benchmarks/check_numerics.py)."""
    src, args, toml, stop = CASES[name]
    work = out.parent
    shutil.copy(INPUTS / src, work / src)
    cmd = ["bake", src, out.name, "--overwrite", "-q", *args]
    if toml is not None:
        (work / f"{name}.toml").write_text(toml)
        cmd += ["--params", f"{name}.toml"]
    env = dict(os.environ, **(env or {}), PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    if stop is None:
        _run(_cli(cmd), work, env)
        return
    env.update(DRIVER_AT=f"frame:{stop}", DRIVER_DO="sleep:0.02")
    proc = subprocess.Popen([sys.executable, "-m", "tests.driver", *cmd], cwd=work, env=env,
                            stderr=subprocess.PIPE, text=True)
    for line in proc.stderr:
        if line.startswith("driver: ready"):
            break
    proc.send_signal(signal.SIGTERM)
    rest = proc.stderr.read()
    if proc.wait() != 143:
        raise SystemExit(f"reference case {name}: the stopped bake exited {proc.returncode}: {rest}")
    env.pop("DRIVER_AT"), env.pop("DRIVER_DO")
    _run(_cli(cmd + ["--resume"]), work, env)


def _cli(cmd: list[str]) -> list[str]:
    return ["-c", "import sys; from usd_layered_ground.cli import main; sys.exit(main(sys.argv[1:]))", *cmd]


def _run(args: list[str], cwd: Path, env: dict) -> None:
    r = subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"reference bake failed ({r.returncode}): {' '.join(args)}\n{r.stderr}")


def main(argv: list[str]) -> int:
    """Bake the cases named in ``argv`` (default: every case)."""
    make_inputs()
    BAKED.mkdir(parents=True, exist_ok=True)
    for name in argv or CASES:
        with tempfile.TemporaryDirectory() as d:
            out = Path(d) / f"{name}.usdc"
            bake_case(name, out)
            shutil.copy(out, BAKED / out.name)
            print(f"wrote {(BAKED / out.name).relative_to(ROOT)} ({out.stat().st_size:,} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
