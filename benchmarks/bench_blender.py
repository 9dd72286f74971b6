"""The peer: Blender's Dynamic Paint against our bake, on W1's grid and path.

    python benchmarks/bench_blender.py [--frames 240] [--repeat 3]

Blender runs from PyPI's ``bpy==5.0.1`` (Python 3.11), which this script
installs into ``benchmarks/.venv-blender`` the first time. Its canvas is a
256 x 256-face grid with a Dynamic Paint *Displace* surface in vertex format,
and its brush a sphere of W1's radius on W1's path. The .blend is saved
before baking, or the point cache stays empty. Our bake runs the same grid
and path with 1 layer and with 32, in the same run. Writes
``benchmarks/results/blender.json``.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import workloads  # noqa: E402

VENV = HERE / ".venv-blender"
BPY = "bpy==5.0.1"

BLENDER_JOB = textwrap.dedent("""
    import json, sys, time
    import bpy
    size, frames, radius, keys, blend = json.loads(sys.argv[-1])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, frames
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=size + 1, y_subdivisions=size + 1, size=size * 0.01)
    canvas = bpy.context.active_object
    mod = canvas.modifiers.new("paint", "DYNAMIC_PAINT")
    mod.ui_type = "CANVAS"
    with bpy.context.temp_override(object=canvas, active_object=canvas):
        bpy.ops.dpaint.type_toggle(type="CANVAS")
    surface = mod.canvas_settings.canvas_surfaces[0]
    surface.surface_format = "VERTEX"
    surface.surface_type = "DISPLACE"
    surface.frame_start, surface.frame_end = 1, frames
    bpy.ops.mesh.primitive_uv_sphere_add(radius=radius)
    brush = bpy.context.active_object
    bmod = brush.modifiers.new("paint", "DYNAMIC_PAINT")
    bmod.ui_type = "BRUSH"
    with bpy.context.temp_override(object=brush, active_object=brush):
        bpy.ops.dpaint.type_toggle(type="BRUSH")
    for t, (x, y, h) in keys:
        brush.location = (x, y, h)
        brush.keyframe_insert("location", frame=t)
    for fc in brush.animation_data.action.fcurves if hasattr(brush.animation_data.action, "fcurves") else []:
        for kp in fc.keyframe_points:
            kp.interpolation = "LINEAR"
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    cache = surface.point_cache
    t0 = time.perf_counter()
    with bpy.context.temp_override(scene=scene, point_cache=cache, object=canvas, active_object=canvas):
        bpy.ops.ptcache.bake(bake=True)
    wall = time.perf_counter() - t0
    print("RESULT " + json.dumps({"wall_s": wall, "frames": frames, "baked": bool(cache.is_baked)}))
""")


def ensure_bpy() -> Path:
    py = VENV / "bin" / "python"
    if not py.exists():
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
    if subprocess.run([str(py), "-c", "import bpy"], capture_output=True).returncode != 0:
        print(f"installing {BPY} into {VENV} (once) ...", flush=True)
        subprocess.run([str(py), "-m", "pip", "install", "--quiet", BPY], check=True)
    return py


def run_blender(py: Path, frames: int, workdir: Path) -> dict:
    keys = workloads.tunnel_path(256 * workloads.CELL / 2, frames)
    job = workdir / "job.py"
    job.write_text(BLENDER_JOB)
    arg = json.dumps([256, frames, workloads.RADIUS, keys, str(workdir / "canvas.blend")])
    res = subprocess.run([str(py), str(job), arg], capture_output=True, text=True)
    line = next((ln for ln in res.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if line is None:
        raise RuntimeError(f"Blender failed: {(res.stderr or res.stdout).strip()[-2000:]}")
    return json.loads(line[7:])


def main() -> int:
    frames = int(sys.argv[sys.argv.index("--frames") + 1]) if "--frames" in sys.argv else 240
    repeat = int(sys.argv[sys.argv.index("--repeat") + 1]) if "--repeat" in sys.argv else 3
    py = ensure_bpy()
    out = {}
    walls: dict[str, list[float]] = {"blender": [], 1: [], 32: []}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        inp = d / "w1.usdc"
        workloads.make_w1(inp, frames=frames)
        # Interleaved rounds, medians compared: this machine's speed drifts over
        # tens of seconds, and each round sees every contender at about the same speed.
        for _ in range(repeat):
            blender = run_blender(py, frames, d)
            if not blender["baked"]:
                raise RuntimeError("Blender's point cache stayed empty")
            walls["blender"].append(blender["wall_s"])
            for n in (1, 32):
                r = workloads.run_child("bake", str(inp), str(d / f"o{n}.usdc"), n)
                walls[n].append(r["wall_s"])
    med = {k: statistics.median(v) for k, v in walls.items()}
    b_ms = 1000 * med["blender"] / frames
    out = {"blender_ms_per_frame": b_ms, "frames": frames, "repeat": repeat,
           "wall_s": {str(k): v for k, v in walls.items()}}
    print(f"Blender Dynamic Paint (256 x 256 faces, vertex displace, {frames} frames): {b_ms:.2f} ms/frame "
          f"(median of {repeat})")
    for n in (1, 32):
        ms = 1000 * med[n] / frames
        out[f"ours_{n}_layers_ms_per_frame"] = ms
        out[f"ratio_{n}_layers"] = ms / b_ms
        print(f"usd_layered_ground, {n:2d} layer(s): {ms:.2f} ms/frame   ours / Blender = {ms / b_ms:.2f}")
    print(f"target (32 layers): ours / Blender <= 2: {'met' if out['ratio_32_layers'] <= 2 else 'MISSED'}")
    path = HERE / "results" / "blender.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
