"""Does Blender import a bake as USD composes it? Run on purpose, not in the suite.

    python benchmarks/check_blender_import.py [--smoke]

Bakes ``samples/ball_drop.usda`` (small grid), imports it with Blender's USD
importer (``bpy==5.0.1`` in ``benchmarks/.venv-blender``, installed once as by
``bench_blender.py``), and compares, at several frames and for every tile of
every layer: the faces of displayOpacity 0, and the world-space height range
of the points, against the same read through Usd. Also checks that the rest
class is not imported and that every tile has its layer's material. Exits 1
on any mismatch. ``--smoke``: two of the frames, with the bpy already there.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from bench_blender import ensure_bpy  # noqa: E402

FRAMES = (1, 17, 18, 19, 25, 36)
SMOKE_FRAMES = (1, 18)

BLENDER_SIDE = textwrap.dedent("""
    import json, sys
    import bpy
    path, frames = json.loads(sys.argv[-1])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=path, set_frame_range=True, import_subdivision=False,
                          read_mesh_attributes=True)
    tiles = [o for o in bpy.data.objects if o.type == "MESH" and o.name.startswith("Tile_")]
    out = {"parents": sorted({o.parent.name for o in tiles}), "tiles": {}}
    for f in frames:
        bpy.context.scene.frame_set(f)
        dg = bpy.context.evaluated_depsgraph_get()
        for o in tiles:
            ev = o.evaluated_get(dg)
            op = ev.data.attributes.get("displayOpacity")
            zs = [(o.matrix_world @ v.co).z for v in ev.data.vertices]
            key = o.parent.name + "/" + o.name.split(".")[0]
            out["tiles"].setdefault(key, {})[str(f)] = {
                "carved": sum(1 for d in op.data if d.value == 0) if op else None,
                "z": [min(zs), max(zs)], "materials": [m.name for m in o.data.materials]}
    print("RESULT " + json.dumps(out))
""")


def usd_side(path: Path, frames=FRAMES) -> dict:
    import numpy as np
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    out = {}
    for prim in stage.Traverse():
        if not (prim.IsA(UsdGeom.Mesh) and prim.GetPath().HasPrefix("/LayeredGround")):
            continue
        mesh = UsdGeom.Mesh(prim)
        key = f"{prim.GetParent().GetName()}/{prim.GetName()}"
        for f in frames:
            op = np.asarray(UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayOpacity").Get(f))
            m = np.array(mesh.ComputeLocalToWorldTransform(f))
            z = (np.asarray(mesh.GetPointsAttr().Get(f), float) @ m[:3, :3] + m[3, :3])[:, 2]
            out.setdefault(key, {})[str(f)] = {"carved": int((op == 0).sum()), "z": [z.min(), z.max()]}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help=f"frames {SMOKE_FRAMES} alone, with the bpy already there")
    args = ap.parse_args(argv)
    frames = SMOKE_FRAMES if args.smoke else FRAMES
    py = ensure_bpy(install=not args.smoke)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        shutil.copy(ROOT / "samples" / "ball_drop.usda", d / "ball_drop.usda")
        baked = d / "drop.usdc"
        # this checkout's code (an installed usdlayer may be another's)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
        subprocess.run([sys.executable, "-m", "usd_layered_ground", "bake", str(d / "ball_drop.usda"), str(baked),
                        "-q", "--cell-size", "0.05", "--layer-count", "6", "--tile-size", "16"], check=True, env=env)
        job = d / "job.py"
        job.write_text(BLENDER_SIDE)
        res = subprocess.run([str(py), str(job), json.dumps([str(baked), list(frames)])],
                             capture_output=True, text=True)
        line = next((ln for ln in res.stdout.splitlines() if ln.startswith("RESULT ")), None)
        if line is None:
            print(f"Blender failed: {(res.stderr or res.stdout).strip()[-2000:]}")
            return 1
        got = json.loads(line[7:])
        want = usd_side(baked, frames)
    problems = []
    if any("Rest" in p for p in got["parents"]):
        problems.append("the rest class was imported")
    if set(got["tiles"]) != set(want):
        problems.append(f"tiles differ: {sorted(set(got['tiles']) ^ set(want))[:5]}")
    compared = 0
    for key, frames in want.items():
        for f, w in frames.items():
            b = got["tiles"].get(key, {}).get(f)
            if b is None:
                continue
            compared += 1
            layer = key.split("/")[0]
            if b["carved"] != w["carved"]:
                problems.append(f"{key} at {f}: Blender has {b['carved']} carved faces, USD {w['carved']}")
            if max(abs(b["z"][0] - w["z"][0]), abs(b["z"][1] - w["z"][1])) > 1e-5:
                problems.append(f"{key} at {f}: Blender z {b['z']}, USD z {w['z']}")
            if b["materials"] != [layer]:
                problems.append(f"{key}: materials {b['materials']}, expected [{layer}]")
    print(f"{len(want)} tiles x {len(frames)} frames compared ({compared} pairs); "
          f"{sum(v['carved'] for t in want.values() for v in t.values())} carved-face counts summed")
    for p in problems[:20]:
        print("  " + p)
    print("Blender import matches USD" if not problems else f"{len(problems)} mismatch(es)")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
