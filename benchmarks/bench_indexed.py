"""Would indexed primvars pay? (usd-validation-nvidia's IndexedPrimvarChecker warns of
every tile's ``primvars:normals`` and ``primvars:displayOpacity``.) Run on purpose:

    python benchmarks/bench_indexed.py [--no-blender] [--smoke]

Bakes W1, then writes the same bake with those primvars indexed (``values`` +
``:indices`` at every sample and default): normals with every repeat indexed,
normals with only the flat rest normal (0, 0, 1) indexed, opacity indexed. Prints
bytes, the indexing time and the save time of each against the flat bake's.
Then (unless ``--no-blender``) imports ball_drop's small bake, flat and indexed,
with Blender's USD importer (bpy as bench_blender.py installs it) and compares
every tile's corner normals and opacities at seven frames (two with ``--smoke``); and references that
bake by its default prim into a new stage and lists what the client gets.
``--smoke``: W1 at its smoke size, and Blender's import with the bpy already there.
Prints its figures; writes no file.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))


def indexed_copy(src: str, dst: str, names: tuple[str, ...], mode: str) -> dict:
    """Write ``src`` to ``dst`` with the primvars ``names`` indexed; mode "all" indexes every
    repeat, "flat" only (0, 0, 1). Returns the counts and times."""
    from pxr import Sdf, Vt

    work = Sdf.Layer.CreateAnonymous(".usdc")
    work.TransferContent(Sdf.Layer.FindOrOpen(src))
    specs = []
    work.Traverse(Sdf.Path.absoluteRootPath,
                  lambda p: specs.append(p) if p.IsPropertyPath() and p.name in names else None)
    took, counts = 0.0, [0, 0]

    def index(value):
        nonlocal took
        a = np.ascontiguousarray(np.asarray(value, dtype=np.float32))
        t0 = time.perf_counter()
        if a.ndim == 1:
            u, inv = np.unique(a, return_inverse=True)
        elif mode == "flat":
            up = (a[:, 0] == 0) & (a[:, 1] == 0) & (a[:, 2] == 1)
            inv = np.where(up, 0, np.cumsum(~up))
            u = np.concatenate([np.array([[0, 0, 1]], np.float32), a[~up]])
        else:
            u, inv = np.unique(a.view(np.dtype((np.void, 12))).ravel(), return_inverse=True)
            u = u.view(np.float32).reshape(-1, 3)
        took += time.perf_counter() - t0
        counts[0] += len(a)
        counts[1] += len(u)
        vals = Vt.FloatArray.FromNumpy(u) if a.ndim == 1 else Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(u))
        return vals, Vt.IntArray.FromNumpy(inv.astype(np.int32).ravel())

    for p in specs:
        attr = work.GetAttributeAtPath(p)
        ind = Sdf.AttributeSpec(work.GetPrimAtPath(p.GetPrimPath()), p.name + ":indices", Sdf.ValueTypeNames.IntArray)
        if attr.HasDefaultValue():
            attr.default, ind.default = index(attr.default)
        for t in work.ListTimeSamplesForPath(p):
            vals, idx = index(work.QueryTimeSample(p, t))
            work.SetTimeSample(p, t, vals)
            work.SetTimeSample(ind.path, t, idx)
    t0 = time.perf_counter()
    work.Export(dst)
    return {"bytes": os.path.getsize(dst), "values": counts[0], "unique": counts[1],
            "index_s": took, "save_s": time.perf_counter() - t0}


def w1(d: Path, smoke: bool = False) -> None:
    from pxr import Sdf

    import workloads as W
    from usd_layered_ground.baking.baker import BakeRequest, bake
    from usd_layered_ground.params import ParamSources

    meta = W.build("W1", d / "W1.usdc", smoke)
    p = ParamSources(above=[("b", {"preset": "mud", "cell_size": W.CELL, "layer_spacing": W.CELL, "layer_count": meta["layers"]})])
    out = d / "W1_out.usdc"
    bake(BakeRequest(str(d / "W1.usdc"), str(out), p, stage_params=False, overwrite=True))
    t0 = time.perf_counter()
    Sdf.Layer.FindOrOpen(str(out)).Export(str(d / "flat.usdc"))
    flat = {"bytes": os.path.getsize(d / "flat.usdc"), "save_s": time.perf_counter() - t0}
    print(f"W1 flat{'':<28}{flat['bytes']:>12,} bytes            save {flat['save_s']:.2f} s")
    for label, names, mode in (("normals, every repeat", ("primvars:normals",), "all"),
                               ("normals, (0, 0, 1) only", ("primvars:normals",), "flat"),
                               ("displayOpacity", ("primvars:displayOpacity",), "all")):
        r = indexed_copy(str(out), str(d / "indexed.usdc"), names, mode)
        print(f"W1 indexed {label:<24}{r['bytes']:>12,} bytes ({r['bytes'] / flat['bytes']:.3f}x), "
              f"{r['values']:,} values -> {r['unique']:,}; indexing {r['index_s']:.2f} s, save {r['save_s']:.2f} s")


BLENDER_SIDE = """
import json, sys
import bpy
out = {}
paths, frames = json.loads(sys.argv[-1])
for path in paths:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=path, set_frame_range=True, import_subdivision=False, read_mesh_attributes=True)
    tiles = [o for o in bpy.data.objects if o.type == "MESH" and o.name.startswith("Tile_")]
    res = {}
    for f in frames:
        bpy.context.scene.frame_set(f)
        dg = bpy.context.evaluated_depsgraph_get()
        for o in tiles:
            me = o.evaluated_get(dg).data
            op = me.attributes.get("displayOpacity")
            res[o.parent.name + "/" + o.name.split(".")[0] + "@" + str(f)] = {
                "op": [d.value for d in op.data] if op else None,
                "n": [list(c.vector) for c in me.corner_normals]}
    out[path] = res
print("RESULT " + json.dumps(out))
"""


def blender(d: Path, smoke: bool = False) -> None:
    from pxr import Usd, UsdGeom

    from bench_blender import ensure_bpy

    py = ensure_bpy(install=not smoke)
    shutil.copy(ROOT / "samples" / "ball_drop.usda", d / "ball_drop.usda")
    flat = d / "drop.usdc"
    subprocess.run([sys.executable, "-m", "usd_layered_ground", "bake", str(d / "ball_drop.usda"), str(flat), "-q",
                    "--cell-size", "0.05", "--layer-count", "6", "--tile-size", "16"], check=True, cwd=ROOT)
    indexed_copy(str(flat), str(d / "drop_indexed.usdc"), ("primvars:normals", "primvars:displayOpacity"), "all")
    (d / "job.py").write_text(BLENDER_SIDE)
    frames = (1, 18) if smoke else (1, 17, 18, 19, 20, 25, 36)
    res = subprocess.run([str(py), str(d / "job.py"), json.dumps([[str(flat), str(d / "drop_indexed.usdc")], frames])],
                         capture_output=True, text=True)
    line = next((ln for ln in res.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if line is None:
        raise SystemExit(f"Blender failed: {(res.stderr or res.stdout).strip()[-2000:]}")
    got = json.loads(line[7:])
    a, b = got[str(flat)], got[str(d / "drop_indexed.usdc")]
    stage = Usd.Stage.Open(str(flat))
    worst = 0.0
    for key, v in a.items():
        tile, f = key.split("@")
        prim = stage.GetPrimAtPath(f"/LayeredGround/{tile}")
        nrm = np.asarray(UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals").Get(int(f)))
        corners = nrm[np.asarray(UsdGeom.Mesh(prim).GetFaceVertexIndicesAttr().Get(int(f)))]
        worst = max(worst, float(np.abs(np.array(v["n"]) - corners).max()))
    same = sum(a[k] == b.get(k) for k in a)
    print(f"Blender: {len(a)} tile-frames; flat and indexed imports identical in {same}; "
          f"corner normals within {worst:.1e} of USD's")


def default_prim(d: Path) -> None:
    from pxr import Sdf, Usd, UsdGeom

    bake = Usd.Stage.Open(str(d / "drop.usdc"))
    client = Usd.Stage.CreateInMemory()
    client.DefinePrim("/Shot/Mud").GetReferences().AddReference(str(d / "drop.usdc"))
    meshes = [p for p in bake.Traverse() if p.IsA(UsdGeom.Mesh) and p.GetPath().HasPrefix("/LayeredGround")]
    got = [p for p in client.Traverse() if p.IsA(UsdGeom.Mesh)]
    outside = [t for p in bake.Traverse() if p.GetPath().HasPrefix("/LayeredGround")
               for r in p.GetRelationships() for t in r.GetTargets() if not t.HasPrefix("/LayeredGround")]
    worst = 0.0
    for p in meshes:
        q = client.GetPrimAtPath(Sdf.Path("/Shot/Mud").AppendPath(p.GetPath().MakeRelativePath("/LayeredGround")))
        for f in (1, 20, 36):
            m1, m2 = (np.array(UsdGeom.Xformable(x).ComputeLocalToWorldTransform(f)) for x in (p, q))
            a, b = (np.asarray(UsdGeom.Mesh(x).GetPointsAttr().Get(f), float) for x in (p, q))
            worst = max(worst, float(np.abs((a @ m1[:3, :3] + m1[3, :3]) - (b @ m2[:3, :3] + m2[3, :3])).max()))
    print(f"referenced by its default prim: {len(got)} of {len(meshes)} ground meshes, world points within "
          f"{worst:g}, {len(outside)} targets outside /LayeredGround; /World (shot: colliders, guide ground) "
          f"{'kept' if client.GetPrimAtPath('/World') else 'left out'}")


def main(argv: list[str] | None = None) -> int:
    import workloads

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-blender", action="store_true", help="W1 alone")
    ap.add_argument("--smoke", action="store_true", help="W1 at its smoke size; no bpy installed")
    args = workloads.parse(ap, argv)
    warnings.simplefilter("ignore")
    with tempfile.TemporaryDirectory() as d:
        w1(Path(d), args.smoke)
        if not args.no_blender:
            blender(Path(d), args.smoke)
            default_prim(Path(d))
    return 0


if __name__ == "__main__":
    sys.exit(main())
