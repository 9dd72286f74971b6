"""Close-up renders of a hole's edge with both outlines: ``benchmarks/.venv-blender/bin/python docs/close_ups.py``.

``samples/ball_tunnel.usda`` is baked twice at a 2 cm cell into a temporary folder, once
``--outline cells`` and once ``--outline contour``; each bake is imported with the Blender
add-on (usd_layered_ground/dcc/blender.py, ``import_bake``) in bpy, headless, and rendered
with Cycles at frame 72 from a close camera over the hole where the ball went in, lit by a
low sun, to docs/images/close_up_cells.png and docs/images/close_up_contour.png. The
ball is hidden (it is above the other hole by then).

It also counts, in each bake at that frame (read with usd-core's pxr, not with Blender), the
corners of visible (uncarved) faces whose vertex normal (the tile's ``primvars:normals``) is
more than 60 degrees off the face's own normal taken from its points as written, and those
facing it away (dot < 0): the face's normal from its diagonals' cross product, and from the
fan triangles (0, 1, 2), (0, 2, 3) the corner is on.

bpy and usd-core's pxr must not share a process: run it with the Python that has bpy 5.0.1
(``benchmarks/.venv-blender``, as tests/dcc/test_blender.py installs it, or
``blender --background --python docs/close_ups.py``), and it bakes and counts in a Python
with usd-core (``$USDLAYER_PYTHON``, else ``python3`` on the path); or run it with that
Python, and it renders in ``$USDLAYER_BPY_VENV`` (else ``benchmarks/.venv-blender``). Run it
from anywhere; it uses the package in this checkout, not an installed one.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = Path(__file__).resolve()
OUT = ROOT / "docs" / "images"

SAMPLE, FRAME, CELL = "ball_tunnel", 72, "0.02"
OUTLINES = ("cells", "contour")
#: what the camera looks at (the entry hole: x from -0.66 to -0.42 m at the surface), from where
TARGET = (-0.54, 0.0, -0.04)
CAMERA_DISTANCE, CAMERA_ELEVATION, CAMERA_AZIMUTH, LENS = 0.7, 42.0, -70.0, 40.0  # m, deg, deg (from +x), mm
SUN_ELEVATION, SUN_AZIMUTH, SUN_STRENGTH = 15.0, -130.0, 4.0  # deg, deg (toward the sun, from +x), W/m2
WIDTH, HEIGHT, SAMPLES = 640, 400, 32
#: a vertex normal more than this off its face's normal counts
LIMIT_DEG = 60.0


# -- baking and counting (usd-core's pxr) ------------------------------------------

def bake(tmp: Path) -> dict:
    """Both bakes into tmp; {outline: path}."""
    sys.path.insert(0, str(ROOT))  # this checkout's package, even when another is installed
    from usd_layered_ground import cli

    out = {}
    for outline in OUTLINES:
        baked = tmp / f"{SAMPLE}_{outline}.usdc"
        rc = cli.main(["bake", str(ROOT / "samples" / f"{SAMPLE}.usda"), str(baked), "--cell-size", CELL,
                       "--outline", outline, "-qq"])
        if rc:
            raise SystemExit(rc)
        out[outline] = str(baked)
    return out


def count(path: str, frame: float = FRAME, limit_deg: float = LIMIT_DEG) -> dict:
    """Corners of visible faces of every layer's meshes at ``frame`` whose vertex normal is more
    than ``limit_deg`` off the face's normal, and those with dot < 0, by the diagonals' normal
    and by the fan triangles' (a corner counts if it is off either triangle it is on)."""
    import numpy as np
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(path)
    t = Usd.TimeCode(frame)
    cos = np.cos(np.radians(limit_deg))
    keys = ("corners", "diagonals_over", "diagonals_away", "fan_over", "fan_away")
    res = {part: dict.fromkeys(keys, 0) for part in ("top", "lower")}

    def unit(v):
        n = np.linalg.norm(v, axis=-1, keepdims=True)
        return v / np.where(n > 0, n, 1.0), n[..., 0] > 1e-14

    for prim in Usd.PrimRange(stage.GetPrimAtPath("/LayeredGround")):  # the rest class is not traversed
        if not prim.IsA(UsdGeom.Mesh) or not prim.GetParent().GetName().startswith("Layer_"):
            continue
        mesh = UsdGeom.Mesh(prim)
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(t))
        if not len(counts):
            continue
        assert set(counts.tolist()) <= {3, 4}, f"{prim.GetPath()}: a face not a triangle or a quad"
        flat = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(t), dtype=np.int64)
        pts = np.asarray(mesh.GetPointsAttr().Get(t), dtype=np.float64)
        pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals")
        assert pv.GetInterpolation() == UsdGeom.Tokens.vertex, f"{prim.GetPath()}: normals not per vertex"
        nrm, _ = unit(np.asarray(pv.ComputeFlattened(t), dtype=np.float64))
        visible = np.ones(len(counts), dtype=bool)
        holes = mesh.GetHoleIndicesAttr().Get(t)
        if holes:
            visible[np.asarray(holes)] = False
        if (counts == 3).any():  # a v7 rest cover block: flat triangles, never carved
            assert (counts == 3).all(), f"{prim.GetPath()}: triangles and quads mixed"
            idx = flat.reshape(-1, 3)[:, [0, 1, 2, 2]]  # as a quad with its last corner twice
        else:
            idx = flat.reshape(-1, 4)
        idx = idx[visible]
        sign = -1.0 if mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded else 1.0
        p = pts[idx]  # (F, 4, 3)
        n = nrm[idx]  # (F, 4, 3)
        diag, ok = unit(sign * np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 1]))
        d = np.einsum("fcx,fx->fc", n, diag)[ok]
        tri_a, ok_a = unit(sign * np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))  # corners 0, 1, 2
        tri_b, ok_b = unit(sign * np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))  # corners 0, 2, 3
        da = np.where(ok_a[:, None], np.einsum("fcx,fx->fc", n, tri_a), 1.0)
        db = np.where(ok_b[:, None], np.einsum("fcx,fx->fc", n, tri_b), 1.0)
        on_a, on_b = np.array([1, 1, 1, 0], bool), np.array([1, 0, 1, 1], bool)
        fan = np.minimum(np.where(on_a, da, 1.0), np.where(on_b, db, 1.0))
        if (counts == 3).any():  # a triangle's fourth corner is its third again: count it once
            d, fan = d[:, :3], fan[:, :3]
        part = res["top" if prim.GetParent().GetName() == "Layer_000" else "lower"]
        for key, value in zip(keys, (fan.size, (d < cos).sum(), (d < 0).sum(), (fan < cos).sum(), (fan < 0).sum())):
            part[key] += int(value)
    return res


def bake_and_count(tmp: Path) -> dict:
    """{outline: {"bake": path, "counts": {...}}}; in this process when it has usd-core's pxr
    (and no bpy), else in a Python that has."""
    if "bpy" not in sys.modules:
        return {o: {"bake": p, "counts": count(p)} for o, p in bake(tmp).items()}
    py = usd_python()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    got = subprocess.run([py, str(SCRIPT), "--bake", str(tmp)], check=False, capture_output=True, text=True, env=env)
    line = next((ln for ln in got.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if got.returncode or not line:
        raise SystemExit(f"close_ups: baking with {py} failed: {(got.stderr or got.stdout).strip()[-2000:]}")
    return json.loads(line[7:])


def usd_python() -> str:
    """A Python with usd-core's pxr and numpy: $USDLAYER_PYTHON, else python3 on the path."""
    for py in filter(None, [os.environ.get("USDLAYER_PYTHON"), shutil.which("python3"), shutil.which("python")]):
        if subprocess.run([py, "-c", "import pxr.Usd, numpy"], check=False, capture_output=True).returncode == 0:
            return py
    raise SystemExit("close_ups: no Python with usd-core's pxr found: set $USDLAYER_PYTHON")


# -- rendering (bpy) ---------------------------------------------------------------

def look(target, distance, elevation, azimuth):
    """Location and XYZ Euler rotation of a camera (or a direction for a sun) at ``azimuth`` and
    ``elevation`` (degrees) from ``target``, looking at it."""
    import math

    el, az = math.radians(elevation), math.radians(azimuth)
    loc = (target[0] + distance * math.cos(el) * math.cos(az), target[1] + distance * math.cos(el) * math.sin(az),
           target[2] + distance * math.sin(el))
    # Blender's camera looks down its -Z: tilt from straight down by 90 - elevation, then turn to face the target
    return loc, (math.pi / 2 - el, 0.0, az + math.pi / 2)


def render(bake_path: str, png: Path) -> dict:
    """Import one bake with the add-on and render it to png; the add-on's summary."""
    import bpy

    addon_file = ROOT / "usd_layered_ground" / "dcc" / "blender.py"
    spec = importlib.util.spec_from_file_location("usdlayer_blender", addon_file)
    addon = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(addon)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    summary = addon.import_bake(bake_path)
    bpy.data.collections["Colliders"].hide_render = True  # the ball is above the other hole by now
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    cam.data.lens, cam.data.clip_start, cam.data.clip_end = LENS, 0.01, 20.0
    cam.location, cam.rotation_euler = look(TARGET, CAMERA_DISTANCE, CAMERA_ELEVATION, CAMERA_AZIMUTH)
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy, sun.data.angle = SUN_STRENGTH, 0.01
    _, sun.rotation_euler = look((0, 0, 0), 1.0, SUN_ELEVATION, SUN_AZIMUTH)  # shines along its -Z
    for o in (cam, sun):
        scene.collection.objects.link(o)
    world = bpy.data.worlds.new("sky")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.35, 0.42, 0.5, 1.0)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.5
    scene.world = world
    scene.camera = cam
    scene.frame_set(FRAME)
    r = scene.render
    r.engine = "CYCLES"
    r.resolution_x, r.resolution_y, r.resolution_percentage = WIDTH, HEIGHT, 100
    r.filepath = str(png)
    r.image_settings.file_format = "PNG"
    scene.view_settings.view_transform = "Standard"
    cycles = scene.cycles
    cycles.device, cycles.samples, cycles.use_adaptive_sampling = "CPU", SAMPLES, False
    try:  # denoise where this build has OpenImageDenoise
        import _cycles

        cycles.use_denoising = bool(_cycles.with_openimagedenoise)
    except (ImportError, AttributeError):
        cycles.use_denoising = False
    if cycles.use_denoising:
        cycles.denoiser = "OPENIMAGEDENOISE"
    summary["denoised"] = cycles.use_denoising
    bpy.ops.render.render(write_still=True)
    return summary


def bpy_python() -> str:
    """The Python that has bpy: $USDLAYER_BPY_VENV/bin/python, else benchmarks/.venv-blender's."""
    venv = Path(os.environ.get("USDLAYER_BPY_VENV") or ROOT / "benchmarks" / ".venv-blender")
    py = venv / "bin" / "python"
    if not py.exists():
        raise SystemExit(f"close_ups: no bpy Python at {py} (tests/dcc/test_blender.py makes it): "
                         "set $USDLAYER_BPY_VENV, or run this with that Python")
    return str(py)


def main(argv: list[str]) -> int:
    if argv[:1] == ["--bake"]:  # the usd-core half, for the bpy half
        print("RESULT " + json.dumps(bake_and_count(Path(argv[1]))))
        return 0
    try:
        import bpy  # noqa: F401
    except ImportError:  # usd-core's Python: render in bpy's
        return subprocess.run([bpy_python(), str(SCRIPT), *argv], check=False).returncode
    start = time.perf_counter()
    OUT.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="usdlayer-closeups-") as tmp:
        baked = bake_and_count(Path(tmp))
        for outline, got in baked.items():
            png = OUT / f"close_up_{outline}.png"
            summary = render(got["bake"], png)
            print(f"wrote {png.relative_to(ROOT)} ({png.stat().st_size // 1024} KB, "
                  f"{'denoised' if summary['denoised'] else 'not denoised'})")
        for outline, got in baked.items():
            for part, c in got["counts"].items():
                print(f"{outline:8s} {part} layer{'s' if part == 'lower' else ''}: of {c['corners']} visible "
                      f"corners, {c['diagonals_over']} more than {LIMIT_DEG:g} deg off the face's normal by its "
                      f"diagonals ({c['diagonals_away']} with dot < 0), {c['fan_over']} off a fan "
                      f"triangle's ({c['fan_away']} with dot < 0)")
    print(f"{time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]))
