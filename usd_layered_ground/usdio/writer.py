"""Writing the layer stack: the USD output contract v2 (see README).

The output layer sublayers the input by a relative path. Under
``/LayeredGround``, the class ``Rest`` holds every tile's rest state once,
and one Xform per layer inherits it, offset down by its own translate. A tile
gets an ``over`` in its layer only when it first changes; per frame only the
tiles the state reports dirty get samples. An attribute's first sample after
the first frame comes with a *rest key* at ``t - 1``, and a float attribute
that changes again after a gap gets a *held key* at ``t - 1``, a copy of its
old value, so linear interpolation never blends across the gap.

The bake writes to a partial file beside OUT and moves it into place when it
is complete, so a failed bake never leaves a half-written OUT.

Checkpoints and resume. Every ``save_every`` frames, or sooner once ``save_mib``
MiB of samples are unsaved, the partial file is saved,
with a *resume record*: an ``over`` prim ``</LayeredGroundResume>`` (never
part of OUT: :meth:`Writer.finish` removes it) whose ``customData`` holds the
last complete frame, the input's fingerprint, the settings and the running
totals as JSON, and whose attributes hold what the contract's float32 samples
cannot give back exactly: each top-layer tile's float64 displacement and its
rim-locked vertices, written only for the tiles that changed since the last
checkpoint. Everything else is read back from the samples themselves
(:meth:`Writer.resume`). A crate save appends in place; if it fails (disk
full), the file is rolled back to its last checkpoint (:func:`_crate_snapshot`).
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, Vt

from .. import CONTRACT_VERSION, __version__
from ..core.grid import Grid, column_bounds
from ..core.state import NORMALS, OPACITY, POINTS, GroundState
from ..errors import ResumeError, WriteError
from ..params import Params
from . import tokens
from .scene import Scene, tf_reason

_BASE_COLOR = np.array([0.58, 0.45, 0.33])  # mud brown: the top layer's display colour
_DEEPEST_SHADE = 0.35  # the bottom layer is this fraction as bright as the top


#: The over prim of a partial file that holds its resume record.
RESUME_NAME = "LayeredGroundResume"
RESUME_PATH = "/" + RESUME_NAME
#: Version of the resume record; a partial with another version is not resumed.
RESUME_FORMAT = 2
#: A crate save rewrites the file's structural sections in place. Up to this
#: many bytes of them are kept in RAM during a save, to roll a failed save back.
ROLLBACK_MAX_BYTES = 256 * 2**20
_CRATE_MAGIC = b"PXR-USDC"
_CRATE_BOOTSTRAP = 88  # ident[8], version[8], tocOffset int64, reserved int64[8]


#: displayOpacity of each stored uint8 opacity: value / 255, in float32.
_OPACITY_LUT = np.arange(256, dtype=np.float32) / np.float32(255)

#: Bytes per element of the arrays the writer authors, for the save budget.
_ITEM_BYTES = {Vt.FloatArray: 4, Vt.IntArray: 4, Vt.Vec3fArray: 12, Vt.Vec2fArray: 8}


def partial_path(out: str | os.PathLike) -> Path:
    """The file a bake writes before moving it to OUT (same folder, same format)."""
    out = Path(out)
    return out.with_name(f"{out.stem}.partial{out.suffix}")


def lock_path(out: str | os.PathLike) -> Path:
    """The lock file of a bake to OUT: OUT's name + ``.lock``, beside it."""
    out = Path(out)
    return out.with_name(out.name + ".lock")


def read_record(path: str | os.PathLike) -> dict | None:
    """The resume record saved in a partial file, or None when it holds none
    (no checkpoint was saved yet, or it is a finished bake).

    The file is read fresh from disk, whatever this process holds in memory.
    Raises ResumeError when it cannot be read as USD at all.
    """
    path = os.fspath(path)
    try:
        layer = Sdf.Layer.OpenAsAnonymous(path)
    except Tf.ErrorException as exc:
        raise ResumeError(f"the partial bake @{path}@ is damaged: {tf_reason(exc)}") from None
    if layer is None:
        raise ResumeError(f"the partial bake @{path}@ is damaged: USD cannot read it")
    spec = layer.GetPrimAtPath(RESUME_PATH)
    if not spec:
        return None
    text = dict(spec.customData).get(tokens.NAMESPACE, {}).get("resume")
    try:
        record = json.loads(text)
    except (TypeError, ValueError):
        raise ResumeError(f"the partial bake @{path}@ has a damaged resume record") from None
    record["sublayers"] = list(layer.subLayerPaths)
    return record


@dataclass
class TileState:
    """One tile as the partial file holds it at its last complete frame.

    opacity : (fh, fw) uint8 — 255 opaque, 0 carved; None: never sampled (at rest)
    normals : (fh + 1, fw + 1, 3) float32 — ground-frame unit normals; None: at rest
    points : (fh + 1, fw + 1, 3) float32 — stage-frame points (top layer only); None: at rest
    """

    layer: int
    row: int
    col: int
    opacity: np.ndarray | None
    normals: np.ndarray | None
    points: np.ndarray | None


def _crate_snapshot(path: Path) -> tuple[bytes, int, int, bytes] | None:
    """What a crate save may overwrite: the bootstrap header and everything
    from the first structural section to the end of the file.

    Saving a crate file that is already on disk appends: it writes the new
    data over its old structural sections and rewrites the header. Those
    bytes, put back, restore the file as it was. None when the file is not a
    crate file this code understands, or its tail is too large to hold.
    """
    try:
        with open(path, "rb") as f:
            head = f.read(_CRATE_BOOTSTRAP)
            if len(head) < _CRATE_BOOTSTRAP or head[:8] != _CRATE_MAGIC:
                return None
            toc = struct.unpack_from("<q", head, 16)[0]
            size = os.fstat(f.fileno()).st_size
            if not _CRATE_BOOTSTRAP <= toc < size:
                return None
            f.seek(toc)
            count = struct.unpack("<Q", f.read(8))[0]
            if count > 64:
                return None
            sections = [struct.unpack("<16sqq", f.read(32)) for _ in range(count)]
            start = min((sec[1] for sec in sections), default=_CRATE_BOOTSTRAP)
            if not _CRATE_BOOTSTRAP <= start <= toc or size - start > ROLLBACK_MAX_BYTES:
                return None
            f.seek(start)
            return head, start, size, f.read(size - start)
    except (OSError, struct.error):
        return None


def _crate_restore(path: Path, snapshot: tuple[bytes, int, int, bytes]) -> bool:
    """Put a :func:`_crate_snapshot` back. Writes only inside the file's old
    extent, so it needs no free space. True when it succeeded."""
    head, start, size, tail = snapshot
    try:
        fd = os.open(path, os.O_WRONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError:
        return False
    try:
        os.ftruncate(fd, size)
        os.pwrite(fd, tail, start)
        os.pwrite(fd, head, 0)
        os.fsync(fd)
        return True
    except OSError:
        return False
    finally:
        os.close(fd)


class _SignalsHeld:
    """Defers SIGINT and SIGTERM while a file is being saved, so a stop request
    never lands between a save and its bookkeeping (main thread only)."""

    _SIGNALS = {signal.SIGINT, signal.SIGTERM}

    def __enter__(self):
        try:
            self._old = signal.pthread_sigmask(signal.SIG_BLOCK, self._SIGNALS)
        except (ValueError, OSError, AttributeError):
            self._old = None
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, self._old)
        return False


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
        self.layer: Sdf.Layer | None = None
        self._attrs: dict[tuple[int, int, int], dict[str, Sdf.Path]] = {}
        shape = (grid.layers, grid.tiles_v, grid.tiles_u)
        self._last = {OPACITY: np.full(shape, -np.inf), NORMALS: np.full(shape, -np.inf),
                      POINTS: np.full(shape, -np.inf)}
        self._topology: dict[tuple[int, int], tuple[Vt.IntArray, Vt.IntArray]] = {}
        self._templates: dict[tuple[int, int, int], tuple[Sdf.Layer, str]] = {}
        self._identity = bool(np.array_equal(self._R, np.eye(3)))
        self._opaque: dict[int, tuple[Vt.FloatArray, Vt.IntArray]] = {}
        self._rest_normals: dict[bytes, Vt.Vec3fArray] = {}  # by content
        self._layer_specs: list[Sdf.PrimSpec] = []
        self._uv: tuple[np.ndarray, np.ndarray] | None = None  # per-axis UVs of the grid's vertices
        self.samples_written = 0
        self.unsaved_bytes = 0  #: sample bytes authored since the last save

    # ------------------------------------------------------------------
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
        UsdGeom.Scope.Define(stage, f"{tokens.GROUND_PATH}/{tokens.LOOKS}")
        # The input's own ground mesh coincides with the top layer: hide it.
        over = stage.OverridePrim(self.scene.ground.path)
        UsdGeom.Imageable(over).CreateVisibilityAttr().Set(UsdGeom.Tokens.invisible)
        self.layer = layer
        g = self.grid
        # The layers first, while the class they inherit is still empty: each
        # edit through the stage recomposes its prim, and that stays cheap.
        for k in range(min(2, g.layers)):
            self._define_layer(stage, k)
        # From here on only Sdf edits: tiles get specs of their own in a layer
        # only once they change, and a live stage would recompose each.
        self.stage = stage = None
        ground_spec = layer.GetPrimAtPath(tokens.GROUND_PATH)
        with Sdf.ChangeBlock():
            for k in range(2, g.layers):
                self._copy_layer(1, k)
            rest = Sdf.PrimSpec(ground_spec, tokens.REST_NAME, Sdf.SpecifierClass, "Xform")
            for r in range(g.tiles_v):
                for c in range(g.tiles_u):
                    self._define_rest_tile(rest, r, c)
        self._layer_specs = [layer.GetPrimAtPath(self.layer_path(k)) for k in range(g.layers)]

    def _define_layer(self, stage: Usd.Stage, k: int) -> None:
        """Layer k: an Xform that inherits the rest tiles, k spacings down, with its material."""
        prim = UsdGeom.Xform.Define(stage, self.layer_path(k)).GetPrim()
        prim.GetInherits().AddInherit(Sdf.Path(tokens.REST_PATH))
        if k:
            down = self._R @ np.array([0.0, 0.0, -k * self.grid.spacing])
            UsdGeom.Xformable(prim).AddTranslateOp().Set(Gf.Vec3d(*down.tolist()))
        color = layer_color(k, self.grid.layers)
        UsdGeom.PrimvarsAPI(prim).CreatePrimvar(
            "displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([color]))
        UsdShade.MaterialBindingAPI.Apply(prim).Bind(self._material(stage, k, color))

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

    def _copy_layer(self, src: int, k: int) -> None:
        """Layer k as a copy of layer ``src`` (k > src > 0): the same specs as
        :meth:`_define_layer` writes, at the Sdf level, which is much faster."""
        layer = self.layer
        color = layer_color(k, self.grid.layers)
        looks = f"{tokens.GROUND_PATH}/{tokens.LOOKS}"
        mat_src, mat = f"{looks}/{tokens.LAYER_NAME.format(src)}", f"{looks}/{tokens.LAYER_NAME.format(k)}"
        Sdf.CopySpec(layer, mat_src, layer, mat)  # connections inside it are remapped
        layer.GetAttributeAtPath(f"{mat}/PreviewSurface.inputs:diffuseColor").default = color
        path = self.layer_path(k)
        Sdf.CopySpec(layer, self.layer_path(src), layer, path)
        down = self._R @ np.array([0.0, 0.0, -k * self.grid.spacing])
        layer.GetAttributeAtPath(f"{path}.xformOp:translate").default = Gf.Vec3d(*down.tolist())
        layer.GetAttributeAtPath(f"{path}.{tokens.COLOR}").default = Vt.Vec3fArray([color])
        binding = layer.GetRelationshipAtPath(f"{path}.material:binding")
        binding.targetPathList.ClearEdits()
        binding.targetPathList.explicitItems = [Sdf.Path(mat)]

    def _material(self, stage: Usd.Stage, k: int, color: Gf.Vec3f) -> UsdShade.Material:
        """Layer k's material: its display colour, and opacity read from displayOpacity."""
        base = f"{tokens.GROUND_PATH}/{tokens.LOOKS}/{tokens.LAYER_NAME.format(k)}"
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

    def layer_path(self, k: int) -> str:
        return f"{tokens.GROUND_PATH}/{tokens.LAYER_NAME.format(k)}"

    def rest_path(self, r: int, c: int) -> str:
        return f"{tokens.REST_PATH}/{tokens.TILE_NAME.format(r, c)}"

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

    def _template(self, fh: int, fw: int) -> tuple[Sdf.Layer, str]:
        """A rest tile mesh with everything tiles of this size share, to copy."""
        key = (fh, fw)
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
        opaque, no_holes = self._shared_opaque(fh * fw)
        attr("primvars:displayOpacity", T.FloatArray, opaque, interpolation=UsdGeom.Tokens.uniform)
        attr("holeIndices", T.IntArray, no_holes)
        attr("primvars:normals", T.Normal3fArray, interpolation=UsdGeom.Tokens.vertex)
        attr("points", T.Point3fArray)
        attr("extent", T.Float3Array)
        got = self._templates[key] = (layer, "/Tile")
        return got

    def _column(self, r: int, c: int) -> tuple[np.ndarray, np.ndarray]:
        """What every layer's tile (r, c) shares: (N, 2) xy and (N, 2) float32 UVs.

        Built from the grid's vertex coordinates and UVs per axis, so nothing
        grid-sized is kept beyond them.
        """
        g = self.grid
        j0, j1, i0, i1 = g.tile_faces(r, c)
        if self._uv is None:
            self._uv = (((g.vertex_x - g.x0) / (g.du * g.nu)).astype(np.float32),
                        ((g.vertex_y - g.y0) / (g.dv * g.nv)).astype(np.float32))
        h, w = j1 - j0 + 1, i1 - i0 + 1
        xy = np.empty((h, w, 2))
        xy[..., 0] = g.vertex_x[i0:i1 + 1][None, :]
        xy[..., 1] = g.vertex_y[j0:j1 + 1][:, None]
        st = np.empty((h, w, 2), dtype=np.float32)
        st[..., 0] = self._uv[0][i0:i1 + 1][None, :]
        st[..., 1] = self._uv[1][j0:j1 + 1][:, None]
        return xy.reshape(-1, 2), st.reshape(-1, 2)

    def _define_rest_tile(self, rest_spec: Sdf.PrimSpec, r: int, c: int) -> None:
        """Tile (r, c) of the rest class: the tile of every layer before it changes.

        Its points are the top layer's at rest; layer k sits k spacings below
        through its own translate, so one array serves every layer.
        """
        g = self.grid
        j0, j1, i0, i1 = g.tile_faces(r, c)
        path = self.rest_path(r, c)
        Sdf.CopySpec(*self._template(j1 - j0, i1 - i0), self.layer, path)
        layer = self.layer
        layer.GetAttributeAtPath(f"{path}.{tokens.ST}").default = Vt.Vec2fArray.FromNumpy(self._column(r, c)[1])
        pts = self._points(r, c, self.state.rest[j0:j1 + 1, i0:i1 + 1])
        layer.GetAttributeAtPath(f"{path}.{tokens.POINTS}").default = Vt.Vec3fArray.FromNumpy(pts)
        layer.GetAttributeAtPath(f"{path}.{tokens.EXTENT}").default = Vt.Vec3fArray.FromNumpy(
            np.stack(column_bounds(pts)))
        layer.GetAttributeAtPath(f"{path}.{tokens.NORMALS}").default = self._rest_normals_value(r, c)

    #: What each kind of state writes: (state kind, [(key, attribute, type)]).
    _KIND_ATTRS = {
        OPACITY: ((OPACITY, tokens.OPACITY, Sdf.ValueTypeNames.FloatArray),
                  ("holes", tokens.HOLES, Sdf.ValueTypeNames.IntArray)),
        NORMALS: ((NORMALS, tokens.NORMALS, Sdf.ValueTypeNames.Normal3fArray),),
        POINTS: ((POINTS, tokens.POINTS, Sdf.ValueTypeNames.Point3fArray),
                 ("extent", tokens.EXTENT, Sdf.ValueTypeNames.Float3Array)),
    }

    def _start_kind(self, key: tuple[int, int, int], kind: str, t: float) -> dict[str, Sdf.Path]:
        """Make sure the tile's attributes of ``kind`` exist in its layer, ready for a sample at t.

        A tile's first change makes an ``over`` of it in its layer. An attribute
        sampled for the first time after the first frame gets a *rest key* at
        t - 1, a copy of the rest class's value, so that every frame before t,
        int arrays included, reads the rest state. After that, a float
        attribute that changes after a gap gets a held key at t - 1.
        """
        paths = self._attrs.get(key)
        k, r, c = key
        if paths is None:
            spec = Sdf.PrimSpec(self._layer_specs[k], tokens.TILE_NAME.format(r, c), Sdf.SpecifierOver)
            paths = self._attrs[key] = {"spec": spec}
        if self._last[kind][key] == -np.inf:
            spec = paths["spec"]
            rest = self.rest_path(r, c)
            for name, prop, typ in self._KIND_ATTRS[kind]:
                Sdf.AttributeSpec(spec, prop, typ)
                paths[name] = spec.path.AppendProperty(prop)
                if t > self.frames[0]:
                    self._set(paths[name], self.layer.GetAttributeAtPath(f"{rest}.{prop}").default, t - 1)
        elif self._last[kind][key] < t - 1:
            for name, _, _ in self._KIND_ATTRS[kind]:
                if name != "holes":  # int arrays hold without a held key
                    self._set(paths[name], self.layer.QueryTimeSample(paths[name], self._last[kind][key]), t - 1)
        self._last[kind][key] = t
        return paths

    # ------------------------------------------------------------------
    def _points(self, r: int, c: int, h: np.ndarray) -> np.ndarray:
        """(N, 3) float32 stage-frame points of tile (r, c) at ground heights h (fh + 1, fw + 1)."""
        p = np.empty((h.size, 3))
        p[:, :2] = self._column(r, c)[0]
        p[:, 2] = h.ravel()
        if self._identity:
            return p.astype(np.float32)
        return (p @ self._R.T).astype(np.float32)

    def _set(self, path: Sdf.Path, value, t: float) -> None:
        self.layer.SetTimeSample(path, t, value)
        self.samples_written += 1
        self.unsaved_bytes += len(value) * _ITEM_BYTES.get(type(value), 4)

    def write_frame(self, t: float, dirty: dict[tuple[int, int, int], set[str]]) -> None:
        """Author samples at time t for the tiles that changed (see :meth:`_start_kind`)."""
        g = self.grid
        with Sdf.ChangeBlock():
            for key, what in sorted(dirty.items()):
                k, r, c = key
                if OPACITY in what:
                    attrs = self._start_kind(key, OPACITY, t)
                    j0, j1, i0, i1 = g.tile_faces(r, c)
                    op = self.state.opacity[k, j0:j1, i0:i1].ravel()
                    if op.min() == 255:
                        opacity, holes = self._shared_opaque(len(op))
                    else:
                        opacity = Vt.FloatArray.FromNumpy(_OPACITY_LUT[op])
                        holes = Vt.IntArray.FromNumpy(np.flatnonzero(op == 0).astype(np.int32))
                    self._set(attrs[OPACITY], opacity, t)
                    self._set(attrs["holes"], holes, t)
                if NORMALS in what:
                    attrs = self._start_kind(key, NORMALS, t)
                    self._set(attrs[NORMALS], self._normals_value(k, r, c), t)
                if POINTS in what and k == 0:
                    attrs = self._start_kind(key, POINTS, t)
                    pts = self._points(r, c, self.state.top_heights_tile(r, c))
                    self._set(attrs[POINTS], Vt.Vec3fArray.FromNumpy(pts), t)
                    self._set(attrs["extent"], Vt.Vec3fArray.FromNumpy(np.stack(column_bounds(pts))), t)

    def _shared_opaque(self, faces: int) -> tuple[Vt.FloatArray, Vt.IntArray]:
        got = self._opaque.get(faces)
        if got is None:
            got = self._opaque[faces] = (Vt.FloatArray.FromNumpy(np.ones(faces, np.float32)), Vt.IntArray())
        return got

    def _normals_value(self, k: int, r: int, c: int) -> Vt.Vec3fArray:
        """A tile's normals in stage axes; rest normals are shared by every layer."""
        if self.state.has_normal_overrides(k, r, c):
            return Vt.Vec3fArray.FromNumpy(self._to_stage(self.state.normals_tile(k, r, c).reshape(-1, 3)))
        return self._rest_normals_value(r, c)

    def _rest_normals_value(self, r: int, c: int) -> Vt.Vec3fArray:
        """Rest normals of tile (r, c). Tiles with equal rest normals (all of a
        flat ground's) share one array, so RAM holds it once before a save."""
        j0, j1, i0, i1 = self.grid.tile_faces(r, c)
        n = self._to_stage(self.state.rest_normals[j0:j1 + 1, i0:i1 + 1].reshape(-1, 3))
        key = hashlib.blake2b(n.tobytes(), digest_size=16).digest()
        got = self._rest_normals.get(key)
        if got is None:
            got = self._rest_normals[key] = Vt.Vec3fArray.FromNumpy(n)
        return got

    def _to_stage(self, n: np.ndarray) -> np.ndarray:
        if self._identity:
            return np.ascontiguousarray(n, dtype=np.float32)
        return (n @ self._R.T.astype(np.float32)).astype(np.float32)

    def checkpoint(self, record: dict, *, displacement: dict[tuple[int, int], np.ndarray],
                   locked: dict[tuple[int, int], np.ndarray]) -> None:
        """Save what is authored so far, with the resume record of the frames it holds.

        Crate saves append, so RAM stays bounded; a text partial is rewritten whole.

        record : JSON-able — the last complete frame, fingerprints, running totals
        displacement : {(row, col): (fh + 1, fw + 1) float64} — top-layer tiles
            whose displacement changed since the last checkpoint, stage units
        locked : {(row, col): (fh + 1, fw + 1) bool} — top-layer tiles whose
            rim-locked vertices changed since the last checkpoint
        """
        layer = self.layer
        with Sdf.ChangeBlock():
            spec = layer.GetPrimAtPath(RESUME_PATH) or Sdf.PrimSpec(layer, RESUME_NAME, Sdf.SpecifierOver)
            for (r, c), d in displacement.items():
                self._resume_attr(spec, f"displacement_{r:03d}_{c:03d}", Sdf.ValueTypeNames.DoubleArray,
                                  Vt.DoubleArray.FromNumpy(np.ascontiguousarray(d, np.float64).ravel()))
            for (r, c), m in locked.items():
                self._resume_attr(spec, f"locked_{r:03d}_{c:03d}", Sdf.ValueTypeNames.IntArray,
                                  Vt.IntArray.FromNumpy(np.flatnonzero(m).astype(np.int32)))
            spec.SetInfo("customData", {tokens.NAMESPACE: {"resume": json.dumps(
                {**record, "format": RESUME_FORMAT}, sort_keys=True)}})
        self._save()

    @staticmethod
    def _resume_attr(spec: Sdf.PrimSpec, name: str, typ, value) -> None:
        attr = spec.attributes.get(name)
        if attr is None:
            attr = Sdf.AttributeSpec(spec, name, typ, Sdf.VariabilityVarying, True)
        attr.default = value

    def _save(self) -> None:
        """Save the partial file; on failure roll a crate file back to its last
        save and raise WriteError."""
        snapshot = _crate_snapshot(self.partial) if self.crate else None
        with _SignalsHeld():
            try:
                ok, reason = self.layer.Save(), "USD could not save it"
            except Tf.ErrorException as exc:
                ok, reason = False, tf_reason(exc)
            if not ok:
                if snapshot is not None:
                    _crate_restore(self.partial, snapshot)
                raise WriteError(f"cannot save @{self.partial}@: {reason}")
        self.unsaved_bytes = 0

    def finish(self) -> None:
        """Drop the resume record, save, and move the partial file onto OUT."""
        if self.layer.GetPrimAtPath(RESUME_PATH):
            del self.layer.pseudoRoot.nameChildren[RESUME_NAME]
        self._save()
        try:
            os.replace(self.partial, self.out)
        except OSError as exc:
            raise WriteError(f"cannot move @{self.partial}@ onto @{self.out}@: {exc.strerror or exc}; "
                             f"the complete bake is left in @{self.partial}@", kept=True) from None

    def abort(self, *, keep: bool = False) -> None:
        """Let go of the partial file; remove it unless ``keep``."""
        self.stage = None
        self.layer = None
        if keep:
            return
        try:
            if os.path.lexists(self.partial):
                self.partial.unlink()
        except OSError:
            pass

    # ------------------------------------------------------------------
    # Resume

    def reopen(self) -> None:
        """Open the partial file again, to continue it (``--resume``)."""
        path = str(self.partial)
        try:
            layer = Sdf.Layer.Find(path)
            if layer is not None:
                layer.Reload(True)  # whatever this process still holds, the file is the truth
            else:
                layer = Sdf.Layer.FindOrOpen(path)
        except Tf.ErrorException as exc:
            raise ResumeError(f"the partial bake @{path}@ is damaged: {tf_reason(exc)}") from None
        if layer is None:
            raise ResumeError(f"the partial bake @{path}@ is damaged: USD cannot read it")
        self.layer = layer

    def tiles(self, last: float) -> Iterator[TileState]:
        """Every tile the reopened partial file holds a spec of, at its last sample
        (at most ``last``). Tiles without one are at rest.

        Sets up the held-key bookkeeping as if this writer had written those
        samples. Samples after ``last`` (none, unless the file was tampered
        with) are erased. Raises ResumeError when the file's layout is not
        this version's.
        """
        layer, path = self.layer, str(self.partial)
        g = self.grid
        R = self._R.astype(np.float32)
        self._layer_specs = []
        for k in range(g.layers):
            spec = layer.GetPrimAtPath(self.layer_path(k))
            if spec is None or not layer.GetPrimAtPath(self.rest_path(g.tiles_v - 1, g.tiles_u - 1)):
                raise ResumeError(f"the partial bake @{path}@ lacks <{self.layer_path(k)}> or its rest "
                                  f"tiles; it is damaged or from another version")
            self._layer_specs.append(spec)
        for k in range(g.layers):
            for tile_spec in list(self._layer_specs[k].nameChildren):
                try:
                    r, c = (int(x) for x in tile_spec.name.split("_")[1:3])
                    if not (0 <= r < g.tiles_v and 0 <= c < g.tiles_u):
                        raise ValueError(tile_spec.name)
                    j0, j1, i0, i1 = g.tile_faces(r, c)
                except (ValueError, IndexError):
                    raise ResumeError(f"the partial bake @{path}@ holds <{tile_spec.path}>, which is no "
                                      f"tile of this grid; it is damaged or from another bake") from None
                key = (k, r, c)
                paths = self._attrs[key] = {"spec": tile_spec}
                values = {}
                for kind, attrs in self._KIND_ATTRS.items():
                    if kind == POINTS and k:
                        continue
                    main = tile_spec.path.AppendProperty(attrs[0][1])
                    if layer.GetAttributeAtPath(main) is None:
                        continue
                    for name, prop, _ in attrs:
                        p = paths[name] = tile_spec.path.AppendProperty(prop)
                        for t in layer.ListTimeSamplesForPath(p):
                            if t > last:
                                layer.EraseTimeSample(p, t)
                    times = layer.ListTimeSamplesForPath(main)
                    if not times:
                        raise ResumeError(f"the partial bake @{path}@ has no sample of <{main}> up to "
                                          f"time {last:g}; it is damaged")
                    self._last[kind][key] = times[-1]
                    values[kind] = np.asarray(layer.QueryTimeSample(main, times[-1]))
                opacity = normals = points = None
                if OPACITY in values:
                    opacity = np.rint(values[OPACITY].astype(np.float64) * 255).astype(np.uint8).reshape(
                        j1 - j0, i1 - i0)
                if NORMALS in values:
                    # Written as n @ R.T with R a signed permutation: this undoes it exactly.
                    normals = (values[NORMALS].reshape(-1, 3) @ R).astype(np.float32).reshape(
                        j1 - j0 + 1, i1 - i0 + 1, 3)
                if POINTS in values:
                    points = values[POINTS].astype(np.float32).reshape(j1 - j0 + 1, i1 - i0 + 1, 3)
                yield TileState(k, r, c, opacity, normals, points)

    def resume_arrays(self) -> tuple[dict[tuple[int, int], np.ndarray], dict[tuple[int, int], np.ndarray]]:
        """The exact top-layer state saved with the resume record.

        Returns ``(displacement, locked)``: {(row, col): (fh + 1, fw + 1)
        float64 displacement, stage units} and {(row, col): (fh + 1, fw + 1)
        bool}, for the tiles that ever had one.
        """
        spec = self.layer.GetPrimAtPath(RESUME_PATH)
        disp: dict[tuple[int, int], np.ndarray] = {}
        locked: dict[tuple[int, int], np.ndarray] = {}
        if not spec:
            return disp, locked
        g = self.grid
        for attr in spec.attributes:
            kind, _, rc = attr.name.partition("_")
            try:
                r, c = (int(x) for x in rc.split("_"))
                j0, j1, i0, i1 = g.tile_faces(r, c)
            except ValueError:
                continue
            shape = (j1 - j0 + 1, i1 - i0 + 1)
            value = np.asarray(attr.default)
            if kind == "displacement" and value.size == shape[0] * shape[1]:
                disp[(r, c)] = value.astype(np.float64).reshape(shape)
            elif kind == "locked":
                m = np.zeros(shape[0] * shape[1], dtype=bool)
                m[value[(value >= 0) & (value < m.size)]] = True
                locked[(r, c)] = m.reshape(shape)
        return disp, locked

    def expected_points(self, r: int, c: int) -> np.ndarray:
        """(fh + 1, fw + 1, 3) float32 — top-layer points of a tile, as written from the state."""
        j0, j1, i0, i1 = self.grid.tile_faces(r, c)
        return self._points(r, c, self.state.top_heights_tile(r, c)).reshape(j1 - j0 + 1, i1 - i0 + 1, 3)
