"""The rest class's layout on a 16,384-tile ground: today's against a class per tile size.

    python benchmarks/bench_rest_layout.py [--rounds N] [--tiles T] [--layers L] [--smoke] [--results DIR]

Why the contract keeps a copy of the shared rest values in every tile. A
16,384-tile ground (4096 x 4096 faces in 32-face tiles) spends most of its
start on defining the rest class and saving its specs (see README, Scale).
Both grow with the number of attribute specs per tile, so the obvious cure
is one class per tile size holding what every tile of that size shares
(topology, opacity, normals, points, extent) and tiles that inherit it,
each with only its translate and UVs. This script measures that layout
against the contract's (every tile a copy of a per-size template, the way
``output.rest_tiles.RestTiles.define`` authors it), both with ``L`` layer Xforms
inheriting the rest class as a bake's do, in N interleaved rounds (default 3):

- define: authoring the rest tiles at the Sdf level, in one change block;
- save: the crate save of the layout;
- open: ``Usd.Stage.Open`` of the saved layout, as every client pays at each
  opening (usdview, Blender's importer, Houdini, a render).

The extra inherit arc of every composed tile makes the open cost more than
the start saves once. A bake is made once and opened many times, so the
contract stays as it is. Writes ``benchmarks/results/rest_layout.json``.
``--smoke``: 16 tiles, 2 layers, once.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import workloads  # noqa: E402

TILE = 32  #: faces per tile side, the default


def build(kind: str, path: str, tiles: int, layers: int) -> dict:
    """Author and save one layout into ``path``; define and save seconds."""
    import numpy as np
    from pxr import Gf, Sdf, Vt

    T = Sdf.ValueTypeNames
    n = int(round(tiles ** 0.5))
    nv = TILE + 1

    def shared(spec: Sdf.PrimSpec) -> None:
        def attr(name, typ, value=None, interp=None, var=Sdf.VariabilityVarying):
            a = Sdf.AttributeSpec(spec, name, typ, var)
            if interp:
                a.SetInfo("interpolation", interp)
            if value is not None:
                a.default = value

        xy = np.stack(np.meshgrid(np.arange(nv), np.arange(nv)), -1).reshape(-1, 2) * 0.01
        pts = np.c_[xy, np.zeros(len(xy))].astype(np.float32)
        attr("subdivisionScheme", T.Token, "none", var=Sdf.VariabilityUniform)
        attr("doubleSided", T.Bool, True, var=Sdf.VariabilityUniform)
        attr("faceVertexCounts", T.IntArray, Vt.IntArray.FromNumpy(np.full(TILE * TILE, 4, np.int32)))
        attr("faceVertexIndices", T.IntArray, Vt.IntArray.FromNumpy(np.arange(4 * TILE * TILE, dtype=np.int32) % (nv * nv)))
        attr("primvars:st", T.TexCoord2fArray, interp="vertex")
        attr("primvars:displayOpacity", T.FloatArray, Vt.FloatArray.FromNumpy(np.ones(TILE * TILE, np.float32)),
             interp="uniform")
        attr("holeIndices", T.IntArray, Vt.IntArray())
        attr("normals", T.Normal3fArray, Vt.Vec3fArray.FromNumpy(np.tile([0, 0, 1], (nv * nv, 1)).astype(np.float32)),
             interp="vertex")
        attr("points", T.Point3fArray, Vt.Vec3fArray.FromNumpy(pts))
        attr("extent", T.Float3Array, Vt.Vec3fArray([(0, 0, 0), (0.32, 0.32, 0)]))
        attr("xformOp:translate", T.Double3)
        attr("xformOpOrder", T.TokenArray, Vt.TokenArray(["xformOp:translate"]), var=Sdf.VariabilityUniform)

    layer = Sdf.Layer.CreateNew(path)
    ground = Sdf.PrimSpec(layer, "LayeredGround", Sdf.SpecifierDef, "Xform")
    rest = Sdf.PrimSpec(ground, "Rest", Sdf.SpecifierClass, "Xform")
    for k in range(layers):
        s = Sdf.PrimSpec(ground, f"Layer_{k:02d}", Sdf.SpecifierDef, "Xform")
        s.inheritPathList.Prepend(rest.path)
    uv = (np.arange(n * TILE + 1) / (n * TILE)).astype(np.float32)
    template = Sdf.Layer.CreateAnonymous()
    shared(Sdf.PrimSpec(template, "Tile", Sdf.SpecifierDef, "Mesh"))
    if kind == "class per size":
        shared(Sdf.PrimSpec(ground, "RestShape_32x32", Sdf.SpecifierClass, "Mesh"))
        base = Sdf.Path("/LayeredGround/RestShape_32x32")
    t0 = time.perf_counter()
    with Sdf.ChangeBlock():
        for r in range(n):
            for c in range(n):
                st = np.empty((nv, nv, 2), np.float32)
                st[..., 0] = uv[c * TILE:c * TILE + nv][None, :]
                st[..., 1] = uv[r * TILE:r * TILE + nv][:, None]
                name = f"Tile_{r}_{c}"
                where = f"/LayeredGround/Rest/{name}"
                if kind == "contract":
                    Sdf.CopySpec(template, "/Tile", layer, where)
                    layer.GetAttributeAtPath(where + ".xformOp:translate").default = Gf.Vec3d(c * 0.32, r * 0.32, 0)
                    layer.GetAttributeAtPath(where + ".primvars:st").default = Vt.Vec2fArray.FromNumpy(st.reshape(-1, 2))
                else:
                    s = Sdf.PrimSpec(rest, name, Sdf.SpecifierDef, "Mesh")
                    s.inheritPathList.Prepend(base)
                    a = Sdf.AttributeSpec(s, "xformOp:translate", T.Double3)
                    a.default = Gf.Vec3d(c * 0.32, r * 0.32, 0)
                    a = Sdf.AttributeSpec(s, "primvars:st", T.TexCoord2fArray)
                    a.default = Vt.Vec2fArray.FromNumpy(st.reshape(-1, 2))
    t1 = time.perf_counter()
    layer.Save()
    return {"define_s": t1 - t0, "save_s": time.perf_counter() - t1, "bytes": Path(path).stat().st_size}


def open_stage(path: str) -> dict:
    from pxr import Usd

    t0 = time.perf_counter()
    stage = Usd.Stage.Open(path)
    opened = time.perf_counter() - t0
    prims = sum(1 for _ in stage.Traverse())
    return {"open_s": opened, "prims": prims}


def child(fn: str, *args) -> dict:
    """Run ``fn(*args)`` in a fresh process (USD caches nothing between the two layouts)."""
    code = (f"import json, sys; sys.path.insert(0, {str(HERE)!r}); import bench_rest_layout as b; "
            f"print(json.dumps(b.{fn}(*json.loads(sys.argv[1]))))")
    res = subprocess.run([sys.executable, "-c", code, json.dumps(list(args))], capture_output=True, text=True)
    if res.returncode:
        raise SystemExit(res.stderr.strip()[-800:])
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--tiles", type=int, default=16384)
    ap.add_argument("--layers", type=int, default=32)
    a = workloads.parse(ap, argv)
    if a.smoke:
        a.rounds, a.tiles, a.layers = 1, 16, 2
    kinds = ("contract", "class per size")
    runs: dict[str, list[dict]] = {k: [] for k in kinds}
    with tempfile.TemporaryDirectory() as d:
        for i in range(a.rounds):
            for kind in kinds:
                path = str(Path(d) / f"{kind.replace(' ', '_')}.usdc")
                runs[kind].append({**child("build", kind, path, a.tiles, a.layers), **child("open_stage", path)})
            print(f"round {i + 1}: " + "; ".join(
                f"{k}: define {v[-1]['define_s']:.2f} s, save {v[-1]['save_s']:.2f} s, "
                f"open {v[-1]['open_s']:.2f} s" for k, v in runs.items()), flush=True)
    med = {k: {f: statistics.median(r[f] for r in v) for f in ("define_s", "save_s", "open_s", "bytes")}
           for k, v in runs.items()}
    print(f"\n{a.tiles} tiles, {a.layers} layers ({runs['contract'][0]['prims']:,} prims composed), "
          f"{a.rounds} interleaved rounds, medians:")
    for k, m in med.items():
        print(f"  {k:<15} define {m['define_s']:5.2f} s   save {m['save_s']:5.2f} s   open {m['open_s']:5.2f} s   "
              f"{m['bytes'] / 1e6:6.1f} MB")
    c, p = med["contract"], med["class per size"]
    print(f"  class per size / contract: start (define + save) "
          f"{(p['define_s'] + p['save_s']) / (c['define_s'] + c['save_s']):.2f}, open {p['open_s'] / c['open_s']:.2f}")
    workloads.write_result("rest_layout.json", {"runs": runs, "medians": med, "tiles": a.tiles, "layers": a.layers},
                           workloads.results_dir(a))
    return 0


if __name__ == "__main__":
    sys.exit(main())
