"""Open a usdlayer bake in Blender (4.2 or later; tested with 5.0.1), set up to show its holes.

Add-on: Edit > Preferences > Add-ons > Install from Disk, this file; then File > Import > usdlayer
bake (.usd*). Headless: ``blender --background --python blender.py -- OUT.usdc [--holes topology]
[--layout tiles] [--no-lean] [--save shot.blend]``. From Blender's Python: ``import_bake(path)``.
``python -m usd_layered_ground.dcc.blender --path`` prints where this file is; docs/blender.md says
what the import sets up. Self-contained: it imports nothing of
usd_layered_ground, and USD only as Blender's own ``pxr`` (``blender_pxr``), inside functions."""

import glob  # noqa: E401 (the add-on is one file, kept under 400 lines)
import hashlib
import os
import re
import sys
from pathlib import Path

try:
    import bpy
except ImportError:  # outside Blender: only --path and the helpers without bpy work
    bpy = None

bl_info = {"name": "usdlayer bake import", "author": "usd_layered_ground", "version": (0, 2, 0),
           "blender": (4, 2, 0), "location": "File > Import > usdlayer bake (.usd*)", "category": "Import-Export",
           "description": "Import a usd_layered_ground bake: named tiles, layer collections, holes that show"}

GROUND = "/LayeredGround"
REST = GROUND + "/Rest"
LOOKS = GROUND + "/Looks"
_TILE = re.compile(r"^/LayeredGround/Layer_(\d+)/((?:Tile|Cover)_\d+_\d+)$")  # v7: a cover block too
_LAYER = re.compile(r"^/LayeredGround/Layer_(\d+)$")
_LAYER_NAME = re.compile(r"^Layer_(\d+)$")
#: Cycles' transparent bounces: 2 per layer (in and out of a tunnel) + 8, at most this.
MAX_TRANSPARENT_BOUNCES = 256
LAYOUTS = ("merged", "tiles")


def tile_name(prim_path: str) -> str | None:
    """``/LayeredGround/Layer_003/Tile_001_002`` -> ``L003_Tile_001_002``; None for other prims."""
    m = _TILE.match(prim_path)
    return f"L{m.group(1)}_{m.group(2)}" if m else None


def transparent_bounces(layers: int) -> int:
    """Cycles' transparent bounces for a stack of this many layers."""
    return min(2 * layers + 8, MAX_TRANSPARENT_BOUNCES)


# -- what the file holds, read with Blender's own USD -------------------------------

def _pxr_dirs() -> list[str]:
    """Blender's Python site-packages, which hold its ``pxr``: ``<version>/python/lib/python3.*/
    site-packages`` (Windows: ``lib/site-packages``) of the Blender binary or the bpy module."""
    roots = [bpy.utils.system_resource("PYTHON"), os.path.join(bpy.utils.resource_path("LOCAL"), "python"),
             os.path.join(Path(bpy.__file__).resolve().parents[3], "python")] if bpy else []  # 5.0/scripts/modules/bpy
    here = f"python{sys.version_info[0]}.{sys.version_info[1]}"  # this Python's first, then by name, not as listed
    dirs = [d for r in filter(None, roots) for d in sorted(glob.glob(os.path.join(r, "lib", "python3*", "site-packages")),
            key=lambda d: (Path(d).parent.name != here, d)) + [os.path.join(r, "lib", "site-packages")]
            if os.path.isdir(os.path.join(d, "pxr"))]
    return list(dict.fromkeys(dirs))


def blender_pxr():
    """Sdf of Blender's own USD (the libraries its importer runs on), imported on first use. Inside
    Blender its site-packages is on sys.path already; for the bpy module it is put first, so
    that no other copy of USD (usd-core) loads into Blender's process."""
    if "pxr" not in sys.modules and (dirs := _pxr_dirs()) and dirs[0] not in sys.path:
        sys.path.insert(0, dirs[0])
    try:
        from pxr import Sdf
    except ImportError as exc:
        raise ImportError(f"this Blender has no USD Python module (pxr): {exc}") from exc
    return Sdf


def _children(spec) -> dict:
    return {c.name: c for c in spec.nameChildren} if spec else {}


def bake_info(path: str) -> dict:
    """What the import needs from the bake's root layer, read with Sdf (nothing composed): hole form,
    variant set and selection, stage metadata, each layer's translate and the tiles that change in it
    (an ``over`` of its own, or in a ``holes`` variant), rest tiles, the root prims of the layers below."""
    Sdf = blender_pxr()
    layer = Sdf.Layer.FindOrOpen(path)
    if layer is None:
        raise ValueError(f"cannot open {path}")
    root, ground = layer.pseudoRoot, layer.GetPrimAtPath(GROUND)
    form = ground.attributes.get("layeredGround:holes") if ground else None
    info = {"form": str(form.default) if form and form.default else "opacity",
            "holes_variant": bool(ground and "holes" in ground.variantSets.keys()),
            "selection": ground.variantSelections.get("holes") if ground else None,
            "meta": {"upAxis": str(root.GetInfo("upAxis")) if root.HasInfo("upAxis") else "Y",
                     "metersPerUnit": float(root.GetInfo("metersPerUnit")) if root.HasInfo("metersPerUnit") else 0.01,
                     **{k: getattr(layer, k) for k in ("startTimeCode", "endTimeCode", "framesPerSecond",
                                                       "timeCodesPerSecond")}},
            "layers": {}, "rest_tiles": sorted(_children(layer.GetPrimAtPath(REST))), "_layer": layer, "_open": []}
    specs = [_children(ground)] + ([_children(v.primSpec) for v in ground.variantSets["holes"].variants.values()]
                                   if info["holes_variant"] else [])
    for name, spec in specs[0].items():
        if m := _LAYER_NAME.match(name):
            t = spec.attributes.get("xformOp:translate")
            info["layers"][int(m.group(1))] = tuple(t.default) if t and t.default is not None else (0.0, 0.0, 0.0)
    info["changing"] = {k: sorted({t for s in specs for t in _children(s.get(f"Layer_{k:03d}"))})
                        for k in info["layers"]}
    info["refined"] = {p for t in info["changing"].get(0, [])  # contract v6: topology changes once
                       if layer.ListTimeSamplesForPath(f"{(p := f'{GROUND}/Layer_000/{t}')}.faceVertexCounts")}
    roots, todo = {p.name for p in layer.rootPrims}, [layer]
    while todo:  # the layers below stay open (in _open): Blender's importer finds them in USD's registry
        lay = todo.pop()
        for sub in lay.subLayerPaths:
            below = Sdf.Layer.FindOrOpen(lay.ComputeAbsolutePath(sub))
            if below is not None and below not in info["_open"]:
                info["_open"].append(below)
                roots |= {p.name for p in below.rootPrims}
                todo.append(below)
    info["roots"] = sorted("/" + r for r in roots if "/" + r != GROUND)
    return info


def write_wrapper(path: str, selection: str, meta: dict, folder: str | None = None) -> Path:
    """A .usda, written with Sdf, that sublayers the bake (absolute path) with ``holes = selection``
    on /LayeredGround. A stage's metadata comes from its root layer only, so ``meta`` (upAxis,
    metersPerUnit, the time codes and rates, from ``bake_info``) is copied onto it. It is kept
    in ``folder`` (default ~/.cache/usdlayer/blender), since the animation keeps reading it."""
    Sdf = blender_pxr()
    root = Path(folder) if folder else Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "usdlayer" / "blender"
    out = root / f"{Path(path).stem}.{hashlib.sha1(path.encode()).hexdigest()[:12]}.holes-{selection}.usda"
    out.parent.mkdir(parents=True, exist_ok=True)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.defaultPrim = GROUND[1:]
    for key in ("startTimeCode", "endTimeCode", "framesPerSecond", "timeCodesPerSecond"):
        setattr(layer, key, float(meta[key]))
    layer.pseudoRoot.SetInfo("upAxis", meta["upAxis"])
    layer.pseudoRoot.SetInfo("metersPerUnit", float(meta["metersPerUnit"]))
    layer.subLayerPaths.append(Path(path).resolve().as_posix())
    over = Sdf.PrimSpec(layer.pseudoRoot, GROUND[1:], Sdf.SpecifierOver)
    over.variantSelections["holes"] = selection
    tmp = out.with_name(out.stem + ".tmp.usda")
    if not layer.Export(str(tmp)):
        raise OSError(f"cannot write {tmp}")
    os.replace(tmp, out)
    if (stale := Sdf.Layer.Find(str(out))) is not None:
        stale.Reload()  # an earlier import in this process holds the old text
    return out


# -- Blender ----------------------------------------------------------------------

def prim_path(obj) -> str:
    """The USD prim an imported object came from: Blender keeps it only on animated meshes (the
    Mesh Sequence Cache modifier's ``object_path``); for the rest it is the chain of parents,
    each name without the ``.NNN`` Blender adds on a clash (USD names hold no dot)."""
    for mod in obj.modifiers:
        if mod.type == "MESH_SEQUENCE_CACHE" and mod.object_path:
            return mod.object_path
    parts = []
    while obj is not None:
        parts.append(obj.name.split(".")[0])
        obj = obj.parent
    return "/" + "/".join(reversed(parts))


def _rest_arrays(layer, names: list[str]) -> dict:
    """Each rest tile's points (V, 3) in its layer's frame (v4: its translate added), face sizes, corner
    vertices and per-corner st (None when the bake has none), as numpy."""
    import numpy as np

    out = {}
    for name in names:
        attrs = layer.GetPrimAtPath(f"{REST}/{name}").attributes
        pts, counts, idx = (np.asarray(attrs[a].default, dtype=np.int32 if "face" in a else np.float32) for a in
                            ("points", "faceVertexCounts", "faceVertexIndices"))
        t, st = attrs.get("xformOp:translate"), attrs.get("primvars:st")  # t: contract v4's tile frame
        pts = pts.reshape(-1, 3) + (np.asarray(t.default) if t and t.default is not None else 0.0)
        uv = np.asarray(st.default, np.float32).reshape(-1, 2) if st and st.default is not None else None
        out[name] = (pts, counts, idx, uv if uv is None or str(st.GetInfo("interpolation")) == "faceVarying" else uv[idx])
    return out


def static_mesh(name: str, parts: list):
    """One mesh of the rest tiles ``parts`` (``_rest_arrays``), built with bulk array copies; its
    faces carry ``displayOpacity`` 1, as an imported tile's, for the layer material."""
    import numpy as np

    offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
    pts, counts = (np.concatenate([p[i] for p in parts]) for i in (0, 1))
    idx = np.concatenate([p[2] + o for p, o in zip(parts, offsets)]).astype(np.int32)
    me = bpy.data.meshes.new(name)
    for items, key, values in ((me.vertices, "co", pts), (me.loops, "vertex_index", idx),
                               (me.polygons, "loop_start", (np.cumsum(counts) - counts).astype(np.int32))):
        items.add(len(values))
        items.foreach_set(key, values.ravel())
    me.update(calc_edges=True)
    if all(p[3] is not None for p in parts):  # v4 may leave st out (uvs = false)
        me.uv_layers.new(name="st").uv.foreach_set("vector", np.concatenate([p[3] for p in parts]).ravel())
    me.attributes.new("displayOpacity", "FLOAT", "FACE").data.foreach_set("value", np.ones(len(counts), np.float32))
    return me


def build_static(info: dict, objects: dict, layer_colls: dict, materials: dict) -> dict:
    """Every layer's tiles that never change as one mesh object ``L003_static`` under the layer's
    Xform (made here when the import has none), its material linked to the object; layers with
    the same static tiles share the mesh."""
    ground = objects.get(GROUND)
    rest = _rest_arrays(info["_layer"], info["rest_tiles"])
    meshes, made, covers = {}, 0, 0
    for k, translate in sorted(info["layers"].items()):
        changing = set(info["changing"][k])
        static = tuple(t for t in info["rest_tiles"] if t not in changing)
        if not static:
            continue
        parent = objects.get(f"{GROUND}/Layer_{k:03d}")
        if parent is None:
            parent = bpy.data.objects.new(f"Layer_{k:03d}", None)
            parent.parent, parent.location = ground, translate
            layer_colls[k].objects.link(parent)
        if static not in meshes:
            meshes[static] = static_mesh(f"L{k:03d}_static", [rest[t] for t in static])
        obj = bpy.data.objects.new(f"L{k:03d}_static", meshes[static])
        obj.parent, obj["usdlayer_tiles"] = parent, len(static)
        layer_colls[k].objects.link(obj)
        if (mat := materials.get(f"Layer_{k:03d}")) is not None:
            obj.data.materials.append(mat) if not obj.data.materials else None
            obj.material_slots[0].link, obj.material_slots[0].material = "OBJECT", mat
        made += sum(1 for t in static if t.startswith("Tile_"))
        covers += sum(1 for t in static if t.startswith("Cover_"))  # v7: the rest cover's blocks
    return {"static_tiles": made, "cover_blocks": covers, "static_meshes": len(meshes)}


def _collection(name: str, parent):
    coll = bpy.data.collections.new(name)
    parent.children.link(coll)
    return coll


def import_bake(path: str, *, holes: str = "auto", layout: str = "merged", set_bounces: bool = True,
                set_viewport: bool = True, lean: bool = True, wrapper_dir: str | None = None,
                **importer_options) -> dict:
    """Import the bake at ``path`` into the current scene and set it up; returns a summary.

    holes: for a bake with both forms (a ``holes`` variant set), "auto" and "topology" compose
    the topology variant, "opacity" the opacity one, through a wrapper layer; other bakes import
    as baked. layout: "merged" imports only the tiles that change, as Blender's animated meshes,
    and each layer's other tiles as one static mesh (``build_static``); "tiles" imports every
    tile, as Blender alone does. set_bounces, set_viewport: Cycles' transparent bounces and Material
    Preview for opacity holes. lean: ``make_lean`` (False: read all). Others: ``wm.usd_import``'s."""
    if holes not in ("auto", "topology", "opacity") or layout not in LAYOUTS:
        raise ValueError(f"holes must be auto, topology or opacity, and layout merged or tiles: {holes!r}, {layout!r}")
    path = str(Path(path).resolve())
    info = bake_info(path)
    source, form = path, info["form"]
    if info["holes_variant"]:
        form = "opacity" if holes == "opacity" else "topology"
        source = str(write_wrapper(path, form, info["meta"], wrapper_dir))
    elif form == "both":
        form = info["selection"] or "opacity"
    merged = layout == "merged" and bool(info["rest_tiles"])  # a v1 bake has no rest class
    scene = bpy.context.scene
    before, mats_before = set(bpy.data.objects), set(bpy.data.materials)
    landed = {bpy.context.collection, scene.collection}  # where the importer links what it makes
    options = dict(set_frame_range=True, import_visible_only=True, import_guide=False, import_proxy=False,
                   import_render=True, import_subdivision=False, read_mesh_attributes=True,
                   read_mesh_colors=True, create_collection=False)
    if merged:
        mask = [f"{GROUND}/Layer_{k:03d}/{t}" for k, ts in sorted(info["changing"].items()) for t in ts]
        options.update(prim_path_mask=";".join(mask + [LOOKS] + info["roots"]), merge_parent_xform=False,
                       import_all_materials=True)
    options.update(importer_options)
    if "FINISHED" not in (result := bpy.ops.wm.usd_import(filepath=source, **options)):
        raise RuntimeError(f"Blender's USD import of {source} failed: {result}")
    new = [o for o in bpy.data.objects if o not in before]
    top = _collection(Path(path).stem, scene.collection)
    colliders = _collection("Colliders", top)
    layer_colls = {k: _collection(f"Layer_{k:03d}", top) for k in sorted(info["layers"])}  # in depth order
    tiles, covers, animated, paths, by_path = 0, 0, 0, [], {}
    for obj in new:
        paths.append((obj, p := prim_path(obj)))
        by_path.setdefault(p, obj)
        if m := _TILE.match(p) or _LAYER.match(p):
            dest = layer_colls.get(int(m.group(1))) or top
        else:
            dest = top if p == GROUND or p.startswith(GROUND + "/") else colliders
        if name := tile_name(p):
            obj.name = obj.data.name = name
            covers += "_Cover_" in name  # v7: a block of the rest cover, not a tile
            tiles += "_Cover_" not in name
            animated += any(mod.type == "MESH_SEQUENCE_CACHE" for mod in obj.modifiers)
        dest.objects.link(obj)
        for coll in (c for c in landed if obj.name in c.objects):  # not users_collection: it scans all
            coll.objects.unlink(obj)
    materials = {}  # the layer materials, by their prim's name
    for mat in (m for m in bpy.data.materials if m not in mats_before and _LAYER_NAME.match(m.name.split(".")[0])):
        materials.setdefault(mat.name.split(".")[0], mat)
    summary = {"path": path, "source": source, "form": form, "holes_variant": info["holes_variant"],
               "layout": "merged" if merged else "tiles", "layers": len(layer_colls), "tiles": tiles,
               "cover_blocks": covers,
               "animated_tiles": animated, "objects": len(new), "collection": top.name,
               "frame_range": [scene.frame_start, scene.frame_end], "fps": scene.render.fps / scene.render.fps_base}
    if merged:
        summary.update(build_static(info, by_path, layer_colls, materials))
        summary["tiles"] += summary["static_tiles"]
    if form == "opacity":
        for mat in materials.values():
            if hasattr(mat, "surface_render_method"):
                mat.surface_render_method = "DITHERED"
        if set_bounces:
            cycles = scene.cycles
            cycles.transparent_max_bounces = max(cycles.transparent_max_bounces, transparent_bounces(len(layer_colls)))
            summary["transparent_max_bounces"] = cycles.transparent_max_bounces
        views = [s for sc in bpy.data.screens for a in sc.areas for s in a.spaces if s.type == "VIEW_3D"]
        for space in views if set_viewport else ():
            space.shading.type = "MATERIAL"
        if set_viewport and not views:
            summary["note"] = "no 3D view open: use Material Preview or Rendered shading to see the holes"
        summary["viewports_set"] = len(views) if set_viewport else 0
    if lean:
        summary["lean"] = make_lean(paths, form, info["refined"])
    scene["usdlayer"] = {k: v for k, v in summary.items() if v is not None}
    return summary


def make_lean(objects, form: str, refined=frozenset()) -> dict:
    """Animated tiles' cache modifiers, from (object, prim path) pairs, read only what changes:
    points and normals, attributes; faces and UVs only for topology holes and refined tiles."""
    trimmed = 0
    for obj, path in objects:
        cache = [mod for mod in obj.modifiers if mod.type == "MESH_SEQUENCE_CACHE"] if _TILE.match(path) else []
        for mod in cache:  # a refined top-layer tile's faces and UVs change once (contract v6)
            mod.read_data = {"VERT", "ATTRIBUTES"} | ({"POLY", "UV"} if form == "topology" or path in refined else set())
        trimmed += bool(cache)
    return {"trimmed_modifiers": trimmed}


# -- the add-on -------------------------------------------------------------------

_CLASSES: list = []


def _build_classes() -> list:
    from bpy.props import BoolProperty, EnumProperty, StringProperty
    from bpy_extras.io_utils import ImportHelper

    class IMPORT_SCENE_OT_usdlayer_bake(bpy.types.Operator, ImportHelper):
        """Import a usd_layered_ground bake with its holes set up to show"""
        bl_idname = "import_scene.usdlayer_bake"
        bl_label = "Import usdlayer bake"
        bl_options = {"REGISTER", "UNDO"}
        filter_glob: StringProperty(default="*.usd;*.usda;*.usdc", options={"HIDDEN"})
        holes: EnumProperty(name="Holes", default="auto", items=[
            ("auto", "Auto", "Cut faces (topology) when the bake has both forms, else as baked"),
            ("topology", "Topology", "Select the topology variant: carved faces removed"),
            ("opacity", "Opacity", "Select the opacity variant: carved faces have displayOpacity 0")])
        layout: EnumProperty(name="Layout", default="merged", items=[
            ("merged", "Merged", "Tiles that change as animated meshes, the rest one mesh per layer"),
            ("tiles", "Tiles", "Every tile an object, as Blender's own USD import")])
        lean: BoolProperty(name="Lean", default=True, description="Cache modifiers read only what changes")

        def execute(self, context):
            s = import_bake(self.filepath, holes=self.holes, layout=self.layout, lean=self.lean)
            self.report({"INFO"}, f"usdlayer: {s['tiles']} tiles in {s['layers']} layers, {s['form']} holes")
            return {"FINISHED"}

    return [IMPORT_SCENE_OT_usdlayer_bake]


def _menu(self, context):
    self.layout.operator("import_scene.usdlayer_bake", text="usdlayer bake (.usd*)")


def register():
    _CLASSES[:] = _CLASSES or _build_classes()
    for cls in _CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.TOPBAR_MT_file_import.append(_menu)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(_menu)
    for cls in reversed(_CLASSES):
        bpy.utils.unregister_class(cls)


def _main(argv: list[str]) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="blender --background --python blender.py --",
                                 description="Import a usdlayer bake into Blender, set up to show its holes.")
    ap.add_argument("--path", action="store_true", help="print this file's path and exit")
    ap.add_argument("bake", nargs="?", help="the bake (.usd, .usda, .usdc)")
    ap.add_argument("--holes", choices=("auto", "topology", "opacity"), default="auto", help="see import_bake")
    ap.add_argument("--layout", choices=LAYOUTS, default="merged", help="see import_bake")
    ap.add_argument("--lean", action=argparse.BooleanOptionalAction, default=True, help="see make_lean")
    ap.add_argument("--save", metavar="BLEND", help="save the scene as this .blend")
    args = ap.parse_args(argv)
    if args.path:
        return print(Path(__file__).resolve()) or 0
    if bpy is None or not args.bake:
        ap.error(f"give the bake, inside Blender: blender --background --python {Path(__file__).resolve()} -- BAKE")
    print("usdlayer:", import_bake(args.bake, holes=args.holes, layout=args.layout, lean=args.lean))
    if args.save:
        bpy.ops.wm.save_as_mainfile(filepath=str(Path(args.save).resolve()))
    return 0


if __name__ == "__main__":
    _argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else ([] if bpy else sys.argv[1:])
    sys.exit(_main(_argv))
