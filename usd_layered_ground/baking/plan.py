"""A bake split into regions that bake apart and merge into the serial result.

Every step of a bake is local: a collider changes the ground only within its
*reach*, the vertex window of its ground bound grown by the rings, the filter
and the rim (``RuleParams.margin + 2`` faces, the window
:func:`..core.step.step` gives each collider). Two colliders whose reaches
never share a tile over the whole frame range, sub-steps included, never
change a common tile and never see each other's changes, so they bake apart
to the very same samples.

:func:`plan` bounds every collider at every frame it takes part in (not keyed
off, not invisible) and at the midpoint of each frame step between two such,
cheaply (:meth:`..shot.gprims.ColliderGprim.reach_bounds`: a box around its
pose, a mesh never posed; its reach there, grown by the distance its bound
moves in a step, covers its sub-steps), takes the tiles each one's reach touches, and
joins colliders that share a tile, transitively, into *groups*. The groups
go to ``n`` regions by recursive bisection, near ones together, balanced by cost (faces of
reach summed over the frames). The plan depends on the input and the
parameters alone, so every task computes the same one.

Region ``k`` of ``n`` is a bake of its groups' colliders into
:func:`region_path` (OUT's name with ``.regionKofN`` before its extension: ``out.region2of4.usdc`` for
``out.usdc``); it resumes like any bake.
Its tiles are disjoint from every other region's, so :func:`merge` puts the
regions together by copying each one's changed tiles into the first one's
layer, which is then the serial bake. Conserve mode balances each collider's
volume on its own (:mod:`..core.rules`), so it splits like the rest.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.grid import Grid
from ..errors import ColliderFrameError, UsageError

#: Key of a region file's record in its ground prim's ``layeredGround`` customData.
REGION_KEY = "region"


@dataclass
class Group:
    """Colliders whose reaches share tiles, and the tiles they touch."""

    colliders: list[str]
    tiles: set[tuple[int, int]] = field(default_factory=set)
    cost: float = 0.0


@dataclass
class Plan:
    """The split of a bake into ``n`` regions."""

    n: int
    groups: list[Group]
    region_of: list[int]  #: the region (0-based) of each group
    fingerprint: str  #: of the grouping: equal plans have equal fingerprints

    def colliders(self, k: int) -> list[str]:
        """The colliders of region ``k`` (1-based), in name order."""
        return sorted(c for g, r in zip(self.groups, self.region_of) if r == k - 1 for c in g.colliders)

    def tiles(self, k: int) -> set[tuple[int, int]]:
        return {t for g, r in zip(self.groups, self.region_of) if r == k - 1 for t in g.tiles}

    def cost(self, k: int) -> float:
        return sum(g.cost for g, r in zip(self.groups, self.region_of) if r == k - 1)

    def reached(self, grid: Grid) -> np.ndarray:
        """(tiles_v, tiles_u) bool — the tiles any collider reaches over the shot, in every
        region: a sparse layout's full tiles (contract v7), the same for any region count."""
        mask = np.zeros((grid.tiles_v, grid.tiles_u), dtype=bool)
        for g in self.groups:
            if g.tiles:
                rows, cols = zip(*g.tiles)
                mask[list(rows), list(cols)] = True
        return mask

    def window(self, grid: Grid, k: int) -> Grid:
        """The window of ``grid`` a region ``k`` bake allocates: the rectangle
        of whole tiles around its tiles (the first tile for a region with none)."""
        tiles = self.tiles(k)
        if not tiles:
            return grid.window(0, 1, 0, 1)
        rows, cols = [t[0] for t in tiles], [t[1] for t in tiles]
        return grid.window(min(rows), max(rows) + 1, min(cols), max(cols) + 1)


def parse_region(text: str) -> tuple[int, int]:
    """``"2/4"`` -> (2, 4); UsageError unless 1 <= K <= N."""
    try:
        k, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise UsageError(f"--region {text}: give K/N, region K of an N-region split (e.g. 2/4)") from None
    if not 1 <= k <= n:
        raise UsageError(f"--region {text}: K must be 1 to N (here N = {n})")
    return k, n


def region_path(output: str | os.PathLike, k: int, n: int) -> Path:
    """Where region k of n of a bake into ``output`` is written: beside it."""
    out = Path(output)
    return out.with_name(f"{out.stem}.region{k}of{n}{out.suffix}")


def _reach(grid: Grid, bounds, grow: int) -> tuple[int, int, int, int] | None:
    """The vertex window of a ground-frame box (lo, hi), grown by ``grow`` faces, or None off the grid."""
    (lo, hi) = bounds
    fw = grid.face_window(lo[0], lo[1], hi[0], hi[1], grow=grow)
    return None if fw is None else (fw[0], fw[1] + 1, fw[2], fw[3] + 1)


def _tiles_of(grid: Grid, win: tuple[int, int, int, int]) -> set[tuple[int, int]]:
    """Tiles holding any vertex of a half-open vertex window (a vertex on a seam is in both)."""
    j0, j1, i0, i1 = win
    t = grid.tile
    rows = range(max(0, (j0 - 1) // t), min(grid.tiles_v - 1, (j1 - 1) // t) + 1)
    cols = range(max(0, (i0 - 1) // t), min(grid.tiles_u - 1, (i1 - 1) // t) + 1)
    return {(r, c) for r in rows for c in cols}


def plan(grid: Grid, frames: list[float], colliders, margin: int, n: int, settle_reach: int = 0) -> Plan:
    """Group the colliders (sources with ``path``, ``enabled_at(t)`` and ``pose(t)``) and split them into n regions.

    settle_reach : faces settling reaches beyond a collider's rules window
        (:func:`..core.settle.settle_reach`); with settling, the reach grows by
        it and one face, and colliders whose tiles touch (not only share a
        tile) are joined, since settling moves matter across a tile seam.
    """
    reach: dict[str, set[tuple[int, int]]] = {}
    cost: dict[str, float] = {}
    for src in colliders:
        tiles, area, before = set(), 0.0, None
        # A frame where it is off (keyed, or invisible) reaches nothing, nor does the step to it.
        on = [src.enabled_at(t) for t in frames]
        times = [x for i, t in enumerate(frames)
                 for x in (((frames[i - 1] + t) / 2, on[i - 1] and on[i]), (t, on[i]))][1:]
        for t, ok in times:
            if not ok:
                before = None
                continue
            try:
                bounds = src.reach_bounds(t)  # a box around its pose, without posing a mesh
            except ColliderFrameError:
                before = None
                continue  # a bad frame poses nothing (the bake says so)
            step = 0
            if before is not None:
                (lo0, hi0), (lo1, hi1) = before, bounds
                moved = float(np.max(np.abs(np.concatenate([lo1 - lo0, hi1 - hi0]))))
                step = math.ceil(moved / min(grid.du, grid.dv)) if math.isfinite(moved) else 0
            win = _reach(grid, bounds, margin + 2 + step + 1 + (settle_reach + 1 if settle_reach else 0))
            if win is not None:
                tiles |= _tiles_of(grid, win)
                area += (win[1] - win[0]) * (win[3] - win[2])
            before = bounds
        reach[src.path], cost[src.path] = tiles, area
    # Colliders sharing a tile, transitively: union-find over tiles.
    parent = {p: p for p in reach}

    def find(p: str) -> str:
        while parent[p] != p:
            parent[p] = parent[parent[p]]
            p = parent[p]
        return p

    owner: dict[tuple[int, int], str] = {}
    for p in sorted(reach):
        near = reach[p]
        if settle_reach:  # tiles that touch count as shared
            near = {(r + a, c + b) for r, c in near for a in (-1, 0, 1) for b in (-1, 0, 1)}
        for tile in sorted(near):
            if tile in owner:
                a, b = find(owner[tile]), find(p)
                if a != b:
                    parent[max(a, b)] = min(a, b)
            else:
                owner[tile] = p
    by_root: dict[str, Group] = {}
    for p in sorted(reach):
        g = by_root.setdefault(find(p), Group([]))
        g.colliders.append(p)
        g.tiles |= reach[p]
        g.cost += cost[p]
    groups = sorted(by_root.values(), key=lambda g: g.colliders[0])
    region_of = [0] * len(groups)
    _bisect(groups, list(range(len(groups))), 0, n, region_of)
    text = json.dumps([[g.colliders, sorted(g.tiles), r] for g, r in zip(groups, region_of)])
    return Plan(n, groups, region_of, hashlib.blake2b(text.encode(), digest_size=12).hexdigest())


def _bisect(groups: list[Group], members: list[int], first: int, n: int, region_of: list[int]) -> None:
    """Give the groups ``members`` to regions ``first .. first + n - 1``, near ones together.

    Recursive bisection: the groups are ordered along the longer side of the
    tiles they span (by the centre of their tiles), and cut where the cost
    on either side best matches the regions it gets (n // 2 and the rest), so
    each region's tiles stay in a compact rectangle, the window its bake
    allocates (:meth:`Plan.window`).
    """
    if n == 1 or len(members) <= 1:
        for m in members:
            region_of[m] = first
        return
    centre = {m: np.mean(sorted(groups[m].tiles), axis=0) if groups[m].tiles else np.zeros(2) for m in members}
    span = np.ptp(np.array([centre[m] for m in members]), axis=0)
    axis = 0 if span[0] >= span[1] else 1
    members = sorted(members, key=lambda m: (float(centre[m][axis]), float(centre[m][1 - axis]),
                                             groups[m].colliders[0]))
    n1 = n // 2
    costs = [max(groups[m].cost, 1.0) for m in members]
    total, left, best, cut = sum(costs), 0.0, math.inf, 1
    for i in range(1, len(members)):  # the cut whose busier side has the least cost per region
        left += costs[i - 1]
        worst = max(left / n1, (total - left) / (n - n1))
        if worst < best:
            best, cut = worst, i
    _bisect(groups, members[:cut], first, n1, region_of)
    _bisect(groups, members[cut:], first + n1, n - n1, region_of)


#: A ground whose state holds at least this many cells (faces x layers) bakes over
#: the window its colliders reach alone (:func:`reach_window`): 2048 x 2048 x 16.
LARGE_GROUND_CELLS = 1 << 26
#: Past this many tiles a ground's plan is not made for its serial bake (its layout
#: alone would not fit: the memory check refuses it, naming the estimate).
MAX_PLAN_TILES = 1 << 20


def whole_plan(bake_input, params) -> Plan | None:
    """The one-region plan of a serial bake: where its colliders reach (its layout's
    tiles, :meth:`Plan.reached`); None past MAX_PLAN_TILES tiles (such a layout is refused
    anyway)."""
    g = bake_input.grid
    if g.tiles_u * g.tiles_v > MAX_PLAN_TILES:
        return None
    return region_colliders(bake_input, params, 1, 1)[0]


def reach_window(bake_input, split: Plan | None) -> Grid:
    """The window of the ground a serial bake's state covers: the whole ground, or on a
    large one the rectangle of tiles its colliders reach over the shot (the plan of a
    one-region split), so its memory and set-up follow the colliders, not the ground."""
    g = bake_input.grid
    if g.nu * g.nv * g.layers < LARGE_GROUND_CELLS or not bake_input.colliders or split is None:
        return g
    return split.window(g, 1)


def region_colliders(bake_input, params, k: int, n: int, given: Plan | None = None) -> tuple[Plan, list]:
    """The split of a bake's input into n regions, and region k's colliders (sources).

    given : the split, made already from the same input and parameters (a Dask client
        makes it once for all its region tasks, while its cluster starts)."""
    from ..core.rule_params import RuleParams
    from ..core.settle import settle_reach
    from ..params.keyed import at_time

    g = bake_input.grid
    if params.refine > 1 and n > 1:  # a refined tile's written surface reads the fine top layer around it
        raise UsageError(f"--region {k}/{n}: a refined bake (refine {params.refine}) bakes whole; "
                         f"bake without --region, --workers and --scheduler, or with --refine 1")
    rp = RuleParams.from_params(at_time(params, bake_input.frames[0]), g)  # the margin: ring count, filters
    split = given if given is not None and given.n == n else \
        plan(g, bake_input.frames, bake_input.colliders, rp.margin, n, settle_reach(g, rp))
    keep = set(split.colliders(k))
    return split, [c for c in bake_input.colliders if c.path in keep]


def record(region: dict, session) -> dict:
    """A region file's record: the region, and what every region of one bake
    shares, the input's fingerprint and a digest of the settings but the colliders."""
    shared = {key: v for key, v in session.settings.items() if key not in ("colliders", "region")}
    digest = hashlib.blake2b(json.dumps(shared, sort_keys=True).encode(), digest_size=12).hexdigest()
    return dict(region, fingerprint=session.fingerprint, settings=digest)
