"""A bake of a shot that already holds a bake: the earlier one overridden in full."""

from __future__ import annotations

from pxr import Sdf, Usd

from ..core.grid import Grid
from ..usd import contract as C
from ..usd import tokens


def override_earlier_bake(layer: Sdf.Layer, earlier: Usd.Prim, grid: Grid, holes: str = "opacity") -> None:
    """Make an earlier bake that the input composes at ``/LayeredGround`` show
    nothing through this bake's layer.

    Its local opinions would otherwise beat the rest class a tile inherits:
    every attribute it authored on a tile of this grid gets a default here,
    the rest value, which this layer's own samples override where the tile
    changes; every other attribute it authored that this layer does not is
    blocked; every prim of it that this layout lacks is deactivated. For holes
    "both", the hole attributes get their rest defaults in each variant instead
    (a local opinion would hide this bake's own variants; the earlier bake is
    of holes "both" too, :func:`..shot.read.read_input` checks).
    """
    hole_names = {n for names in C.FORM_ATTRS.values() for n in names} | {tokens.OPACITY}
    with Sdf.ChangeBlock():
        for prim in Usd.PrimRange(earlier):
            path = prim.GetPath()
            if path == earlier.GetPath():
                continue
            spec = layer.GetPrimAtPath(path)
            rest = _rest_tile(layer, path, grid)
            if spec is None and rest is None:
                if not layer.GetPrimAtPath(path.GetParentPath()) or _inactive_above(layer, path):
                    continue  # under a prim this layer already deactivates
                Sdf.CreatePrimInLayer(layer, path).SetInfo("active", False)
                continue
            spec = spec or Sdf.CreatePrimInLayer(layer, path)
            in_variants = holes == "both" and rest is not None and C.parse_tile_name(path.name) is not None
            if in_variants:
                k = C.parse_layer_name(path.GetParentPath().name)
                r, c = C.parse_tile_name(path.name)
                for form in C.HOLES_VARIANTS:
                    vspec = Sdf.CreatePrimInLayer(layer, C.variant_tile_path(form, k, r, c))
                    for name in dict.fromkeys((*C.FORM_ATTRS[form], tokens.OPACITY)):  # (in order: not a set's)
                        if vspec.attributes.get(name) is None:
                            _rest_default(vspec, layer.GetAttributeAtPath(rest.AppendProperty(name)))
            for attr in prim.GetAuthoredAttributes():
                name = attr.GetName()
                if spec.attributes.get(name) is not None or in_variants and name in hole_names:
                    continue
                value = None if rest is None else layer.GetAttributeAtPath(rest.AppendProperty(name))
                if value is not None and value.default is not None:
                    _rest_default(spec, value)
                else:
                    a = Sdf.AttributeSpec(spec, name, attr.GetTypeName(), attr.GetVariability())
                    a.default = Sdf.ValueBlock()


def _rest_default(spec: Sdf.PrimSpec, rest: Sdf.AttributeSpec) -> None:
    """An attribute of ``spec`` with the rest class attribute's type, default and
    interpolation: an earlier bake's opinions on it (a constant displayOpacity
    of holes "topology") do not show through."""
    a = Sdf.AttributeSpec(spec, rest.name, rest.typeName, rest.variability)
    a.default = rest.default
    if rest.HasInfo("interpolation"):
        a.SetInfo("interpolation", rest.GetInfo("interpolation"))


def _rest_tile(layer: Sdf.Layer, path: Sdf.Path, grid: Grid) -> Sdf.Path | None:
    """The rest class prim a layer's prim at ``path`` inherits in this layout: a tile of
    this grid, or a cover block (v7), that this layer's rest class holds."""
    parent = path.GetParentPath()
    k = C.parse_layer_name(parent.name) if parent.GetParentPath() == Sdf.Path(C.GROUND_PATH) else None
    if k is None or k >= grid.layers:
        return None
    rc = C.parse_tile_name(path.name)
    if rc is None:
        if C.parse_cover_name(path.name) is None:
            return None
    elif not (rc[0] < grid.tiles_v and rc[1] < grid.tiles_u):
        return None
    rest = Sdf.Path(C.REST_PATH).AppendChild(path.name)
    return rest if layer.GetPrimAtPath(rest) is not None else None


def _inactive_above(layer: Sdf.Layer, path: Sdf.Path) -> bool:
    p = path.GetParentPath()
    while p != Sdf.Path.absoluteRootPath:
        spec = layer.GetPrimAtPath(p)
        if spec is not None and spec.HasInfo("active") and not spec.GetInfo("active"):
            return True
        p = p.GetParentPath()
    return False
