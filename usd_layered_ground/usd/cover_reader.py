"""Reading the rest cover of a sparse bake (contract v7): its tiles' rest values.

A v7 bake holds rest tiles only where a collider reaches; every other tile lies
under a cover block (:mod:`..core.cover`). :class:`CoverReader` gives such a
tile's attributes as a rest tile of its own would hold them, from its block's
points, normals and UVs, in the block's frame (the tile's offset is the block's
translate): a ``full`` block holds every vertex; a ``coarse`` one, on a flat
rest surface, the tile's corners, between which every value is affine.
"""

from __future__ import annotations

import numpy as np
from pxr import Sdf

from ..core import cover
from ..core.grid import column_bounds, quad_indices
from ..errors import InputError
from . import tokens


class CoverReader:
    """The cover of one bake: which tiles it covers, and their rest values."""

    def __init__(self, layer: Sdf.Layer, grid, reached: np.ndarray, form: str, block: int, rest_path: str,
                 name_of, path: str = ""):
        if form not in cover.FORMS or block != cover.BLOCK:
            raise ValueError(f"a rest cover of form {form!r} in blocks of {block} tiles")
        self.layer, self.grid, self.reached, self.form = layer, grid, reached, form
        self._rest, self._name_of = rest_path, name_of
        self.path = path or layer.identifier  #: the bake's file, for messages
        self._blocks: dict[tuple[int, int], dict] = {}

    def covers(self, r: int, c: int) -> bool:
        return not self.reached[r, c]

    def block_path(self, r: int, c: int) -> str:
        """The cover block holding tile (r, c)."""
        return f"{self._rest}/{self._name_of(r // cover.BLOCK, c // cover.BLOCK)}"

    def block(self, r: int, c: int) -> dict:
        """The block holding tile (r, c): its mesh (core.cover.CoverMesh), translate, points,
        normals and st (float64, or None where unauthored), read once."""
        key = (r // cover.BLOCK, c // cover.BLOCK)
        got = self._blocks.get(key)
        if got is None:
            g, b = self.grid, cover.BLOCK
            r0, c0 = key[0] * b, key[1] * b
            mesh = cover.block_mesh(g, self.reached, r0, min(r0 + b, g.tiles_v), c0, min(c0 + b, g.tiles_u),
                                    self.form)
            path = self.block_path(r, c)
            if self.layer.GetPrimAtPath(path) is None:
                raise InputError(f"@{self.path}@ lacks the cover block <{path}>: the tiles of its block "
                                 f"without rest tiles are under no mesh (a damaged bake; usdlayer validate says more)")

            def value(name):
                a = self.layer.GetAttributeAtPath(f"{path}.{name}")
                return None if a is None or a.default is None else np.asarray(a.default, dtype=np.float64)

            got = {"mesh": mesh, "translate": value("xformOp:translate"), tokens.POINTS: value(tokens.POINTS),
                   tokens.NORMALS: value(tokens.NORMALS), tokens.ST: value(tokens.ST)}
            for name in (tokens.POINTS, tokens.NORMALS, tokens.ST):
                v = got[name]
                if v is not None and len(v) != len(mesh.vj2):
                    raise InputError(f"<{path}.{name}> in @{self.path}@ has {len(v)} values, but a "
                                     f"{self.form} cover of its block has {len(mesh.vj2)} vertices (a damaged bake)")
            self._blocks[key] = got
        return got

    def offset(self, r: int, c: int) -> np.ndarray:
        """(3,) float64 — the frame of tile (r, c)'s values: its block's translate."""
        v = self.block(r, c)["translate"]
        return np.zeros(3) if v is None else v

    def value(self, r: int, c: int, name: str):
        """Tile (r, c)'s attribute ``name`` as its rest tile would hold it (numpy), or None."""
        g = self.grid
        j0, j1, i0, i1 = g.tile_faces(r, c)
        fh, fw = j1 - j0, i1 - i0
        if name == tokens.OPACITY:
            return np.ones(fh * fw)
        if name == tokens.HOLES:
            return np.zeros(0, np.int32)
        if name == tokens.COUNTS:
            return np.full(fh * fw, 4, np.int32)
        if name == tokens.INDICES:
            return quad_indices(fh, fw).ravel()
        if name == tokens.EXTENT:
            pts = self.value(r, c, tokens.POINTS)
            return None if pts is None else np.stack(column_bounds(pts))
        if name not in (tokens.POINTS, tokens.NORMALS, tokens.ST):
            return None
        blk = self.block(r, c)
        data, mesh = blk[name], blk["mesh"]
        if data is None:
            return None
        jj, ii = np.meshgrid(np.arange(j0, j1 + 1), np.arange(i0, i1 + 1), indexing="ij")
        if self.form == "full":
            at = mesh.vertex_of(jj.ravel() * 2, ii.ravel() * 2)
            return data[at]
        corners = mesh.vertex_of(np.array([j0, j0, j1]) * 2, np.array([i0, i1, i0]) * 2)
        p00, p01, p10 = data[corners]
        s = ((ii - i0) / fw).ravel()[:, None]
        t = ((jj - j0) / fh).ravel()[:, None]
        return p00 + (p01 - p00) * s + (p10 - p00) * t
