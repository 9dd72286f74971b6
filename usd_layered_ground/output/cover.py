"""Authoring the rest cover of a sparse layout (contract v7) in the rest class.

Each block of :func:`..core.cover.blocks` holding an untouched tile becomes a
static mesh ``/LayeredGround/Rest/Cover_BBB_BBB`` (every layer inherits it,
as it inherits the tiles), in its own frame as a tile is (``xformOp:translate``,
the block's corner vertex at height 0, stage axes), with the rest surface's
points, extent, normals and ground-wide UVs at its vertices, an opacity of 1
and no holes. On a flat rest surface the block is ``coarse`` (a quad per tile,
fans along the reached tiles), which is exact: the heights are one height, the
normals one normal and the UVs affine; on any other it is ``full``.
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf, UsdGeom, Vt

from ..core import cover
from ..core.grid import column_bounds
from ..usd import contract as C
from ..usd import tokens
from .rest_tiles import RestTiles

T = Sdf.ValueTypeNames


def cover_values(tiles: RestTiles, mesh: cover.CoverMesh, form: str) -> dict:
    """The rest values of one cover block: translate, points, extent, normals, st (float32, stage axes)."""
    g = tiles.grid
    r0, r1, c0, c1 = mesh.block
    jb, ib = r0 * g.tile, c0 * g.tile
    vj, vi = mesh.vj2 * 0.5, mesh.vi2 * 0.5
    if form == "full":
        h, n = tiles.surface.window(g.window(r0, r1, c0, c1))  # the block's vertices, as the tiles' own
        rows, cols = mesh.vj2 // 2 - jb, mesh.vi2 // 2 - ib
        heights, normals = h[rows, cols], n[rows, cols]
    else:  # flat: one height and one normal, those of any tile
        h, n = tiles.rest_tile(*mesh.tiles[0])
        heights = np.full(len(vj), float(h.flat[0]))
        normals = np.broadcast_to(n.reshape(-1, 3)[0], (len(vj), 3))
    p = np.empty((len(vj), 3))
    p[:, 0] = g.du * (vi - ib)
    p[:, 1] = g.dv * (vj - jb)
    p[:, 2] = heights
    pts = tiles.stage_points(p)
    out = {"translate": tiles.stage_vector([g.vertex_x[ib], g.vertex_y[jb], 0.0]),
           "points": pts, "extent": np.stack(column_bounds(pts)), "normals": tiles.to_stage(normals)}
    if tiles.uvs:
        out["st"] = cover_st(g, mesh)
    return out


def cover_st(g, mesh: cover.CoverMesh) -> np.ndarray:
    """(N, 2) float32 — a block's UVs, 0 to 1 over the ground rectangle: the very floats
    :meth:`.rest_tiles.RestTiles.st` gives a tile's vertex there."""
    vj, vi = mesh.vj2 * 0.5, mesh.vi2 * 0.5
    st = np.empty((len(vj), 2), dtype=np.float32)
    st[:, 0] = ((g.x0 + g.du * vi) - g.x0) / (g.du * g.nu)
    st[:, 1] = ((g.y0 + g.dv * vj) - g.y0) / (g.dv * g.nv)
    return st


def define_cover(layer: Sdf.Layer, tiles: RestTiles, reached: np.ndarray, form: str) -> int:
    """Author every cover block under the rest class (inside an ``Sdf.ChangeBlock``);
    return how many."""
    g = tiles.grid
    rest = layer.GetPrimAtPath(C.REST_PATH)
    made = 0
    for br, bc, r0, r1, c0, c1 in cover.blocks(g, reached):
        mesh = cover.block_mesh(g, reached, r0, r1, c0, c1, form)
        v = cover_values(tiles, mesh, form)
        spec = Sdf.PrimSpec(rest, C.cover_name(br, bc), Sdf.SpecifierDef, "Mesh")

        def attr(name, typ, value, *, interpolation=None, variability=Sdf.VariabilityVarying):
            a = Sdf.AttributeSpec(spec, name, typ, variability)
            if interpolation:
                a.SetInfo("interpolation", interpolation)
            a.default = value

        uniform = Sdf.VariabilityUniform
        attr("subdivisionScheme", T.Token, UsdGeom.Tokens.none, variability=uniform)
        attr("doubleSided", T.Bool, True, variability=uniform)
        attr(tokens.COUNTS, T.IntArray, Vt.IntArray.FromNumpy(mesh.counts))
        attr(tokens.INDICES, T.IntArray, Vt.IntArray.FromNumpy(mesh.indices))
        attr(tokens.POINTS, T.Point3fArray, Vt.Vec3fArray.FromNumpy(v["points"]))
        attr(tokens.EXTENT, T.Float3Array, Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(v["extent"], np.float32)))
        attr(tokens.NORMALS, T.Normal3fArray, Vt.Vec3fArray.FromNumpy(v["normals"]),
             interpolation=UsdGeom.Tokens.vertex)
        if "st" in v:
            attr(tokens.ST, T.TexCoord2fArray, Vt.Vec2fArray.FromNumpy(v["st"]), interpolation=UsdGeom.Tokens.vertex)
        attr(tokens.OPACITY, T.FloatArray, Vt.FloatArray([1.0]), interpolation=UsdGeom.Tokens.constant)
        attr(C.TILE_TRANSLATE, T.Double3, Gf.Vec3d(*v["translate"].tolist()))
        attr("xformOpOrder", T.TokenArray, Vt.TokenArray([C.TILE_TRANSLATE]), variability=uniform)
        made += 1
    return made


def define_cover_st(layer: Sdf.Layer, g, reached: np.ndarray, form: str) -> None:
    """Author the cover blocks' UVs, as a bake with ``uvs`` on does (a split bake's merge,
    whose region files leave them out)."""
    for br, bc, r0, r1, c0, c1 in cover.blocks(g, reached):
        prim = layer.GetPrimAtPath(f"{C.REST_PATH}/{C.cover_name(br, bc)}")
        if prim is None:
            continue
        st = cover_st(g, cover.block_mesh(g, reached, r0, r1, c0, c1, form))
        a = prim.attributes.get(tokens.ST)
        if a is None:
            a = Sdf.AttributeSpec(prim, tokens.ST, T.TexCoord2fArray, Sdf.VariabilityVarying)
            a.SetInfo("interpolation", UsdGeom.Tokens.vertex)
        a.default = Vt.Vec2fArray.FromNumpy(st)
