"""GroundState: the one mutable thing of a bake.

It holds the opacity of every face of every layer, the normals that differ
from the rest surface's, and the top layer's displacement, and it records
which tiles changed since the writer last took them. Every setter compares
new values with old ones, so a tile is dirty only when something really
changed: the writer then samples exactly the tiles that need it.

The state covers its grid, which may be a window of the ground's
(:meth:`.grid.Grid.window`, a region bake's tiles): the core indexes it in the
window's own indices, and the tile methods the writer and the checkpoints
use (``*_tile``, :meth:`take_dirty`) name tiles by the ground's (row, column).
"""

from __future__ import annotations

import numpy as np

from .grid import Grid, rest_normals

OPAQUE = 255  #: opacity is stored as uint8; the output is value / 255

OPACITY, NORMALS, POINTS = "opacity", "normals", "points"
#: a top-layer tile refined at this frame (core.refine): its topology and UVs change
REFINED = "refined"


def holders(grid: Grid, vj: np.ndarray, vi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every tile holding each vertex ``(vj, vi)`` (int64): its own, and the one before it
    across a seam, so a value written to them all keeps the tiles agreeing. Returns the
    tiles' rows, columns and the index of the vertex each is for."""
    T = grid.tile
    r0, c0 = vj // T, vi // T
    seam_j, seam_i = (vj == r0 * T) & (vj > 0), (vi == c0 * T) & (vi > 0)  # (no second division)
    idx = np.arange(len(vj))
    picks = [idx, idx[seam_j], idx[seam_i], idx[seam_j & seam_i]]
    rr = np.concatenate([r0, r0[picks[1]] - 1, r0[picks[2]], r0[picks[3]] - 1])
    cc = np.concatenate([c0, c0[picks[1]], c0[picks[2]] - 1, c0[picks[3]] - 1])
    src = np.concatenate(picks)
    ok = (rr < grid.tiles_v) & (cc < grid.tiles_u)
    if not ok.all():  # (a vertex of the grid's last row or column: no tile past it)
        rr, cc, src = rr[ok], cc[ok], src[ok]
    return rr, cc, src


class GroundState:
    """State of the layered ground.

    rest : (nv + 1, nu + 1) float64 — rest height of the top layer's vertices
    opacity : (layers, nv, nu) uint8 — 255 opaque, 0 carved
    displacement : (nv + 1, nu + 1) float64 — top-layer height above rest, stage units
    normals : (nv + 1, nu + 1, 3) float32 — the rest surface's normals; by
        default those of ``rest``, whose border is one-sided (give a window's
        the ground's own, computed with the vertices around it)
    """

    def __init__(self, grid: Grid, rest: np.ndarray, normals: np.ndarray | None = None):
        self.grid = grid
        self.rest = np.asarray(rest, dtype=np.float64)
        assert self.rest.shape == (grid.nv + 1, grid.nu + 1)
        self.rest_normals = rest_normals(self.rest, grid.du, grid.dv) if normals is None else normals
        self._r0, self._c0 = grid.tile_origin
        self.opacity = np.full((grid.layers, grid.nv, grid.nu), OPAQUE, dtype=np.uint8)
        self.displacement = np.zeros_like(self.rest)
        # Normals of the tiles that ever differed from the rest surface's: one
        # padded (tile + 1, tile + 1, 3) slot each in one store, found by
        # (layer, tile row, tile col), so one frame's changes scatter at once.
        self._slots: dict[tuple[int, int, int], int] = {}
        # The same, as a table over every (layer, tile row, tile col), -1 where there
        # is none: one gather finds the slots of a frame's vertices (int32: 4 bytes a
        # tile and layer, 1/256 of the tile's opacity).
        self._slot_of = np.full((grid.layers, grid.tiles_v, grid.tiles_u), -1, dtype=np.int32)
        self._store = np.empty((0, grid.tile + 1, grid.tile + 1, 3), dtype=np.float32)
        # What changed since the writer last took it: one flag per (layer, tile row,
        # tile col) and kind, so a frame's tiles are marked in one scatter each.
        self._dirty = {kind: np.zeros((grid.layers, grid.tiles_v, grid.tiles_u), dtype=bool)
                       for kind in (OPACITY, NORMALS, POINTS, REFINED)}
        #: the kinds of each combination of dirty bits (:meth:`take_dirty`), in the flags' order
        self._kind_sets = [tuple(kind for b, kind in enumerate(self._dirty) if code >> b & 1)
                           for code in range(1 << len(self._dirty))]
        self._marked: list[np.ndarray] = []  # the flat keys flagged since take_dirty: what it reads and clears
        #: the fine top layer (parameter refine > 1: a core.refine.FineTop), else None
        self.fine = None
        #: painted softness (shot.softness), None without it: (nv, nu) int16, the layers
        #: k < carvable[j, i] a collider may carve in each face (the others stay whole) ...
        self.carvable: np.ndarray | None = None
        #: ... and (nv + 1, nu + 1) bool, the top-layer vertices of softness 0, never raised
        self.rigid: np.ndarray | None = None
        #: hole outlines on the colliders' contours (outline 'contour': a core.outline.Outline), else None
        self.outline = None

    # -- carving ---------------------------------------------------------
    def carve_stack(self, k0: int, window: tuple[int, int, int, int], masks: np.ndarray) -> int:
        """Make the masked faces of layers ``k0, k0 + 1, ...`` over a window
        transparent; return how many were new. masks : (layers, nj, ni) bool.

        Carving only carves; refill and settling (:meth:`set_voxels`) and an
        artist's edit (:meth:`set_opacity`) turn faces opaque again.
        """
        j0, j1, i0, i1 = window
        view = self.opacity[k0:k0 + len(masks), j0:j1, i0:i1]
        new = masks & (view != 0)
        n = int(np.count_nonzero(new))
        if n:
            view[new] = 0
            kk, jj, ii = np.unravel_index(np.flatnonzero(new), new.shape)  # 3x faster than np.nonzero in 3-d
            g, t = self.grid, self.grid.tile
            self._mark(((kk + k0) * g.tiles_v + (jj + j0) // t) * g.tiles_u + (ii + i0) // t, OPACITY)
        return n

    def set_opacity(self, layer: int, window: tuple[int, int, int, int], values: np.ndarray) -> np.ndarray:
        """An artist's edit (``usdlayer bake --edits``): set the faces of one
        layer over a face window to ``values`` (uint8), restoring carved faces
        as readily as carving. Returns the (nj, ni) mask of faces that changed."""
        j0, j1, i0, i1 = window
        view = self.opacity[layer, j0:j1, i0:i1]
        diff = view != values
        if diff.any():
            view[diff] = np.asarray(values)[diff]
            jj, ii = np.nonzero(diff)
            t = self.grid.tile
            g = self.grid
            self._mark((layer * g.tiles_v + (jj + j0) // t) * g.tiles_u + (ii + i0) // t, OPACITY)
        return diff

    def set_voxels(self, kk: np.ndarray, jj: np.ndarray, ii: np.ndarray, value: int) -> int:
        """Set the opacity of voxels ``(kk, jj, ii)`` (layer, face row, column) to ``value``;
        return how many changed. Refill and settling turn carved voxels opaque again."""
        kk, jj, ii = (np.asarray(a, dtype=np.int64) for a in (kk, jj, ii))
        diff = self.opacity[kk, jj, ii] != value
        kk, jj, ii = kk[diff], jj[diff], ii[diff]
        if len(kk):
            self.opacity[kk, jj, ii] = value
            g, t = self.grid, self.grid.tile
            self._mark((kk * g.tiles_v + jj // t) * g.tiles_u + ii // t, OPACITY)
        return int(len(kk))

    def _mark(self, keys: np.ndarray, what: str) -> None:
        """Mark tiles dirty with ``what``: ``keys`` (n,) int64, each
        (layer * tiles_v + row) * tiles_u + col."""
        self._dirty[what].reshape(-1)[keys] = True
        self._marked.append(np.asarray(keys, dtype=np.int64))

    # -- normals ---------------------------------------------------------
    def _tile_vertex_range(self, r: int, c: int) -> tuple[int, int, int, int]:
        j0, j1, i0, i1 = self.grid.tile_faces(r, c)
        return j0, j1 + 1, i0, i1 + 1

    def _local(self, r: int, c: int) -> tuple[int, int]:
        """The ground's tile (r, c) in this state's grid."""
        r, c = r - self._r0, c - self._c0
        if not (0 <= r < self.grid.tiles_v and 0 <= c < self.grid.tiles_u):
            raise IndexError(f"tile {r + self._r0}, {c + self._c0} is outside this state's window")
        return r, c

    def tile_faces(self, r: int, c: int) -> tuple[int, int, int, int]:
        """Face range, in this state's indices, of the ground's tile (r, c)."""
        return self.grid.tile_faces(*self._local(r, c))

    def opacity_tile(self, layer: int, r: int, c: int) -> np.ndarray:
        """(fh, fw) uint8 — the opacity of the ground's tile (r, c) of one layer (a view)."""
        j0, j1, i0, i1 = self.tile_faces(r, c)
        return self.opacity[layer, j0:j1, i0:i1]

    def opacity_tiles(self, keys: list[tuple[int, int, int]]) -> np.ndarray:
        """(n, fh, fw) uint8 — the opacity of the ground's tiles ``keys`` (layer, row,
        column), all of one size (:meth:`tile_sizes`), in one gather (a copy): the
        writer's batch."""
        kk, rr, cc = self._local_keys(keys)
        g, t = self.grid, self.grid.tile
        if g.nv % t == 0 and g.nu % t == 0:  # whole tiles: one gather from a tiled view
            return self.opacity.reshape(g.layers, g.tiles_v, t, g.tiles_u, t)[kk, rr, :, cc, :]
        return np.stack([self.opacity[k, r * t:(r + 1) * t, c * t:(c + 1) * t]
                         for k, r, c in zip(kk.tolist(), rr.tolist(), cc.tolist())])

    def normals_tiles(self, keys: list[tuple[int, int, int]]) -> np.ndarray:
        """(n, fh + 1, fw + 1, 3) float32 — vertex normals of the ground's tiles ``keys``,
        all of one size and each with :meth:`has_normal_overrides`, in one gather (a copy)."""
        j0, j1, i0, i1 = self.tile_faces(*keys[0][1:])
        fh, fw, r0, c0 = j1 - j0, i1 - i0, self._r0, self._c0
        slots = np.fromiter((self._slots[(k, r - r0, c - c0)] for k, r, c in keys), dtype=np.int64, count=len(keys))
        return self._store[slots, :fh + 1, :fw + 1]

    def normals_rows(self, keys: list[tuple[int, int, int]]) -> list[np.ndarray]:
        """((fh + 1) * (fw + 1) * 3,) float32 each — the vertex normals of the ground's
        tiles ``keys``, all of one size and each with :meth:`has_normal_overrides`,
        flat: views of the store for whole tiles (read only), copies for the others."""
        j0, j1, i0, i1 = self.tile_faces(*keys[0][1:])
        fh, fw, r0, c0 = j1 - j0, i1 - i0, self._r0, self._c0
        store, slots = self._store, self._slots
        return [store[slots[(k, r - r0, c - c0)], :fh + 1, :fw + 1].reshape(-1) for k, r, c in keys]

    def tile_sizes(self, keys: list[tuple[int, int, int]]) -> tuple[np.ndarray, np.ndarray]:
        """(n,) int64 each — faces down and across of each of the ground's tiles ``keys``."""
        _, rr, cc = self._local_keys(keys)
        g, t = self.grid, self.grid.tile
        return np.minimum(g.nv, (rr + 1) * t) - rr * t, np.minimum(g.nu, (cc + 1) * t) - cc * t

    def _local_keys(self, keys: list[tuple[int, int, int]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(n,) int64 each — layers, and tile rows and columns in this state's grid, of the
        ground's tiles ``keys`` (layer, row, column)."""
        kk, rr, cc = np.array(keys, dtype=np.int64).reshape(-1, 3).T
        rr, cc = rr - self._r0, cc - self._c0
        g = self.grid
        if len(rr) and (rr.min() < 0 or cc.min() < 0 or rr.max() >= g.tiles_v or cc.max() >= g.tiles_u):
            raise IndexError("a tile is outside this state's window")
        return kk, rr, cc

    def displacement_tile(self, r: int, c: int) -> np.ndarray:
        """((fh + 1), (fw + 1)) float64 — the top layer's displacement over the ground's tile (r, c) (a view)."""
        j0, j1, i0, i1 = self.tile_faces(r, c)
        return self.displacement[j0:j1 + 1, i0:i1 + 1]

    def normals_tile(self, layer: int, r: int, c: int) -> np.ndarray:
        """((fh + 1), (fw + 1), 3) float32 — vertex normals of the ground's tile (r, c) (read only)."""
        r, c = self._local(r, c)
        j0, j1, i0, i1 = self._tile_vertex_range(r, c)
        slot = self._slots.get((layer, r, c))
        if slot is not None:
            return self._store[slot, :j1 - j0, :i1 - i0]
        return self.rest_normals[j0:j1, i0:i1]

    def normals_at(self, layer: int, vj: np.ndarray, vi: np.ndarray) -> np.ndarray:
        """(N, 3) float32 — the normals of vertices ``(vj, vi)`` of one layer (this state's indices)."""
        g, T = self.grid, self.grid.tile
        r, c = np.minimum(vj // T, g.tiles_v - 1), np.minimum(vi // T, g.tiles_u - 1)
        slot = self._slot_of[layer, r, c]
        out = self.rest_normals[vj, vi].astype(np.float32)
        has = slot >= 0
        if has.any():
            out[has] = self._store[slot[has], (vj - r * T)[has], (vi - c * T)[has]]
        return out

    def has_normal_overrides(self, layer: int, r: int, c: int) -> bool:
        """Whether any normal of the ground's tile (r, c) ever differed from the rest surface's."""
        return (layer, *self._local(r, c)) in self._slots

    def normal_overrides(self, keys: list[tuple[int, int, int]]) -> np.ndarray:
        """(n,) bool — :meth:`has_normal_overrides` of each of the ground's tiles ``keys``, in one gather."""
        kk, rr, cc = self._local_keys(keys)
        return self._slot_of[kk, rr, cc] >= 0

    def _new_slot(self, key: tuple[int, int, int]) -> int:
        n = len(self._slots)
        if n == len(self._store):  # grow by doubling
            grown = np.empty((max(16, 2 * n),) + self._store.shape[1:], dtype=np.float32)
            grown[:n] = self._store
            self._store = grown
        k, r, c = key
        j0, j1, i0, i1 = self._tile_vertex_range(r, c)
        self._store[n, :j1 - j0, :i1 - i0] = self.rest_normals[j0:j1, i0:i1]
        self._slots[key] = n
        self._slot_of[key] = n
        return n

    def load_normals(self, layer: int, r: int, c: int, normals: np.ndarray) -> None:
        """Put back one tile's normals ((fh + 1), (fw + 1), 3) as a file holds them (a
        re-bake reading OUT): no tile is marked dirty, and the seams are the file's."""
        if (layer, r, c) not in self._slots and np.array_equal(normals, self.normals_tile(layer, r, c)):
            return
        slot = self._slots.get((layer, r, c))
        if slot is None:
            slot = self._new_slot((layer, r, c))
        self._store[slot, :normals.shape[0], :normals.shape[1]] = normals

    def set_normals(self, layer: int, vj: np.ndarray, vi: np.ndarray, normals: np.ndarray) -> int:
        """Assign unit normals (N, 3) to vertices ``(vj, vi)`` of one layer (see :meth:`set_normals_many`)."""
        return self.set_normals_many(np.full(len(vj), layer, dtype=np.int64), vj, vi, normals)

    def set_normals_many(self, layers: np.ndarray, vj: np.ndarray, vi: np.ndarray, normals: np.ndarray) -> int:
        """Assign unit normals (N, 3) to vertices ``(layers, vj, vi)``, any layers at once.

        Seam vertices are written into every tile that holds them, so tiles
        always agree. Returns the number of tile vertex values that changed.
        """
        if len(vj) == 0:
            return 0
        g, T = self.grid, self.grid.tile
        normals = np.asarray(normals, dtype=np.float32)
        layers, vj, vi = (np.asarray(a, dtype=np.int64) for a in (layers, vj, vi))
        rr, cc, src = holders(g, vj, vi)
        kk, sj, si = layers[src], vj[src], vi[src]
        lj, li, n = sj - rr * T, si - cc * T, np.take(normals, src, axis=0)
        flat = (kk * g.tiles_v + rr) * g.tiles_u + cc
        slot = np.take(self._slot_of.reshape(-1), flat)
        # What each tile holds now: its slot's value, or the rest surface's; rows of
        # flat (N, 3) views, gathered by np.take (3x faster than indexing by 3 arrays).
        S = T + 1
        at = (slot.astype(np.int64) * S + lj) * S + li
        has = slot >= 0
        if has.all():  # every tile has its slot already: no rest value to look up
            now = np.take(self._store.reshape(-1, 3), at, axis=0)
        else:
            now = np.take(self.rest_normals.reshape(-1, 3), sj * (g.nu + 1) + si, axis=0)
            if has.any():
                now[has] = np.take(self._store.reshape(-1, 3), at[has], axis=0)
        ne = now != n
        diff = ne[:, 0] | ne[:, 1] | ne[:, 2]  # (5x faster than .any(axis=1) on 3 columns)
        if not diff.any():
            return 0
        changed = flat[diff]
        self._mark(changed, NORMALS)
        fresh = changed[slot[diff] < 0]
        if len(fresh):
            for x in np.unique(fresh).tolist():
                kr, c = divmod(x, g.tiles_u)
                self._new_slot((*divmod(kr, g.tiles_v), c))
            slot = np.take(self._slot_of.reshape(-1), flat)
            at = (slot.astype(np.int64) * S + lj) * S + li
        # rows as 12-byte items, the same bits copied (2x faster than a scatter of (N, 3) rows)
        row = np.dtype((np.void, 12))
        self._store.reshape(-1, 3).view(row)[at[diff], 0] = n[diff].view(row)[:, 0]
        return int(np.count_nonzero(diff))

    # -- top-layer displacement -----------------------------------------
    def set_displacement(self, vwindow: tuple[int, int, int, int], values: np.ndarray) -> int:
        """Set the top layer's displacement over a half-open vertex window."""
        j0, j1, i0, i1 = vwindow
        view = self.displacement[j0:j1, i0:i1]
        diff = view != values
        n = int(np.count_nonzero(diff))
        if n:
            view[...] = values
            jj, ii = np.nonzero(diff)
            rows, cols = self.grid.tiles_of_vertices(int(jj.min()) + j0, int(jj.max()) + j0 + 1,
                                                     int(ii.min()) + i0, int(ii.max()) + i0 + 1)
            for r in rows:
                for c in cols:
                    a0, a1, b0, b1 = self._tile_vertex_range(r, c)
                    if np.any(diff[max(a0 - j0, 0):max(a1 - j0, 0), max(b0 - i0, 0):max(b1 - i0, 0)]):
                        self._mark(np.array([r * self.grid.tiles_u + c]), POINTS)
        return n

    def top_heights_tile(self, r: int, c: int) -> np.ndarray:
        """((fh + 1), (fw + 1)) float64 — displaced top-layer heights of the ground's tile (r, c)."""
        j0, j1, i0, i1 = self._tile_vertex_range(*self._local(r, c))
        return self.rest[j0:j1, i0:i1] + self.displacement[j0:j1, i0:i1]

    def refined(self, r: int, c: int) -> bool:
        """Whether the ground's top-layer tile (r, c) is written refined (:mod:`.refine`)."""
        return self.fine is not None and self._local(r, c) in self.fine.refined

    # -- dirty tiles -----------------------------------------------------
    def mark_dirty(self, key: tuple[int, int, int], kinds) -> None:
        """Mark this state's (layer, row, column) tile changed in ``kinds`` (:mod:`.refine`)."""
        k, r, c = key
        flat = np.array([(k * self.grid.tiles_v + r) * self.grid.tiles_u + c], dtype=np.int64)
        for kind in kinds:
            self._mark(flat, kind)

    def changed(self, kind: str) -> np.ndarray:
        """(layers, tiles_v, tiles_u) bool — this state's tiles changed in ``kind`` since the
        last take (a view: read only)."""
        return self._dirty[kind]

    def outline_tile(self, layer: int, r: int, c: int) -> np.ndarray | None:
        """((fh + 1), (fw + 1), 2) float64 — the ground's tile (r, c) of ``layer``: its vertices'
        moves within the layer (outline 'contour', :mod:`.outline`), or None: on the grid."""
        return None if self.outline is None else self.outline.tile(layer, *self._local(r, c))

    def dirty_tiles(self, layer: int, kind: str) -> set[tuple[int, int]]:
        """This state's (row, column) of the tiles of ``layer`` changed in ``kind`` since the last take."""
        rr, cc = np.nonzero(self._dirty[kind][layer])
        return set(zip(rr.tolist(), cc.tolist()))

    def take_dirty(self) -> dict[tuple[int, int, int], set[str]]:
        """Tiles changed since the last call, as the ground's (layer, row, column), with what changed in each."""
        out: dict[tuple[int, int, int], set[str]] = {}
        if not self._marked:
            return out
        r0, c0 = self._r0, self._c0
        flags = self._dirty
        kinds = tuple(flags)
        g = self.grid
        marked = sum(len(m) for m in self._marked)
        if 8 * marked > flags[OPACITY].size:  # a small grid: a pass over its flags is cheaper
            at = np.flatnonzero(np.logical_or.reduce([flags[kind] for kind in kinds]))
        else:  # a large one: only the tiles flagged since the last call, so the cost follows the change
            at = np.unique(np.concatenate(self._marked))
        self._marked.clear()
        kk, rr, cc = np.unravel_index(at, (g.layers, g.tiles_v, g.tiles_u))
        # what changed in each tile as one bit per kind: its set is made from a table of them
        which = flags[kinds[0]].reshape(-1)[at].astype(np.intp)
        for bit, kind in enumerate(kinds[1:], 1):
            which |= flags[kind].reshape(-1)[at].astype(np.intp) << bit
        names = self._kind_sets
        for k, r, c, code in zip(kk.tolist(), (rr + r0).tolist(), (cc + c0).tolist(), which.tolist()):
            out[(k, r, c)] = set(names[code])
        for f in flags.values():
            f.reshape(-1)[at] = False
        return out
