"""The layer stack's layout in a new output layer: everything but the samples.

:meth:`LayerStack.begin` creates the partial file and authors the contract's
fixed part (see docs/output.md): stage metadata, ``/LayeredGround`` with
every parameter used, the ``Rest`` class holding each tile's rest state once
(each tile in its own frame: :mod:`.rest_tiles`), and one Xform per layer that inherits it, offset down by its own translate,
with its colour and material. :class:`.writer.Writer` adds the samples.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, Vt

from ..core import fixed
from ..core.grid import Grid
from ..core.state import NORMALS, OPACITY, POINTS, REFINED, GroundState
from ..errors import WriteError, tf_reason
from ..params import Params
from ..shot.scene import Scene
from ..usd import contract as C
from ..usd import tokens
from ..version import __version__
from ..core import cover
from .cover import define_cover
from .earlier_bake import override_earlier_bake
from .partial import partial_path
from .refined import written
from .rest_tiles import RestTiles

_BASE_COLOR = np.array([0.58, 0.45, 0.33])  # mud brown: the top layer's display colour
_DEEPEST_SHADE = 0.35  # the bottom layer is this fraction as bright as the top


class _Times(dict):
    """A tile's last sample time by (layer, row, col); -inf for a tile never sampled."""

    def __missing__(self, key) -> float:
        return -np.inf


def layer_color(k: int, layers: int) -> Gf.Vec3f:
    f = 1.0 if layers == 1 else 1.0 - (1.0 - _DEEPEST_SHADE) * k / (layers - 1)
    return Gf.Vec3f(*(_BASE_COLOR * f).tolist())


class LayerStack:
    """The output layer of a bake and its fixed layout (no samples)."""

    def __init__(self, out: str, scene: Scene, grid: Grid, state: GroundState, params: Params,
                 frames: list[float], surface=None, uvs: bool | None = None, reached: np.ndarray | None = None):
        self.out = Path(out)
        self.partial = partial_path(self.out)
        self.scene = scene
        self.grid = grid
        self.state = state
        self.params = params
        self.frames = frames
        #: how carved faces are written (contract.HOLE_FORMS)
        self.holes = params.holes
        self.crate = self.out.suffix.lower() in (".usdc", ".usd")
        self._R = scene.from_ground[:3, :3]  # ground -> stage rotation
        self.stage: Usd.Stage | None = None
        self.layer: Sdf.Layer | None = None
        self._attrs: dict[tuple[int, int, int], dict[str, Sdf.Path]] = {}
        #: per kind, the time of each tile's last sample, -inf before its first, by (layer, row,
        #: col): only the tiles that change are held (16 MB as arrays over a 4096 x 4096 x 32 ground)
        self._last = {kind: _Times() for kind in (OPACITY, NORMALS, POINTS, REFINED)}
        #: the rest tiles: tile frames, rest values, shared arrays (contract v4)
        #: (``surface``: the rest surface of the tiles outside the state's window, a .rest.RestSurface)
        #: (``uvs``: whether the layout holds UVs; a region file's leaves them to the merge)
        self.rest = RestTiles(grid, state, self._R, params.uvs if uvs is None else uvs, surface)
        #: (tiles_v, tiles_u) bool — the tiles some collider reaches (:func:`..baking.plan.reached_tiles`);
        #: every other lies under the rest cover (contract v7). None: every tile is reached.
        self.reached = None if reached is None or reached.all() else reached
        #: the cover's form (core.cover.FORMS): coarse on a flat rest surface
        self.cover_form = None if self.reached is None else ("coarse" if self.rest.flat() else "full")
        self._layer_specs: list[Sdf.PrimSpec] = []
        self.samples_written = 0
        #: of them, the lower layers' points samples (outline 'contour', contract v9), rest and held keys too
        self.lower_points_samples = 0
        self.unsaved_bytes = 0  #: sample bytes authored since the last save
        #: more ``layeredGround`` customData of the ground prim (a region file's record)
        self.extra_metadata: dict = {}
        #: the bake uses art direction (:attr:`..shot.read.BakeInput.art_directed`): stamped v8
        self.art = False

    def begin(self) -> None:
        """Create the partial file and author everything but the samples."""
        try:
            if os.path.lexists(self.partial):
                self.partial.unlink()  # a symbolic link is removed, never followed
            layer = Sdf.Layer.CreateNew(str(self.partial))
        except OSError as exc:
            raise WriteError(f"cannot create @{self.partial}@: {exc.strerror or exc}") from None
        except Tf.ErrorException as exc:
            raise WriteError(f"cannot create @{self.partial}@: {tf_reason(exc)}") from None
        if layer is None:
            raise WriteError(f"cannot create @{self.partial}@")
        # The stage authors the layout before the layer sublayers the input, so
        # nothing of the input composes under the edits (an earlier bake in it
        # would): the specs are the same either way.
        stage = Usd.Stage.Open(layer)
        self.stage = stage
        src = self.scene.stage
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if self.scene.up_axis == "Z" else UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, self.scene.meters_per_unit)
        stage.SetTimeCodesPerSecond(src.GetTimeCodesPerSecond())
        stage.SetFramesPerSecond(src.GetFramesPerSecond())
        start, end = (src.GetStartTimeCode(), src.GetEndTimeCode()) if src.HasAuthoredTimeCodeRange() \
            else (self.frames[0], self.frames[-1])
        stage.SetStartTimeCode(start)
        stage.SetEndTimeCode(end)

        ground = UsdGeom.Xform.Define(stage, C.GROUND_PATH)
        stage.SetDefaultPrim(ground.GetPrim())
        self._author_params(ground.GetPrim())
        UsdGeom.Scope.Define(stage, C.LOOKS_PATH)
        # The input's own ground mesh coincides with the top layer: hidden, and
        # a guide, which Hydra, Houdini and Blender's importer leave out by
        # default. Not deactivated: a bake over this one still finds it.
        _warn_of_an_instanced_ground(self.scene)
        over = UsdGeom.Imageable(stage.OverridePrim(self.scene.ground.path))
        over.CreateVisibilityAttr().Set(UsdGeom.Tokens.invisible)
        over.CreatePurposeAttr().Set(UsdGeom.Tokens.guide)
        self.layer = layer
        g = self.grid
        # The layers first, while the class they inherit is still empty: each
        # edit through the stage recomposes its prim, and that stays cheap.
        for k in range(min(2, g.layers)):
            self._define_layer(stage, k)
        # From here on only Sdf edits: tiles get specs of their own in a layer
        # only once they change, and a live stage would recompose each.
        self.stage = stage = None
        ground_spec = layer.GetPrimAtPath(C.GROUND_PATH)
        with Sdf.ChangeBlock():
            for k in range(2, g.layers):
                self._copy_layer(1, k)
            Sdf.PrimSpec(ground_spec, C.REST_NAME, Sdf.SpecifierClass, "Xform")
            self.rest.define(layer, self.reached)
            if self.reached is not None:
                define_cover(layer, self.rest, self.reached, self.cover_form)
            if self.holes == "both":
                self._define_hole_variants(ground_spec)
        self._layer_specs = [layer.GetPrimAtPath(C.layer_path(k)) for k in range(g.layers)]
        rel = os.path.relpath(os.path.abspath(self.scene.path), os.path.abspath(self.out.parent))
        layer.subLayerPaths.append(Path(rel).as_posix())
        earlier = self.scene.stage.GetPrimAtPath(C.GROUND_PATH)
        if earlier:
            override_earlier_bake(layer, earlier, self.grid, self.holes)

    def _define_hole_variants(self, ground_spec: Sdf.PrimSpec) -> None:
        """Holes "both": the variant set ``holes`` on /LayeredGround, one variant
        per form with an over of every layer, its first variant selected."""
        vset = Sdf.VariantSetSpec(ground_spec, C.HOLES_VARIANT_SET)
        for form in C.HOLES_VARIANTS:
            variant = Sdf.VariantSpec(vset, form)
            for k in range(self.grid.layers):
                Sdf.PrimSpec(variant.primSpec, C.layer_name(k), Sdf.SpecifierOver)
        ground_spec.variantSetNameList.prependedItems.append(C.HOLES_VARIANT_SET)
        ground_spec.variantSelections[C.HOLES_VARIANT_SET] = C.HOLES_VARIANTS[0]

    def _define_layer(self, stage: Usd.Stage, k: int) -> None:
        """Layer k: an Xform that inherits the rest tiles (specializes them, for
        holes "both", so that the variants' opinions are the stronger), k
        spacings down, with its material."""
        prim = UsdGeom.Xform.Define(stage, C.layer_path(k)).GetPrim()
        if self.holes == "both":
            prim.GetSpecializes().AddSpecialize(Sdf.Path(C.REST_PATH))
        else:
            prim.GetInherits().AddInherit(Sdf.Path(C.REST_PATH))
        if k:
            down = fixed.matvec(self._R, [0.0, 0.0, -k * self.grid.spacing])
            UsdGeom.Xformable(prim).AddTranslateOp().Set(Gf.Vec3d(*down.tolist()))
        color = layer_color(k, self.grid.layers)
        UsdGeom.PrimvarsAPI(prim).CreatePrimvar(
            "displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([color]))
        UsdShade.MaterialBindingAPI.Apply(prim).Bind(self._material(stage, k, color))

    def _author_params(self, prim: Usd.Prim) -> None:
        # Every value used, authored explicitly with the schema's types: readers
        # without the plugin see no fallbacks. ApplyAPI when the plugin is loaded.
        from ..usd.parameters import author_ground_params

        values, version = written(self.params.values())
        author_ground_params(prim, values)  # resolved: no auto value is left
        if self.reached is not None:  # a rest cover: the sparse layout
            version = C.SPARSE_VERSION
            prim.SetCustomDataByKey(C.metadata_key(C.COVER), {"form": self.cover_form, "block": cover.BLOCK})
        if self.art:
            version = C.ART_VERSION
        if self.params.outline == "contour":  # lower layers' points may be time-sampled
            version = C.OUTLINE_VERSION
        prim.SetCustomDataByKey(C.metadata_key(C.TOOL_VERSION), __version__)
        prim.SetCustomDataByKey(C.metadata_key(C.CONTRACT_VERSION_KEY), version)
        prim.SetCustomDataByKey(C.metadata_key(C.FRAME_RANGE),
                                Gf.Vec2d(self.frames[0], self.frames[-1]))
        prim.SetCustomDataByKey(C.metadata_key(C.GRID), C.grid_metadata(self.grid))
        prim.SetCustomDataByKey(C.metadata_key(C.GROUND_PRIM), self.scene.ground.path)
        for key, value in self.extra_metadata.items():
            prim.SetCustomDataByKey(C.metadata_key(key), value)

    def _copy_layer(self, src: int, k: int) -> None:
        """Layer k as a copy of layer ``src`` (k > src > 0): the same specs as
        :meth:`_define_layer` writes, at the Sdf level, which is much faster."""
        layer = self.layer
        color = layer_color(k, self.grid.layers)
        mat_src, mat = C.material_path(src), C.material_path(k)
        Sdf.CopySpec(layer, mat_src, layer, mat)  # connections inside it are remapped
        layer.GetAttributeAtPath(f"{mat}/PreviewSurface.inputs:diffuseColor").default = color
        path = C.layer_path(k)
        Sdf.CopySpec(layer, C.layer_path(src), layer, path)
        down = fixed.matvec(self._R, [0.0, 0.0, -k * self.grid.spacing])
        layer.GetAttributeAtPath(f"{path}.xformOp:translate").default = Gf.Vec3d(*down.tolist())
        layer.GetAttributeAtPath(f"{path}.{tokens.COLOR}").default = Vt.Vec3fArray([color])
        binding = layer.GetRelationshipAtPath(f"{path}.material:binding")
        binding.targetPathList.ClearEdits()
        binding.targetPathList.explicitItems = [Sdf.Path(mat)]

    def _material(self, stage: Usd.Stage, k: int, color: Gf.Vec3f) -> UsdShade.Material:
        """Layer k's material: its display colour, and opacity read from displayOpacity."""
        base = C.material_path(k)
        mat = UsdShade.Material.Define(stage, base)
        surf = UsdShade.Shader.Define(stage, f"{base}/PreviewSurface")
        surf.CreateIdAttr("UsdPreviewSurface")
        surf.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.9)
        # The colour is a constant of the material: DCCs that do not inherit
        # primvars (Blender) still tell the layers apart.
        surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(color)
        # Holes stay holes under a bound material: opacity reads displayOpacity.
        surf.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(0.5)
        op = UsdShade.Shader.Define(stage, f"{base}/OpacityReader")
        op.CreateIdAttr("UsdPrimvarReader_float")
        op.CreateInput("varname", Sdf.ValueTypeNames.String).Set("displayOpacity")
        op.CreateInput("fallback", Sdf.ValueTypeNames.Float).Set(1.0)
        surf.CreateInput("opacity", Sdf.ValueTypeNames.Float).ConnectToSource(
            op.ConnectableAPI(), "result")
        mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
        return mat


def _warn_of_an_instanced_ground(scene: Scene) -> None:
    """A ground inside an instance (an instance proxy) cannot be hidden: USD ignores the
    overrides the bake writes there, so it renders under the new top layer. Say so."""
    prim = scene.stage.GetPrimAtPath(scene.ground.path)
    if not prim or not prim.IsInstanceProxy():
        return
    root = prim.GetParent()
    while root and not root.IsInstance():
        root = root.GetParent()
    warnings.warn(f"ground <{scene.ground.path}> lies inside the instance <{root.GetPath()}>, where USD "
                  f"ignores the bake's overrides that hide it: it renders under the new top layer; make "
                  f"<{root.GetPath()}> not instanceable (instanceable = false) in a layer of your own "
                  f"over the shot, or hide the ground there", stacklevel=3)
