"""The Blender add-on (usd_layered_ground/dcc/blender.py) in Blender 5.0.1, from PyPI's bpy.

bpy runs in its own venv and process (it must not share one with usd-core's
pxr): ``benchmarks/.venv-blender``, or ``$USDLAYER_BPY_VENV``, created and
filled on first use (``$USDLAYER_BPY_WHEEL`` may name a local wheel). The test
skips only when bpy cannot be installed. It bakes the tunnel sample small,
imports it with the add-on, and renders one frame from straight above at 64 x 64:
where the bake's own data says the hole is, the pixels must show it, and its
deepest terrace must not be black.
"""

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from pxr import Usd, UsdGeom
from scipy import ndimage

from tests.conftest import ROOT, SAMPLES, read_layer, run_bake
from usd_layered_ground.dcc import blender as addon
from usd_layered_ground.usd import contract as C

BPY = "bpy==5.0.1"
VENV = Path(os.environ.get("USDLAYER_BPY_VENV") or ROOT / "benchmarks" / ".venv-blender")
ADDON = Path(addon.__file__).resolve()
FRAME, RES = 72, 64

JOB = textwrap.dedent("""
    import importlib.util, json, sys
    import bpy
    spec = importlib.util.spec_from_file_location("usdlayer_blender", sys.argv[1])
    addon = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(addon)
    out = []
    for job in json.loads(sys.argv[2]):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = bpy.context.scene
        summary = addon.import_bake(job["bake"], holes=job["holes"], set_bounces=job["set_bounces"],
                                    layout=job.get("layout", "merged"))
        res = {"summary": summary, "bounces": scene.cycles.transparent_max_bounces,
               "names": sorted(o.name for o in bpy.data.objects),
               "collections": {c.name: sorted(o.name for o in c.objects) for c in bpy.data.collections},
               "shading": sorted({s.shading.type for sc in bpy.data.screens for a in sc.areas
                                  for s in a.spaces if s.type == "VIEW_3D"})}
        if job.get("register"):
            addon.register()
            res["operator"] = hasattr(bpy.ops.import_scene, "usdlayer_bake") and \\
                bpy.ops.import_scene.usdlayer_bake.get_rna_type() is not None
            addon.unregister()
        bpy.data.collections["Colliders"].hide_render = True
        cx, cy, size = job["camera"]
        cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
        cam.data.type, cam.data.ortho_scale, cam.data.clip_end = "ORTHO", size, 100.0
        cam.location = (cx, cy, 5.0)
        sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
        sun.data.energy = 3.0
        for o in (cam, sun):
            scene.collection.objects.link(o)
        scene.camera = cam
        scene.frame_set(job["frame"])
        r = scene.render
        r.engine = job["engine"]
        r.resolution_x = r.resolution_y = job["res"]
        r.resolution_percentage = 100
        r.filepath = job["png"]
        r.image_settings.file_format = "PNG"
        scene.view_settings.view_transform = "Standard"
        if job["engine"] == "CYCLES":
            scene.cycles.device, scene.cycles.samples, scene.cycles.use_denoising = "CPU", 8, False
        bpy.ops.render.render(write_still=True)
        out.append(res)
    print("RESULT " + json.dumps(out))
""")


def _find_python311() -> str | None:
    if sys.version_info[:2] == (3, 11):
        return sys.executable
    return shutil.which("python3.11")


@pytest.fixture(scope="module")
def bpy_python() -> Path:
    """The venv python that imports bpy 5.0.1, installed on first use; skip when it cannot be."""
    py = VENV / "bin" / "python"
    if py.exists() and subprocess.run([str(py), "-c", "import bpy"], capture_output=True).returncode == 0:
        return py
    base = _find_python311()
    if base is None:
        pytest.skip(f"{BPY} needs Python 3.11, and there is none here (this is {sys.version.split()[0]})")
    if not py.exists():
        made = subprocess.run([base, "-m", "venv", str(VENV)], capture_output=True, text=True)
        if made.returncode:
            pytest.skip(f"cannot make a venv for {BPY} at {VENV}: {made.stderr.strip()[-300:]}")
    wheel = os.environ.get("USDLAYER_BPY_WHEEL") or BPY
    print(f"installing {wheel} into {VENV} (once) ...", file=sys.stderr)
    got = subprocess.run([str(py), "-m", "pip", "install", "--quiet", wheel], capture_output=True, text=True)
    if got.returncode or subprocess.run([str(py), "-c", "import bpy"], capture_output=True).returncode:
        pytest.skip(f"cannot install {BPY} into {VENV}: {(got.stderr or got.stdout).strip()[-300:]}")
    return py


@pytest.fixture(scope="module")
def tunnel(tmp_path_factory):
    """The tunnel sample, baked small but 16 layers deep enough for 13 carved layers."""
    d = tmp_path_factory.mktemp("blender")
    inp = d / "ball_tunnel.usda"
    shutil.copy(SAMPLES / "ball_tunnel.usda", inp)
    out = d / "tunnel.usdc"
    run_bake(inp, out, cell_size=0.04, layer_spacing=0.0156, tile_size=16)
    return out


def hole_view(bake: Path, frame: int = FRAME, res: int = RES):
    """From the bake's own data: a camera over the hole with the deepest terrace, and, per pixel of
    its res x res image (row 0 at the top), the depth of the first layer not carved there (-1: no
    face under the pixel, or one within 0.3 faces of a different depth)."""
    stage = Usd.Stage.Open(str(bake))
    grid = stage.GetPrimAtPath("/LayeredGround").GetCustomDataByKey("layeredGround:grid")
    layers = len([p for p in stage.GetPrimAtPath("/LayeredGround").GetChildren() if p.GetName().startswith("Layer_")])
    carved = np.stack([read_layer(stage, k, frame)[1] for k in range(layers)])
    depth = np.argmin(carved, axis=0)  # first layer not carved (0: the surface)
    assert not carved.all(axis=0).any()
    labels, _ = ndimage.label(depth > 0)
    deepest = labels[np.unravel_index(np.argmax(depth), depth.shape)]
    vs, us = np.nonzero(labels == deepest)
    du, dv, x0, y0 = grid["du"], grid["dv"], grid["x0"], grid["y0"]
    cx, cy = x0 + (us.min() + us.max() + 1) / 2 * du, y0 + (vs.min() + vs.max() + 1) / 2 * dv
    size = (max(np.ptp(us), np.ptp(vs)) + 1 + 6) * max(du, dv)
    t = (np.arange(res) + 0.5) / res * size - size / 2
    xs, ys = np.meshgrid(cx + t, cy - t)
    per_pixel = np.full((res, res), -1)
    for ox in (-0.3, 0.0, 0.3):
        for oy in (-0.3, 0.0, 0.3):
            u = np.clip(np.floor((xs - x0) / du + ox).astype(int), 0, grid["nu"] - 1)
            v = np.clip(np.floor((ys - y0) / dv + oy).astype(int), 0, grid["nv"] - 1)
            d = depth[v, u]
            per_pixel = np.where(ox == oy == 0.0, d, np.where(per_pixel == d, d, -2))
    per_pixel[per_pixel == -2] = -1
    return (cx, cy, size), per_pixel, int(depth.max())


def render(py: Path, jobs: list[dict], tmp: Path) -> tuple[list[dict], list[np.ndarray]]:
    import OpenImageIO as oiio

    for i, job in enumerate(jobs):
        job.setdefault("png", str(tmp / f"render_{i}.png"))
        job.setdefault("frame", FRAME)
        job.setdefault("res", RES)
    res = subprocess.run([str(py), "-c", JOB, str(ADDON), json.dumps(jobs)], capture_output=True, text=True,
                         timeout=300)
    line = next((ln for ln in res.stdout.splitlines() if ln.startswith("RESULT ")), None)
    assert line, f"Blender failed: {(res.stderr or res.stdout).strip()[-3000:]}"
    images = []
    for job in jobs:
        img = oiio.ImageBuf(job["png"])
        images.append(img.get_pixels(oiio.FLOAT)[..., :3].mean(axis=2))  # grey, 0-1, row 0 at the top
    return json.loads(line[7:]), images


def test_tile_names_and_bounces():
    assert addon.tile_name("/LayeredGround/Layer_003/Tile_001_002") == "L003_Tile_001_002"
    assert addon.tile_name("/World/Ball") is None
    assert addon.transparent_bounces(16) == 40 and addon.transparent_bounces(1024) == addon.MAX_TRANSPARENT_BOUNCES
    assert "pxr" not in {m.split(".")[0] for m in vars(addon) if not m.startswith("_")}


def test_opacity_holes_render_in_cycles_as_the_addon_sets_them_up(bpy_python, tunnel, tmp_path):
    camera, depth, dmax = hole_view(tunnel)
    assert dmax > 8, "the test needs a hole deeper than Cycles' 8 default transparent bounces"
    base = {"bake": str(tunnel), "holes": "auto", "engine": "CYCLES", "camera": camera}
    (setup, control), (img, img_control) = render(bpy_python, [
        dict(base, set_bounces=True, register=True), dict(base, set_bounces=False)], tmp_path)
    s = setup["summary"]
    reached = len(C.open_bake(tunnel).reached_tiles())  # v7: the others under the rest cover, one block a layer
    assert s["form"] == "opacity" and s["layers"] == 16 and s["tiles"] == 16 * reached and s["frame_range"] == [1, 72]
    assert reached < 16 and s["cover_blocks"] == 16
    assert s["layout"] == "merged" and s["holes_variant"] is False and 0 < s["animated_tiles"] < s["tiles"] / 2
    assert s["static_tiles"] + s["animated_tiles"] == s["tiles"] and s["static_meshes"] < 16
    assert setup["bounces"] == 40 and control["bounces"] == 8
    assert setup["shading"] == ["MATERIAL"] and setup["operator"]
    names = setup["names"]
    assert "L000_Tile_001_001" in names and "L015_static" in names and "L000_static" in names
    assert not [n for n in names if n.startswith("Tile_") or "." in n]
    colls = setup["collections"]
    assert [c for c in colls if c.startswith("Layer_")] == [f"Layer_{k:03d}" for k in range(16)]
    assert colls["Layer_015"] == ["L015_static", "Layer_015"]  # no tile changes that deep: one mesh, its Xform
    assert "Ball" in colls["Colliders"] and "Ground" not in names  # hidden ground stays out

    deep, surface, hole = depth == dmax, depth == 0, depth > 0
    assert deep.sum() >= 8 and surface.sum() >= 50
    lit = np.median(img[surface])
    # The add-on's bounces reach the deepest terrace; Cycles' default 8 leave it black.
    assert np.median(img[deep]) > 0.25 * lit, (np.median(img[deep]), lit)
    assert np.median(img_control[deep]) < 0.02
    # From above, the hole is darker (deeper layers are darker) than the surface around it.
    assert np.median(img[hole]) < 0.9 * lit


def test_topology_holes_show_at_default_bounces_and_in_solid(bpy_python, tunnel, tmp_path):
    """--holes topology, and --holes both through the wrapper's variant selection: the carved faces
    are gone from Blender's meshes, so Cycles at its default 8 transparent bounces lights the
    deepest terrace, and Workbench (Solid) shows the hole, darker with depth."""
    camera, depth, dmax = hole_view(tunnel)  # same shot and parameters: the same carving
    src = tunnel.with_name("ball_tunnel.usda")
    jobs = []
    for form in ("topology", "both"):
        bake = tunnel.with_name(f"tunnel_{form}.usdc")
        run_bake(src, bake, cell_size=0.04, layer_spacing=0.0156, tile_size=16, holes=form)
        base = {"bake": str(bake), "holes": "auto", "set_bounces": True, "camera": camera}
        jobs += [dict(base, engine="CYCLES"), dict(base, engine="BLENDER_WORKBENCH")]
    # The control: opacity holes in Workbench, which ignores opacity, so the top layer covers them.
    jobs.append({"bake": str(tunnel), "holes": "auto", "set_bounces": True, "camera": camera,
                 "engine": "BLENDER_WORKBENCH"})
    results, images = render(bpy_python, jobs, tmp_path)
    covered = images[-1]
    deep, surface, hole = depth == dmax, depth == 0, depth > 0
    for i, form in enumerate(("topology", "both")):
        (cyc, solid), (img, img_solid) = results[2 * i:2 * i + 2], images[2 * i:2 * i + 2]
        for r in (cyc, solid):
            s = r["summary"]
            assert s["form"] == "topology" and s["holes_variant"] is (form == "both"), s
            assert (s["source"] != s["path"]) is (form == "both") and s["source"].endswith(
                ".holes-topology.usda" if form == "both" else ".usdc")
            assert r["bounces"] == 8 and r["shading"] != ["MATERIAL"]  # no transparency needed
        lit = np.median(img[surface])
        assert np.median(img[deep]) > 0.25 * lit, (form, np.median(img[deep]), lit)
        assert np.median(img[hole]) < 0.9 * lit, form
        # Solid shows the layer colours (darker with depth): the deepest terrace faces up as the
        # surface does, in a darker colour, and it is not what covers it when the faces stay.
        flat, shown, top = np.median(img_solid[surface]), np.median(img_solid[deep]), np.median(covered[deep])
        assert np.median(img_solid[hole]) < 0.9 * flat, (form, np.median(img_solid[hole]), flat)
        assert 0.5 * flat < shown < 0.9 * flat and abs(shown - top) > 0.1, (form, shown, top, flat)


LAYOUT_JOB = textwrap.dedent("""
    import hashlib, importlib.util, json, sys
    import bpy
    import numpy as np
    spec = importlib.util.spec_from_file_location("usdlayer_blender", sys.argv[1])
    addon = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(addon)
    out = {}
    for bake in sys.argv[2:]:
        for layout, lean in (("tiles", False), ("merged", False), ("merged", True)):
            bpy.ops.wm.read_factory_settings(use_empty=True)
            s = addon.import_bake(bake, layout=layout, lean=lean)
            scene, seen = bpy.context.scene, {}
            for f in (1, 40, 72):
                scene.frame_set(f)
                dg = bpy.context.evaluated_depsgraph_get()
                for coll in bpy.data.collections:
                    if not coll.name.startswith("Layer_"):
                        continue
                    centres, normals, mats = [], [], set()
                    for o in coll.objects:
                        if o.type != "MESH":
                            continue
                        e = o.evaluated_get(dg).data
                        co = np.empty(3 * len(e.vertices), np.float32)
                        e.vertices.foreach_get("co", co)
                        co = co.reshape(-1, 3) @ np.array(o.matrix_world)[:3, :3].T + np.array(o.matrix_world)[:3, 3]
                        corner = np.empty(len(e.loops), np.int32)
                        e.loops.foreach_get("vertex_index", corner)
                        start = np.empty(len(e.polygons), np.int32)
                        e.polygons.foreach_get("loop_start", start)
                        c = np.add.reduceat(co[corner], start, axis=0) / np.diff(np.append(start, len(corner)))[:, None]
                        op = e.attributes.get("displayOpacity")
                        alpha = np.ones(len(op.data) if op else len(c), np.float32)
                        if op is not None:
                            op.data.foreach_get("value", alpha)
                        if op is not None and op.domain != "FACE":  # a constant displayOpacity [1]
                            assert (alpha == 1).all(), (o.name, op.domain)
                            alpha = np.ones(len(c), np.float32)
                        centres.append(np.column_stack([c, alpha]))
                        mats.add(o.active_material.name)
                        nz = np.empty(3 * len(e.loops), np.float32)
                        e.corner_normals.foreach_get("vector", nz)
                        normals.append(nz[2::3])
                    c = np.concatenate(centres).round(5) + 0.0  # rounded first: v4 tiles place their
                    c = c[np.lexsort(c.T[::-1])]  # local points, equal to float32 rounding only
                    seen[f"{coll.name}@{f}"] = [len(c), int((c[:, 3] == 0).sum()), round(float(c[:, 2].sum()), 3),
                                                hashlib.sha1(c.astype(np.float32).tobytes()).hexdigest(), sorted(mats),
                                                round(float(np.concatenate(normals).sum()), 2)]
            out[f"{bake}|{layout}|{lean}"] = {"seen": seen, "summary": {k: s.get(k) for k in (
                "form", "tiles", "cover_blocks", "animated_tiles", "static_tiles", "objects")}}
    print("RESULT " + json.dumps(out))
""")


def test_merged_layout_evaluates_as_every_tile_imported(bpy_python, tunnel):
    """Per layer and frame, the merged layout (and it with lean modifiers) holds the faces of
    Blender's own one-object-per-tile import: their count, the carved ones (displayOpacity 0),
    every face centre's world position, the corner normals' z and the layer's material; for
    opacity and topology holes."""
    topo = tunnel.with_name("tunnel_layout_topology.usdc")
    run_bake(tunnel.with_name("ball_tunnel.usda"), topo, cell_size=0.04, layer_spacing=0.0156, tile_size=16, holes="topology")
    res = subprocess.run([str(bpy_python), "-c", LAYOUT_JOB, str(ADDON), str(tunnel), str(topo)],
                         capture_output=True, text=True, timeout=300)
    line = next((ln for ln in res.stdout.splitlines() if ln.startswith("RESULT ")), None)
    assert line, f"Blender failed: {(res.stderr or res.stdout).strip()[-3000:]}"
    out = json.loads(line[7:])
    for bake, form in ((tunnel, "opacity"), (topo, "topology")):
        full, merged, lean = (out[f"{bake}|{k}"] for k in ("tiles|False", "merged|False", "merged|True"))
        assert merged["seen"] == full["seen"] and lean["seen"] == full["seen"], form
        assert len(full["seen"]) == 16 * 3 and full["summary"]["form"] == merged["summary"]["form"] == form
        reached = len(C.open_bake(bake).reached_tiles())  # v7: the other tiles under one cover block a layer
        assert merged["summary"]["tiles"] == full["summary"]["tiles"] == 16 * reached < 256
        assert merged["summary"]["cover_blocks"] == full["summary"]["cover_blocks"] == 16
        assert merged["summary"]["objects"] < full["summary"]["objects"] / 3
        faces_1, faces_72 = (sum(v[0] for k, v in full["seen"].items() if k.endswith(f"@{f}")) for f in (1, 72))
        carved = sum(v[1] for k, v in full["seen"].items() if k.endswith("@72"))
        if form == "opacity":
            assert carved > 0 and faces_72 == faces_1
        else:
            assert carved == 0 and faces_72 < faces_1  # carved faces are gone from the meshes


REFINED_JOB = textwrap.dedent("""
    import importlib.util, json, sys
    import bpy
    spec = importlib.util.spec_from_file_location("usdlayer_blender", sys.argv[1])
    addon = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(addon)
    out = {}
    for lean in (True, False):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        summary = addon.import_bake(sys.argv[2], lean=lean)
        obj = bpy.data.objects["L000_Tile_001_001"]
        seen = {}
        for frame in (10, 20):
            bpy.context.scene.frame_set(frame)
            mesh = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
            seen[frame] = [len(mesh.vertices), len(mesh.polygons), "st" in mesh.uv_layers]
        out[str(lean)] = {"seen": seen, "lean": summary.get("lean")}
    print("RESULT " + json.dumps(out))
""")


def test_a_refined_tile_imports_with_its_topology_changing_once(bpy_python, tmp_path):
    """Contract v6: a refined top-layer tile's mesh in Blender is the carving grid's before it
    refines and the refined one after, with the add-on's lean modifiers too."""
    from tests.core.test_refine import _shot
    from usd_layered_ground import cli
    from usd_layered_ground.core.refined_mesh import BOTTOM, refined_topology

    _shot(tmp_path / "shot.usda", refine=2)
    assert cli.main(["bake", str(tmp_path / "shot.usda"), str(tmp_path / "out.usdc"), "-qq"]) == 0
    res = subprocess.run([str(bpy_python), "-c", REFINED_JOB, str(ADDON), str(tmp_path / "out.usdc")],
                         capture_output=True, text=True, timeout=300)
    line = next((ln for ln in res.stdout.splitlines() if ln.startswith("RESULT ")), None)
    assert line, f"Blender failed: {(res.stderr or res.stdout).strip()[-3000:]}"
    topo = refined_topology(32, 32, 2, BOTTOM)  # tile (1, 1), over refined (0, 1)
    for lean, got in json.loads(line[7:]).items():
        assert got["seen"]["10"][:2] == [33 * 33, 32 * 32], lean
        assert got["seen"]["20"][:2] == [topo.points, len(topo.counts)], lean


CONTOUR_JOB = textwrap.dedent("""
    import importlib.util, json, sys
    import bpy
    import numpy as np
    spec = importlib.util.spec_from_file_location("usdlayer_blender", sys.argv[1])
    addon = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(addon)
    names, frames = json.loads(sys.argv[3]), json.loads(sys.argv[4])
    out = {}
    for lean in (True, False):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        addon.import_bake(sys.argv[2], lean=lean)
        got = {}
        for name in names:
            obj = bpy.data.objects[name]
            mods = [m for m in obj.modifiers if m.type == "MESH_SEQUENCE_CACHE"]
            pts = {}
            for f in frames:
                bpy.context.scene.frame_set(f)
                e = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
                co = np.empty(3 * len(e.vertices), np.float32)
                e.vertices.foreach_get("co", co)
                m = np.array(obj.matrix_world)
                pts[f] = (co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]).tolist()
            got[name] = {"animated": bool(mods), "read": sorted(mods[0].read_data) if mods else [], "points": pts}
        out[str(lean)] = got
    print("RESULT " + json.dumps(out))
""")


def test_contour_lower_layer_tiles_import_animated_with_their_moved_points(bpy_python, tmp_path):
    """Outline 'contour' (contract v9): a lower-layer tile with points samples is imported as an
    animated mesh in the merged layout, lean or not, and at each frame its vertices are where Usd
    composes the bake's moved points (world space)."""
    inp = tmp_path / "ball_tunnel.usda"
    shutil.copy(SAMPLES / "ball_tunnel.usda", inp)
    out = tmp_path / "contour.usdc"
    run_bake(inp, out, cell_size=0.05, layer_count=4, tile_size=16, frames=(1, 40), outline="contour")
    stage = Usd.Stage.Open(str(out))
    want, names = {}, []
    for k in (1, 2, 3):
        for prim in stage.GetPrimAtPath(f"/LayeredGround/Layer_{k:03d}").GetChildren():
            times = prim.GetAttribute("points").GetTimeSamples()
            if not times:
                continue
            name = addon.tile_name(str(prim.GetPath()))
            names.append(name)
            mesh = UsdGeom.Mesh(prim)
            want[name] = {}
            for f in (1, 20, 40):
                m = mesh.ComputeLocalToWorldTransform(f)
                want[name][f] = np.array([m.Transform(v) for v in mesh.GetPointsAttr().Get(f)])
    assert names, "the contour bake holds no lower-layer points samples: nothing to test"
    moved = max(np.abs(w[40] - w[1]).max() for w in want.values())
    assert moved > 0.005, "no lower-layer vertex moved between frames 1 and 40: nothing to test"
    res = subprocess.run([str(bpy_python), "-c", CONTOUR_JOB, str(ADDON), str(out), json.dumps(names),
                          json.dumps([1, 20, 40])], capture_output=True, text=True, timeout=300)
    line = next((ln for ln in res.stdout.splitlines() if ln.startswith("RESULT ")), None)
    assert line, f"Blender failed: {(res.stderr or res.stdout).strip()[-3000:]}"
    for lean, got in json.loads(line[7:]).items():
        for name in names:
            assert got[name]["animated"], (lean, name)
            if lean == "True":
                assert "VERT" in got[name]["read"], got[name]["read"]
            for f in (1, 20, 40):
                np.testing.assert_allclose(np.array(got[name]["points"][str(f)]), want[name][f], atol=1e-5,
                                           err_msg=f"lean={lean} {name} frame {f}")
