"""Writing the layer stack: the USD output contract v1 (see README).

The output layer sublayers the input by a relative path and holds, under
``/LayeredGround``, one Xform per layer with one ``UsdGeom.Mesh`` per tile.
Per frame only the tiles the state reports dirty get samples; a float
attribute that changes after a gap also gets a *held key* at ``t - 1``, a copy
of its old value, so linear interpolation never blends across the gap.

The bake writes to a partial file beside OUT and moves it into place when it
is complete, so a failed bake never leaves a half-written OUT.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

from .. import CONTRACT_VERSION, __version__
from ..core.grid import Grid
from ..core.state import NORMALS, OPACITY, POINTS, GroundState
from ..params import SPECS, Params
from . import tokens
from .scene import Scene

_BASE_COLOR = np.array([0.58, 0.45, 0.33])  # mud brown: the top layer's display colour
_DEEPEST_SHADE = 0.35  # the bottom layer is this fraction as bright as the top


def partial_path(out: str | os.PathLike) -> Path:
    """The file a bake writes before moving it to OUT (same folder, same format)."""
    out = Path(out)
    return out.with_name(f"{out.stem}.partial{out.suffix}")


def layer_color(k: int, layers: int) -> Gf.Vec3f:
    f = 1.0 if layers == 1 else 1.0 - (1.0 - _DEEPEST_SHADE) * k / (layers - 1)
    return Gf.Vec3f(*(_BASE_COLOR * f).tolist())


class Writer:
    """Authors the layered ground into a new layer, frame by frame."""

    def __init__(self, out: str, scene: Scene, grid: Grid, state: GroundState, params: Params,
                 frames: list[float]):
        self.out = Path(out)
        self.partial = partial_path(self.out)
        self.scene = scene
        self.grid = grid
        self.state = state
        self.params = params
        self.frames = frames
        self.crate = self.out.suffix.lower() in (".usdc", ".usd")
        self._R = scene.from_ground[:3, :3]  # ground -> stage rotation
        self.stage: Usd.Stage | None = None
        self._attrs: dict[tuple[int, int, int], dict[str, Sdf.Path]] = {}
        shape = (grid.layers, grid.tiles_v, grid.tiles_u)
        self._last = {OPACITY: np.full(shape, -np.inf), NORMALS: np.full(shape, -np.inf),
                      POINTS: np.full(shape, -np.inf)}
        self._topology: dict[tuple[int, int], tuple[Vt.IntArray, Vt.IntArray]] = {}
        self._templates: dict[tuple[int, int, int], tuple[Sdf.Layer, str]] = {}
        self._columns: dict[tuple[int, int], dict] = {}
        self._identity = bool(np.array_equal(self._R, np.eye(3)))
        self._opaque: dict[int, tuple[Vt.FloatArray, Vt.IntArray]] = {}
        self._rest_normals: dict[tuple[int, int], Vt.Vec3fArray] = {}
        self.samples_written = 0

    # ------------------------------------------------------------------
    def begin(self) -> None:
        if self.partial.exists():
            self.partial.unlink()
        layer = Sdf.Layer.CreateNew(str(self.partial))
        if layer is None:
            raise OSError(f"cannot create @{self.partial}@")
        rel = os.path.relpath(os.path.abspath(self.scene.path), os.path.abspath(self.out.parent))
        layer.subLayerPaths.append(Path(rel).as_posix())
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

        ground = UsdGeom.Xform.Define(stage, tokens.GROUND_PATH)
        stage.SetDefaultPrim(ground.GetPrim())
        self._author_params(ground.GetPrim())
        material = self._material(stage)
        UsdShade.MaterialBindingAPI.Apply(ground.GetPrim()).Bind(material)
        # The input's own ground mesh coincides with the top layer: hide it.
        over = stage.OverridePrim(self.scene.ground.path)
        UsdGeom.Imageable(over).CreateVisibilityAttr().Set(UsdGeom.Tokens.invisible)
        self.layer = layer
        ground_spec = layer.GetPrimAtPath(tokens.GROUND_PATH)
        with Sdf.ChangeBlock():
            for k in range(self.grid.layers):
                spec = Sdf.PrimSpec(ground_spec, tokens.LAYER_NAME.format(k), Sdf.SpecifierDef, "Xform")
                for r in range(self.grid.tiles_v):
                    for c in range(self.grid.tiles_u):
                        self._define_tile(spec, k, r, c)

    def _author_params(self, prim: Usd.Prim) -> None:
        # Every value used, authored explicitly with the schema's types: readers
        # without the plugin see no fallbacks. ApplyAPI when the plugin is loaded.
        from .parameters import author_ground_params
        from .scene import rect_from_ground

        values = self.params.values()
        for name, used in (("cell", self.grid.cell), ("spacing", self.grid.spacing)):
            if not isinstance(values[name], float):  # Params not resolved by a Baker
                values[name] = used
        if values["rectangle"] is None:
            g = self.grid
            values["rectangle"] = rect_from_ground(self.scene, (g.x0, g.y0, g.x0 + g.nu * g.du,
                                                                g.y0 + g.nv * g.dv))
        author_ground_params(prim, values)
        prim.SetCustomDataByKey(f"{tokens.CUSTOM_DATA_KEY}:toolVersion", __version__)
        prim.SetCustomDataByKey(f"{tokens.CUSTOM_DATA_KEY}:contractVersion", CONTRACT_VERSION)
        prim.SetCustomDataByKey(f"{tokens.CUSTOM_DATA_KEY}:frameRange",
                                Gf.Vec2d(self.frames[0], self.frames[-1]))
        prim.SetCustomDataByKey(f"{tokens.CUSTOM_DATA_KEY}:grid", {
            "nu": self.grid.nu, "nv": self.grid.nv, "du": self.grid.du, "dv": self.grid.dv,
            "x0": self.grid.x0, "y0": self.grid.y0, "tile": self.grid.tile})
        prim.SetCustomDataByKey(f"{tokens.CUSTOM_DATA_KEY}:groundPrim", self.scene.ground.path)

    def _material(self, stage: Usd.Stage) -> UsdShade.Material:
        base = f"{tokens.GROUND_PATH}/{tokens.LOOKS}/{tokens.MATERIAL}"
        UsdGeom.Scope.Define(stage, f"{tokens.GROUND_PATH}/{tokens.LOOKS}")
        mat = UsdShade.Material.Define(stage, base)
        surf = UsdShade.Shader.Define(stage, f"{base}/PreviewSurface")
        surf.CreateIdAttr("UsdPreviewSurface")
        surf.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.9)
        # Holes stay holes under a bound material: opacity reads displayOpacity.
        surf.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(0.5)
        op = UsdShade.Shader.Define(stage, f"{base}/OpacityReader")
        op.CreateIdAttr("UsdPrimvarReader_float")
        op.CreateInput("varname", Sdf.ValueTypeNames.String).Set("displayOpacity")
        op.CreateInput("fallback", Sdf.ValueTypeNames.Float).Set(1.0)
        surf.CreateInput("opacity", Sdf.ValueTypeNames.Float).ConnectToSource(
            op.ConnectableAPI(), "result")
        col = UsdShade.Shader.Define(stage, f"{base}/ColorReader")
        col.CreateIdAttr("UsdPrimvarReader_float3")
        col.CreateInput("varname", Sdf.ValueTypeNames.String).Set("displayColor")
        col.CreateInput("fallback", Sdf.ValueTypeNames.Float3).Set(Gf.Vec3f(*_BASE_COLOR.tolist()))
        surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
            col.ConnectableAPI(), "result")
        mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
        return mat

    def tile_path(self, k: int, r: int, c: int) -> str:
        return f"{tokens.GROUND_PATH}/{tokens.LAYER_NAME.format(k)}/{tokens.TILE_NAME.format(r, c)}"

    def _topo(self, fh: int, fw: int) -> tuple[Vt.IntArray, Vt.IntArray]:
        got = self._topology.get((fh, fw))
        if got is None:
            j, i = np.meshgrid(np.arange(fh), np.arange(fw), indexing="ij")
            v00 = (j * (fw + 1) + i).ravel()
            # Counter-clockwise seen from above: the normal faces up.
            idx = np.stack([v00, v00 + 1, v00 + fw + 2, v00 + fw + 1], axis=1).astype(np.int32)
            got = (Vt.IntArray.FromNumpy(np.full(fh * fw, 4, np.int32)), Vt.IntArray.FromNumpy(idx.ravel()))
            self._topology[(fh, fw)] = got
        return got

    def _template(self, k: int, fh: int, fw: int) -> tuple[Sdf.Layer, str]:
        """A tile mesh with everything tiles of this layer and size share, to copy."""
        key = (k, fh, fw)
        got = self._templates.get(key)
        if got is not None:
            return got
        layer = Sdf.Layer.CreateAnonymous()
        spec = Sdf.PrimSpec(layer, "Tile", Sdf.SpecifierDef, "Mesh")
        T = Sdf.ValueTypeNames
        uniform = Sdf.VariabilityUniform

        def attr(name, typ, value=None, *, interpolation=None, variability=Sdf.VariabilityVarying):
            a = Sdf.AttributeSpec(spec, name, typ, variability)
            if interpolation:
                a.SetInfo("interpolation", interpolation)
            if value is not None:
                a.default = value

        attr("subdivisionScheme", T.Token, UsdGeom.Tokens.none, variability=uniform)
        attr("doubleSided", T.Bool, True, variability=uniform)  # tunnel walls are seen from below
        counts, idx = self._topo(fh, fw)
        attr("faceVertexCounts", T.IntArray, counts)
        attr("faceVertexIndices", T.IntArray, idx)
        attr("primvars:st", T.TexCoord2fArray, interpolation=UsdGeom.Tokens.vertex)
        attr("primvars:displayColor", T.Color3fArray, Vt.Vec3fArray([layer_color(k, self.grid.layers)]),
             interpolation=UsdGeom.Tokens.constant)
        attr("primvars:displayOpacity", T.FloatArray, interpolation=UsdGeom.Tokens.uniform)
        attr("holeIndices", T.IntArray)
        attr("primvars:normals", T.Normal3fArray, interpolation=UsdGeom.Tokens.vertex)
        attr("points", T.Point3fArray)
        attr("extent", T.Float3Array)
        got = self._templates[key] = (layer, "/Tile")
        return got

    def _column(self, r: int, c: int) -> dict:
        """What every layer's tile (r, c) shares: its xy grid and its UVs."""
        got = self._columns.get((r, c))
        if got is None:
            g = self.grid
            j0, j1, i0, i1 = g.tile_faces(r, c)
            gx, gy = np.meshgrid(g.vertex_x[i0:i1 + 1], g.vertex_y[j0:j1 + 1])
            st = np.stack([((gx - g.x0) / (g.du * g.nu)).ravel(), ((gy - g.y0) / (g.dv * g.nv)).ravel()], 1)
            got = self._columns[(r, c)] = {
                "xy": np.stack([gx.ravel(), gy.ravel()], axis=1),
                "st": Vt.Vec2fArray.FromNumpy(st.astype(np.float32)),
            }
        return got

    def _define_tile(self, layer_spec: Sdf.PrimSpec, k: int, r: int, c: int) -> None:
        g = self.grid
        j0, j1, i0, i1 = g.tile_faces(r, c)
        path = self.tile_path(k, r, c)
        Sdf.CopySpec(*self._template(k, j1 - j0, i1 - i0), self.layer, path)
        paths = {name: Sdf.Path(f"{path}.{prop}") for name, prop in (
            (OPACITY, tokens.OPACITY), ("holes", tokens.HOLES), (NORMALS, tokens.NORMALS),
            (POINTS, tokens.POINTS), ("extent", tokens.EXTENT), ("st", tokens.ST))}
        self.layer.GetAttributeAtPath(paths["st"]).default = self._column(r, c)["st"]
        if k != 0:
            pts = self._points(k, r, c)
            self.layer.GetAttributeAtPath(paths[POINTS]).default = Vt.Vec3fArray.FromNumpy(pts)
            self.layer.GetAttributeAtPath(paths["extent"]).default = Vt.Vec3fArray.FromNumpy(
                np.stack([pts.min(0), pts.max(0)]))
        self._attrs[(k, r, c)] = paths

    # ------------------------------------------------------------------
    def _points(self, k: int, r: int, c: int) -> np.ndarray:
        """(N, 3) float32 stage-frame points of one tile of layer k."""
        g = self.grid
        j0, j1, i0, i1 = g.tile_faces(r, c)
        if k == 0:
            h = self.state.top_heights_tile(r, c)
        else:
            h = self.state.rest[j0:j1 + 1, i0:i1 + 1] - k * g.spacing
        p = np.empty((h.size, 3))
        p[:, :2] = self._column(r, c)["xy"]
        p[:, 2] = h.ravel()
        if self._identity:
            return p.astype(np.float32)
        return (p @ self._R.T).astype(np.float32)

    def _set(self, path: Sdf.Path, value, t: float) -> None:
        self.layer.SetTimeSample(path, t, value)
        self.samples_written += 1

    def _hold(self, path: Sdf.Path, kind: str, key: tuple[int, int, int], t: float) -> None:
        last = self._last[kind][key]
        if last < t - 1:
            self._set(path, self.layer.QueryTimeSample(path, last), t - 1)

    def write_frame(self, t: float, dirty: dict[tuple[int, int, int], set[str]], *, first: bool) -> None:
        """Author samples at time t: every tile on the first frame, then dirty tiles only."""
        if first:
            g = self.grid
            dirty = {(k, r, c): {OPACITY, NORMALS, POINTS} for k in range(g.layers)
                     for r in range(g.tiles_v) for c in range(g.tiles_u)}
        with Sdf.ChangeBlock():
            for key, what in sorted(dirty.items()):
                k, r, c = key
                attrs = self._attrs[key]
                if OPACITY in what:
                    j0, j1, i0, i1 = self.grid.tile_faces(r, c)
                    op = self.state.opacity[k, j0:j1, i0:i1].ravel()
                    if not first:
                        self._hold(attrs[OPACITY], OPACITY, key, t)
                    if op.min() == 255:
                        # Untouched tiles share one array of ones and one empty hole
                        # list: RAM holds them once (crate stores them once too).
                        opacity, holes = self._shared_opaque(len(op))
                    else:
                        opacity = Vt.FloatArray.FromNumpy(op.astype(np.float32) / np.float32(255))
                        holes = Vt.IntArray.FromNumpy(np.flatnonzero(op == 0).astype(np.int32))
                    self._set(attrs[OPACITY], opacity, t)
                    self._set(attrs["holes"], holes, t)
                    self._last[OPACITY][key] = t
                if NORMALS in what:
                    if not first:
                        self._hold(attrs[NORMALS], NORMALS, key, t)
                    self._set(attrs[NORMALS], self._normals_value(k, r, c), t)
                    self._last[NORMALS][key] = t
                if POINTS in what and k == 0:
                    pts = self._points(0, r, c)
                    if not first:
                        self._hold(attrs[POINTS], POINTS, key, t)
                        self._hold(attrs["extent"], POINTS, key, t)
                    self._set(attrs[POINTS], Vt.Vec3fArray.FromNumpy(pts), t)
                    self._set(attrs["extent"], Vt.Vec3fArray.FromNumpy(np.stack([pts.min(0), pts.max(0)])), t)
                    self._last[POINTS][key] = t

    def _shared_opaque(self, faces: int) -> tuple[Vt.FloatArray, Vt.IntArray]:
        got = self._opaque.get(faces)
        if got is None:
            got = self._opaque[faces] = (Vt.FloatArray.FromNumpy(np.ones(faces, np.float32)), Vt.IntArray())
        return got

    def _normals_value(self, k: int, r: int, c: int) -> Vt.Vec3fArray:
        """A tile's normals in stage axes; rest normals are shared by every layer."""
        if self.state.has_normal_overrides(k, r, c):
            return Vt.Vec3fArray.FromNumpy(self._to_stage(self.state.normals_tile(k, r, c).reshape(-1, 3)))
        got = self._rest_normals.get((r, c))
        if got is None:
            n = self.state.normals_tile(k, r, c).reshape(-1, 3)
            got = self._rest_normals[(r, c)] = Vt.Vec3fArray.FromNumpy(self._to_stage(n))
        return got

    def _to_stage(self, n: np.ndarray) -> np.ndarray:
        if self._identity:
            return np.ascontiguousarray(n, dtype=np.float32)
        return (n @ self._R.T.astype(np.float32)).astype(np.float32)

    def checkpoint(self) -> None:
        """Save what is authored so far. Crate saves append, so RAM stays bounded."""
        if self.crate:
            self.stage.GetRootLayer().Save()

    def finish(self) -> None:
        self.stage.GetRootLayer().Save()
        os.replace(self.partial, self.out)

    def abort(self) -> None:
        try:
            self.partial.unlink()
        except OSError:
            pass
