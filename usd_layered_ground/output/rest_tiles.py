"""The rest class's tiles (contract v4): each tile in its own frame.

Tile (r, c) of ``/LayeredGround/Rest`` carries ``xformOp:translate``, its
corner vertex (the grid's vertex ``(j0, i0)``) at ground height 0, in stage
axes, and its ``points`` and ``extent`` relative to it: ground x and y from the
corner, and the ground height itself (the translate has no up component). Every
tile of one size on a flat rest surface therefore has the same points, extent
and normals: one array each, which the crate stores once. A rest surface that
is not flat keeps points of its own per tile, tile-local too; tiles whose
values happen to be equal still share one array. ``primvars:st`` (0 to 1 over
the ground rectangle, parameter ``uvs``) differs from tile to tile: the one
rest value that grows with the ground's area. The top layer's time-sampled
points are in the same tile frame.

:meth:`RestTiles.define` authors every tile at the Sdf level, inside one
``Sdf.ChangeBlock``: one ``Sdf.CopySpec`` of a per-size template holding
everything tiles of that size share, then the translate and st (and, on a
rest surface that is not flat, points, extent and normals).
"""

from __future__ import annotations

import hashlib

import numpy as np
from pxr import Gf, Sdf, UsdGeom, Vt

from ..core import fixed
from ..core.grid import Grid, column_bounds, quad_indices
from ..core.state import GroundState
from ..usd import contract as C
from ..usd import tokens

T = Sdf.ValueTypeNames


class RestTiles:
    """The tile frames, rest values and shared Vt arrays of one bake's grid."""

    def __init__(self, grid: Grid, state: GroundState, R: np.ndarray, uvs: bool, surface=None):
        self.grid, self.state, self.uvs = grid, state, uvs
        self.surface = surface  #: samples the tiles outside the state's window (a .rest.RestSurface)
        self._R = R  # ground -> stage rotation (a signed permutation)
        self._identity = bool(np.array_equal(R, np.eye(3)))
        #: whether stage axes are the ground frame's (a Z-up stage): normals need no turning
        self.identity = self._identity
        self._shared: dict[bytes, object] = {}  # Vt arrays by content
        self._local: dict[tuple[int, int], np.ndarray] = {}
        self._topology: dict[tuple[int, int], tuple[Vt.IntArray, Vt.IntArray]] = {}
        self._quad_cache: dict[tuple[int, int], np.ndarray] = {}
        self._opaque: dict[int, tuple[Vt.FloatArray, Vt.IntArray]] = {}
        self._uv: tuple[np.ndarray, np.ndarray] | None = None
        self._flat: bool | None = None

    # --- frames and values -----------------------------------------------------------
    def offset(self, r: int, c: int) -> np.ndarray:
        """(3,) float64 — tile (r, c)'s translate in stage axes: its corner vertex, height 0."""
        g = self.grid
        j0, _, i0, _ = g.tile_faces(r, c)
        o = np.array([g.vertex_x[i0], g.vertex_y[j0], 0.0])
        return o if self._identity else fixed.matvec(self._R, o)

    def _local_xy(self, fh: int, fw: int) -> np.ndarray:
        """(N, 2) float64 — ground x and y of a tile's vertices from its corner: the same
        numbers for every tile of this size."""
        got = self._local.get((fh, fw))
        if got is None:
            g = self.grid
            xy = np.empty((fh + 1, fw + 1, 2))
            xy[..., 0] = (g.du * np.arange(fw + 1))[None, :]
            xy[..., 1] = (g.dv * np.arange(fh + 1))[:, None]
            got = self._local[(fh, fw)] = xy.reshape(-1, 2)
        return got

    def points(self, r: int, c: int, h: np.ndarray, moved: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) float32 — tile-local stage-axis points of tile (r, c) at ground heights
        h, (fh + 1, fw + 1); ``moved`` ((fh + 1), (fw + 1), 2) float64: each vertex's ground-frame
        x and y move (outline 'contour'), or None."""
        p = np.empty((h.size, 3))
        p[:, :2] = self._local_xy(h.shape[0] - 1, h.shape[1] - 1)
        if moved is not None:
            p[:, :2] += moved.reshape(-1, 2)
        p[:, 2] = h.ravel()
        return self.stage_points(p)

    def stage_points(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) float32 — ground-frame points (N, 3) float64 in stage axes."""
        return p.astype(np.float32) if self._identity else fixed.transform(p, self._R).astype(np.float32)

    def stage_vector(self, v) -> np.ndarray:
        """(3,) float64 — a ground-frame vector in stage axes."""
        v = np.asarray(v, dtype=np.float64)
        return v if self._identity else fixed.matvec(self._R, v)

    def st(self, r: int, c: int) -> np.ndarray:
        """(N, 2) float32 — tile (r, c)'s UVs, 0 to 1 over the ground rectangle."""
        g = self.grid
        j0, j1, i0, i1 = g.tile_faces(r, c)
        if self._uv is None:
            self._uv = (((g.vertex_x - g.x0) / (g.du * g.nu)).astype(np.float32),
                        ((g.vertex_y - g.y0) / (g.dv * g.nv)).astype(np.float32))
        st = np.empty((j1 - j0 + 1, i1 - i0 + 1, 2), dtype=np.float32)
        st[..., 0] = self._uv[0][i0:i1 + 1][None, :]
        st[..., 1] = self._uv[1][j0:j1 + 1][:, None]
        return st.reshape(-1, 2)

    def to_stage(self, n: np.ndarray) -> np.ndarray:
        if self._identity:
            return np.ascontiguousarray(n, dtype=np.float32)
        return fixed.transform(n, self._R).astype(np.float32)  # R permutes: exact

    def share(self, cls, a: np.ndarray):
        """``cls.FromNumpy(a)``, one object for every array of equal content: RAM holds
        it once before a save (the crate stores it once either way)."""
        key = hashlib.blake2b(a.tobytes(), digest_size=16).digest() + cls.__name__.encode()
        got = self._shared.get(key)
        if got is None:
            got = self._shared[key] = cls.FromNumpy(a)
        return got

    def rest_tile(self, r: int, c: int) -> tuple[np.ndarray, np.ndarray]:
        """Rest heights and normals of tile (r, c): the state's, or sampled where its window ends."""
        try:
            j0, j1, i0, i1 = self.state.tile_faces(r, c)
        except IndexError:
            return self.surface.tile(r, c)
        return self.state.rest[j0:j1 + 1, i0:i1 + 1], self.state.rest_normals[j0:j1 + 1, i0:i1 + 1]

    def rest_normals(self, r: int, c: int) -> Vt.Vec3fArray:
        """Rest normals of tile (r, c), in stage axes, shared by content."""
        return self.share(Vt.Vec3fArray, self.to_stage(self.rest_tile(r, c)[1].reshape(-1, 3)))

    def rest_values(self, r: int, c: int) -> tuple[Vt.Vec3fArray, Vt.Vec3fArray, Vt.Vec3fArray]:
        """(points, extent, normals) of tile (r, c) at rest, each shared by content."""
        pts = self.points(r, c, self.rest_tile(r, c)[0])
        return (self.share(Vt.Vec3fArray, pts), self.share(Vt.Vec3fArray, np.stack(column_bounds(pts))),
                self.rest_normals(r, c))

    def topo(self, fh: int, fw: int) -> tuple[Vt.IntArray, Vt.IntArray]:
        got = self._topology.get((fh, fw))
        if got is None:
            idx = self.quads(fh, fw)
            got = (Vt.IntArray.FromNumpy(np.full(fh * fw, 4, np.int32)), Vt.IntArray.FromNumpy(idx.ravel()))
            self._topology[(fh, fw)] = got
        return got

    def quads(self, fh: int, fw: int) -> np.ndarray:
        """(fh * fw, 4) int32 — a tile's quads (:func:`..grid.quad_indices`), made once per size."""
        got = self._quad_cache.get((fh, fw))
        if got is None:
            got = self._quad_cache[(fh, fw)] = quad_indices(fh, fw)
        return got

    def opaque(self, faces: int) -> tuple[Vt.FloatArray, Vt.IntArray]:
        """(displayOpacity of 1 on every face, no holeIndices), one pair per face count."""
        got = self._opaque.get(faces)
        if got is None:
            got = self._opaque[faces] = (Vt.FloatArray.FromNumpy(np.ones(faces, np.float32)), Vt.IntArray())
        return got

    # --- authoring -------------------------------------------------------------------
    def _template(self, fh: int, fw: int, values) -> tuple[Sdf.Layer, str]:
        """A rest tile mesh with everything tiles of this size share, to copy; ``values``
        (points, extent, normals) when every tile of this size has the same."""
        layer = Sdf.Layer.CreateAnonymous()
        spec = Sdf.PrimSpec(layer, "Tile", Sdf.SpecifierDef, "Mesh")

        def attr(name, typ, value=None, *, interpolation=None, variability=Sdf.VariabilityVarying):
            a = Sdf.AttributeSpec(spec, name, typ, variability)
            if interpolation:
                a.SetInfo("interpolation", interpolation)
            if value is not None:
                a.default = value

        uniform = Sdf.VariabilityUniform
        attr("subdivisionScheme", T.Token, UsdGeom.Tokens.none, variability=uniform)
        attr("doubleSided", T.Bool, True, variability=uniform)  # tunnel walls are seen from below
        counts, idx = self.topo(fh, fw)
        attr(tokens.COUNTS, T.IntArray, counts)
        attr(tokens.INDICES, T.IntArray, idx)
        if self.uvs:
            attr(tokens.ST, T.TexCoord2fArray, interpolation=UsdGeom.Tokens.vertex)
        opaque, no_holes = self.opaque(fh * fw)
        attr(tokens.OPACITY, T.FloatArray, opaque, interpolation=UsdGeom.Tokens.uniform)
        attr(tokens.HOLES, T.IntArray, no_holes)
        pts, ext, nrm = values or (None, None, None)
        attr(tokens.NORMALS, T.Normal3fArray, nrm, interpolation=UsdGeom.Tokens.vertex)
        attr(tokens.POINTS, T.Point3fArray, pts)
        attr(tokens.EXTENT, T.Float3Array, ext)
        attr(C.TILE_TRANSLATE, T.Double3)
        attr("xformOpOrder", T.TokenArray, Vt.TokenArray([C.TILE_TRANSLATE]), variability=uniform)
        return layer, "/Tile"

    def flat(self) -> bool:
        """Whether the rest surface is one height over the whole ground."""
        if self._flat is None:
            if self.surface is not None:  # the whole ground's, not the state's window's
                self._flat = self.surface.flat()
            else:
                rest = self.state.rest
                self._flat = bool(rest.size) and float(rest.min()) == float(rest.max())
        return self._flat

    def define(self, layer: Sdf.Layer, reached: np.ndarray | None = None) -> None:
        """Every tile of the rest class (those ``reached``, a (tiles_v, tiles_u) bool mask,
        when given), under its existing ``REST_PATH`` spec; call inside an ``Sdf.ChangeBlock``."""
        g = self.grid
        flat = self.flat()
        templates: dict[tuple[int, int], tuple[Sdf.Layer, str]] = {}
        translate = f".{C.TILE_TRANSLATE}"
        corners = [[g.vertex_x[c * g.tile], g.vertex_y[r * g.tile], 0.0] for r in range(g.tiles_v)
                   for c in range(g.tiles_u)]
        corners = np.asarray(corners, dtype=np.float64).reshape(-1, 3)
        corners = corners if self._identity else fixed.transform(corners, self._R)
        offsets = iter(corners.tolist())  # the rows of self.offset(r, c), in tile order
        for r in range(g.tiles_v):
            for c in range(g.tiles_u):
                offset = next(offsets)
                if reached is not None and not reached[r, c]:
                    continue
                j0, j1, i0, i1 = g.tile_faces(r, c)
                size = (j1 - j0, i1 - i0)
                tpl = templates.get(size)
                if tpl is None:
                    # on a flat rest surface, every tile of a size has the same rest values
                    tpl = templates[size] = self._template(*size, self.rest_values(r, c) if flat else None)
                path = C.rest_tile_path(r, c)
                Sdf.CopySpec(*tpl, layer, path)
                layer.GetAttributeAtPath(path + translate).default = Gf.Vec3d(*offset)
                if self.uvs:
                    layer.GetAttributeAtPath(f"{path}.{tokens.ST}").default = Vt.Vec2fArray.FromNumpy(self.st(r, c))
                if not flat:
                    for name, value in zip((tokens.POINTS, tokens.EXTENT, tokens.NORMALS), self.rest_values(r, c)):
                        layer.GetAttributeAtPath(f"{path}.{name}").default = value


def define_st(layer: Sdf.Layer, grid: Grid) -> None:
    """Author every rest tile's ground-wide UVs, as a bake with ``uvs`` on does: the
    merge of a split bake, whose region files leave them to it (each region would
    otherwise hold the whole ground's UVs in memory)."""
    tiles = RestTiles(grid, None, np.eye(3), True)
    with Sdf.ChangeBlock():
        for r in range(grid.tiles_v):
            for c in range(grid.tiles_u):
                prim = layer.GetPrimAtPath(C.rest_tile_path(r, c))
                a = prim.attributes.get(tokens.ST) if prim else None
                if prim is None:
                    continue
                if a is None:
                    a = Sdf.AttributeSpec(prim, tokens.ST, T.TexCoord2fArray, Sdf.VariabilityVarying)
                    a.SetInfo("interpolation", UsdGeom.Tokens.vertex)
                a.default = Vt.Vec2fArray.FromNumpy(tiles.st(r, c))
