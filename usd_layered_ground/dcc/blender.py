"""Open a usdlayer bake in Blender (4.2 or later; tested with 5.0.1), set up to show its holes.

Add-on: Edit > Preferences > Add-ons > Install from Disk, this file; then File > Import >
usdlayer bake (.usd*). Headless: ``blender --background --python blender.py -- OUT.usdc
[--holes topology] [--lean] [--save shot.blend]``. From Blender's Python: load this file as a
module and call ``import_bake(path)``. ``python -m usd_layered_ground.dcc.blender --path``
prints where this file is. README.md ("Open the bake in Blender") says what the import sets
up. The file is self-contained: it imports nothing of usd_layered_ground and no USD module
(Blender ships none); it reads a crate file's token table itself.
"""

import hashlib
import os
import re
import struct
import sys
from pathlib import Path

try:
    import bpy
except ImportError:  # outside Blender: only --path and the helpers without bpy work
    bpy = None

bl_info = {"name": "usdlayer bake import", "author": "usd_layered_ground", "version": (0, 1, 0),
           "blender": (4, 2, 0), "location": "File > Import > usdlayer bake (.usd*)", "category": "Import-Export",
           "description": "Import a usd_layered_ground bake: named tiles, layer collections, holes that show"}

GROUND = "/LayeredGround"
_TILE = re.compile(r"^/LayeredGround/Layer_(\d+)/(Tile_\d+_\d+)$")
_LAYER = re.compile(r"^/LayeredGround/Layer_(\d+)$")
#: Cycles' transparent bounces: 2 per layer (in and out of a tunnel) + 8, at most this.
MAX_TRANSPARENT_BOUNCES = 256


def tile_name(prim_path: str) -> str | None:
    """``/LayeredGround/Layer_003/Tile_001_002`` -> ``L003_Tile_001_002``; None for other prims."""
    m = _TILE.match(prim_path)
    return f"L{m.group(1)}_{m.group(2)}" if m else None


def transparent_bounces(layers: int) -> int:
    """Cycles' transparent bounces for a stack of this many layers."""
    return min(2 * layers + 8, MAX_TRANSPARENT_BOUNCES)


# -- what the file holds, read without USD ------------------------------------------

def _lz4_length(src: bytes, i: int, n: int) -> tuple[int, int]:
    """An LZ4 length of nibble n, extended by 255-bytes: (length, next index)."""
    if n == 15:
        while True:
            b = src[i]
            i += 1
            n += b
            if b != 255:
                break
    return n, i


def _lz4_block(src: bytes, size: int) -> bytes:
    """Decompress one LZ4 block (the format of TfFastCompression's chunks)."""
    out, i = bytearray(), 0
    while i < len(src):
        tok = src[i]
        lit, i = _lz4_length(src, i + 1, tok >> 4)
        out += src[i:i + lit]
        i += lit
        if i >= len(src):
            break
        off = src[i] | src[i + 1] << 8
        ml, i = _lz4_length(src, i + 2, tok & 15)
        start = len(out) - off
        for k in range(ml + 4):  # a match may overlap its own output
            out.append(out[start + k])
    if len(out) != size:
        raise ValueError("bad LZ4 block")
    return bytes(out)


def _fast_decompress(src: bytes, size: int) -> bytes:
    """TfFastCompression's buffer: a chunk count of 0, then one LZ4 block (more chunks: over 2 GB)."""
    if src[0] != 0:
        raise ValueError("a token table of more than one chunk")
    return _lz4_block(src[1:], size)


def crate_tokens(path: str) -> list[str]:
    """The token table of a .usdc (crate) file: every name it uses, in no useful order."""
    with open(path, "rb") as f:
        head = f.read(24)
        if head[:8] != b"PXR-USDC":
            raise ValueError("not a crate file")
        (toc,) = struct.unpack_from("<Q", head, 16)
        f.seek(toc)
        (count,) = struct.unpack("<Q", f.read(8))
        sections = {}
        for _ in range(count):
            rec = f.read(32)
            sections[rec[:16].rstrip(b"\0").decode()] = struct.unpack_from("<qq", rec, 16)
        start, _ = sections["TOKENS"]
        f.seek(start)
        n, usize = struct.unpack("<QQ", f.read(16))
        if head[8:11] < bytes((0, 4, 0)):  # before 0.4: tokens stored plain
            raw = f.read(usize)
        else:
            (csize,) = struct.unpack("<Q", f.read(8))
            raw = _fast_decompress(f.read(csize), usize)
    return raw.decode("utf-8", "replace").split("\0")[:n]


def has_holes_variant(path: str) -> bool | None:
    """Whether the bake carries the ``holes`` variant set (``--holes both``); None: cannot tell.

    Crate files: the token table names the set, its two variants and the
    ``variantSetNames`` field. Text files: the ``variantSet "holes"`` block.
    """
    try:
        with open(path, "rb") as f:
            magic = f.read(8)
        if magic == b"PXR-USDC":
            tokens = set(crate_tokens(path))
            return {"holes", "opacity", "topology", "variantSetNames"} <= tokens
        text = Path(path).read_text(errors="replace")
        return re.search(r'variantSet\s+"holes"', text) is not None
    except (OSError, ValueError, KeyError, IndexError, struct.error):
        return None


def wrapper_path(path: str, selection: str, folder: str | None = None) -> Path:
    root = Path(folder) if folder else Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "usdlayer" / "blender"
    digest = hashlib.sha1(str(Path(path).resolve()).encode()).hexdigest()[:12]
    return root / f"{Path(path).stem}.{digest}.holes-{selection}.usda"


def write_wrapper(path: str, selection: str, meta: dict, folder: str | None = None) -> Path:
    """A .usda that sublayers the bake (absolute path) with ``holes = selection`` on /LayeredGround.

    A stage's metadata comes from its root layer only, so ``meta`` (upAxis,
    metersPerUnit, the time codes and rates) is copied onto the wrapper.
    """
    out = wrapper_path(path, selection, folder)
    out.parent.mkdir(parents=True, exist_ok=True)
    lines = ["#usda 1.0", "(", f'    defaultPrim = "{GROUND[1:]}"', f'    upAxis = "{meta["upAxis"]}"']
    for key in ("metersPerUnit", "startTimeCode", "endTimeCode", "framesPerSecond", "timeCodesPerSecond"):
        lines.append(f"    {key} = {meta[key]!r}")
    lines += [f"    subLayers = [@{Path(path).resolve().as_posix()}@]", ")", "",
              f'over "{GROUND[1:]}" (variants = {{ string holes = "{selection}" }})', "{", "}", ""]
    tmp = out.with_suffix(".tmp")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, out)
    return out


# -- Blender ----------------------------------------------------------------------

def prim_path(obj) -> str:
    """The USD prim an imported object came from.

    Blender keeps it only on animated meshes (the Mesh Sequence Cache modifier's
    ``object_path``); for the rest it is the chain of parents, each name without
    the ``.NNN`` Blender adds on a clash (USD names hold no dot).
    """
    for mod in obj.modifiers:
        if mod.type == "MESH_SEQUENCE_CACHE" and mod.object_path:
            return mod.object_path
    parts = []
    while obj is not None:
        parts.append(obj.name.split(".")[0])
        obj = obj.parent
    return "/" + "/".join(reversed(parts))


def _probe_metadata(path: str) -> dict:
    """The stage metadata, as Blender's importer reads it, from an import of one small prim."""
    scene = bpy.context.scene
    before = set(bpy.data.objects)
    keep = (scene.frame_start, scene.frame_end, scene.render.fps, scene.render.fps_base)
    bpy.ops.wm.usd_import(filepath=path, set_frame_range=True, prim_path_mask=GROUND + "/Looks",
                          import_materials=False, import_visible_only=False, create_world_material=False)
    new = [o for o in bpy.data.objects if o not in before]
    root = next((o for o in new if o.parent is None), None)
    fps = scene.render.fps / scene.render.fps_base
    meta = {"startTimeCode": float(scene.frame_start), "endTimeCode": float(scene.frame_end),
            "framesPerSecond": fps, "timeCodesPerSecond": fps, "upAxis": "Z", "metersPerUnit": 1.0}
    if root is not None:
        m = root.matrix_world
        meta["upAxis"] = "Y" if abs(m[2][1]) > 0.5 else "Z"  # Blender turns a Y-up stage's roots +90° about x
        meta["metersPerUnit"] = float(m.to_scale()[0]) * scene.unit_settings.scale_length
    for o in new:
        bpy.data.objects.remove(o)
    scene.frame_start, scene.frame_end, scene.render.fps, scene.render.fps_base = keep
    return meta


def _set_viewports(shading: str) -> int:
    views = [s for screen in bpy.data.screens for a in screen.areas for s in a.spaces if s.type == "VIEW_3D"]
    for space in views:
        space.shading.type = shading
    return len(views)


def _collection(name: str, parent):
    coll = bpy.data.collections.new(name)
    parent.children.link(coll)
    return coll


def import_bake(path: str, *, holes: str = "auto", set_bounces: bool = True, set_viewport: bool = True,
                lean: bool = False, wrapper_dir: str | None = None, **importer_options) -> dict:
    """Import the bake at ``path`` into the current scene and set it up; returns a summary.

    holes: "auto" selects the topology variant when the bake has one (``--holes
    both``), "topology" always composes it (a no-op without the variant set),
    "opacity" imports the file as its default selection has it. set_bounces:
    raise Cycles' transparent bounces for opacity holes. set_viewport: Material
    Preview in every 3D view for opacity holes. lean: see ``make_lean``. Other
    keywords go to ``bpy.ops.wm.usd_import``.
    """
    if holes not in ("auto", "topology", "opacity"):
        raise ValueError(f"holes must be auto, topology or opacity, not {holes!r}")
    path = str(Path(path).resolve())
    variant = has_holes_variant(path) if holes != "opacity" else False
    source = path
    if holes == "topology" or (holes == "auto" and variant):
        source = str(write_wrapper(path, "topology", _probe_metadata(path), wrapper_dir))
    scene = bpy.context.scene
    before = set(bpy.data.objects)
    landed = {bpy.context.collection, scene.collection}  # where the importer links what it makes
    options = dict(set_frame_range=True, import_visible_only=True, import_guide=False, import_proxy=False,
                   import_render=True, import_subdivision=False, read_mesh_attributes=True,
                   read_mesh_colors=True, create_collection=False)
    options.update(importer_options)
    result = bpy.ops.wm.usd_import(filepath=source, **options)
    if "FINISHED" not in result:
        raise RuntimeError(f"Blender's USD import of {source} failed: {result}")
    new = [o for o in bpy.data.objects if o not in before]
    top = _collection(Path(path).stem, scene.collection)
    colliders = _collection("Colliders", top)
    layer_colls: dict[int, object] = {}
    tiles, animated, materials, paths = 0, 0, set(), []
    for obj in new:
        p = prim_path(obj)
        paths.append((obj, p))
        m = _TILE.match(p) or _LAYER.match(p)
        if m:
            k = int(m.group(1))
            if k not in layer_colls:
                layer_colls[k] = _collection(f"Layer_{m.group(1)}", top)
            dest = layer_colls[k]
        else:
            dest = top if p == GROUND or p.startswith(GROUND + "/") else colliders
        name = tile_name(p)
        if name:
            obj.name = obj.data.name = name
            tiles += 1
            animated += any(mod.type == "MESH_SEQUENCE_CACHE" for mod in obj.modifiers)
            materials.update(mat for mat in obj.data.materials if mat is not None)
        dest.objects.link(obj)
        for coll in (c for c in landed if obj.name in c.objects):  # not users_collection: it scans all
            coll.objects.unlink(obj)
    for k in sorted(layer_colls):  # layer collections in depth order
        top.children.unlink(layer_colls[k])
        top.children.link(layer_colls[k])
    layers = len(layer_colls)
    form = "topology" if source != path else ("opacity" if _reads_opacity(materials) else "topology")
    summary = {"path": path, "source": source, "form": form, "holes_variant": variant, "layers": layers,
               "tiles": tiles, "animated_tiles": animated, "objects": len(new), "collection": top.name,
               "frame_range": [scene.frame_start, scene.frame_end], "fps": scene.render.fps / scene.render.fps_base}
    if form == "opacity":
        for mat in materials:
            if hasattr(mat, "surface_render_method"):
                mat.surface_render_method = "DITHERED"
        if set_bounces:
            bounces = transparent_bounces(layers)
            if scene.cycles.transparent_max_bounces < bounces:
                scene.cycles.transparent_max_bounces = bounces
            summary["transparent_max_bounces"] = scene.cycles.transparent_max_bounces
        if set_viewport:
            views = _set_viewports("MATERIAL")
            summary["viewports_set"] = views
            if not views:
                summary["note"] = "no 3D view open: use Material Preview or Rendered shading to see the holes"
    if lean:
        summary["lean"] = make_lean(paths, form)
    scene["usdlayer"] = {k: v for k, v in summary.items() if v is not None}
    return summary


def make_lean(objects, form: str) -> dict:
    """Lighter tiles for a large bake, from (object, prim path) pairs: animated tiles' cache
    modifiers read only what changes (points and normals, attributes; faces and UVs only for
    topology holes), and tiles that never change share one mesh per tile position, their
    layer's material linked to the object."""
    shared, freed, trimmed = {}, [], 0
    for obj, path in objects:
        m = _TILE.match(path)
        if not m:
            continue
        cache = [mod for mod in obj.modifiers if mod.type == "MESH_SEQUENCE_CACHE"]
        if cache:
            for mod in cache:
                mod.read_data = {"VERT", "ATTRIBUTES"} | ({"POLY", "UV"} if form == "topology" else set())
            trimmed += 1
            continue
        mesh = shared.setdefault(m.group(2), obj.data)
        if mesh is not obj.data:
            old, slot = obj.data, obj.material_slots[0] if obj.material_slots else None
            mat = slot.material if slot else None
            obj.data = mesh
            if mat is not None:
                obj.material_slots[0].link = "OBJECT"
                obj.material_slots[0].material = mat
            freed.append(old)
    bpy.data.batch_remove(freed)  # one pass over the file's users, not one per mesh
    return {"trimmed_modifiers": trimmed, "shared_meshes": len(shared), "meshes_freed": len(freed)}


def _reads_opacity(materials) -> bool:
    """Whether any layer material feeds the displayOpacity attribute into its alpha."""
    for mat in materials:
        for node in mat.node_tree.nodes if mat.node_tree else ():
            if node.type == "ATTRIBUTE" and node.attribute_name == "displayOpacity":
                return True
    return False


# -- the add-on -------------------------------------------------------------------

_CLASSES: list = []


def _build_classes() -> list:
    from bpy.props import EnumProperty, StringProperty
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
            ("opacity", "Opacity", "As baked: carved faces have displayOpacity 0")])

        def execute(self, context):
            s = import_bake(self.filepath, holes=self.holes)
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
    ap.add_argument("--lean", action="store_true", help="lighter tiles for large bakes (see make_lean)")
    ap.add_argument("--save", metavar="BLEND", help="save the scene as this .blend")
    args = ap.parse_args(argv)
    if args.path:
        print(Path(__file__).resolve())
        return 0
    if bpy is None:
        ap.error("run inside Blender: blender --background --python " + str(Path(__file__).resolve()) + " -- BAKE")
    if not args.bake:
        ap.error("give the bake to import")
    print("usdlayer:", import_bake(args.bake, holes=args.holes, lean=args.lean))
    if args.save:
        bpy.ops.wm.save_as_mainfile(filepath=str(Path(args.save).resolve()))
    return 0


if __name__ == "__main__":
    _argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else ([] if bpy else sys.argv[1:])
    sys.exit(_main(_argv))
