"""Region files of a split bake, read and merged (see :mod:`usd_layered_ground.baking.plan`).

A region file is a complete bake of one region's colliders whose ground prim
records, under ``layeredGround:region`` in its customData, the region
(``k``, ``n``), the split's ``plan`` fingerprint and the input's
``fingerprint``. :func:`merge_files` checks that every region file is of one
split of one bake of the input as it is now, copies each region's changed
tiles into a copy of the first one (a crate save then appends only them),
drops the records, and moves the result onto OUT through a partial file, so
OUT is never half-written.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

from pxr import Sdf, Tf

from ..errors import UsageError, WriteError, tf_reason
from ..files import atomic_write
from ..output.cover import define_cover_st
from ..output.rest_tiles import define_st
from ..usd import contract as C
from ..usd.stage_files import input_fingerprint, open_layer, open_stage

#: A crate merge saves (appends) once the region files it copied since its last
#: save hold this many bytes, so its memory stays bounded whatever the ground.
MERGE_SAVE_BYTES = 256 * 2**20

_REGION_NAME = re.compile(r"^(?P<stem>.+)\.region(?P<k>\d+)of(?P<n>\d+)(?P<suffix>\.[^.]+)$")


def region_record(layer: Sdf.Layer, path: Path) -> dict:
    """The region record of a region file; InputError when it has none."""
    prim = layer.GetPrimAtPath(C.GROUND_PATH)
    data = dict(prim.customData).get(C.CUSTOM_DATA_KEY, {}) if prim else {}
    record = data.get("region")
    if not record:
        raise UsageError(f"@{path}@ is no region file of a split bake (no {C.metadata_key('region')} "
                         f"customData on <{C.GROUND_PATH}>)")
    return dict(record)


def region_count(output: Path) -> int:
    """The N of the region files beside ``output`` (``out.regionKofN.usdc`` for ``out.usdc``); InputError
    when there are none, or files of several splits."""
    counts = set()
    for p in output.parent.iterdir() if output.parent.is_dir() else []:
        m = _REGION_NAME.match(p.name)
        if m and m["stem"] == output.stem and m["suffix"] == output.suffix:
            counts.add(int(m["n"]))
    if not counts:
        raise UsageError(f"cannot merge @{output}@: no region files beside it "
                         f"(@{output.stem}.regionKofN{output.suffix}@; bake them with --region K/N)")
    if len(counts) > 1:
        raise UsageError(f"cannot merge @{output}@: region files of several splits lie beside it "
                         f"(N = {', '.join(map(str, sorted(counts)))}); name one with --regions N")
    return counts.pop()


def _changed_tiles(layer: Sdf.Layer, bake: C.Bake) -> list[str]:
    """Paths of the tile specs of a region file that hold time samples: the tiles
    its colliders changed (variant specs of holes "both" included)."""
    holders = [C.layer_path(k) for k in range(bake.layers)]
    if bake.holes == "both":
        holders += [C.variant_tile_path(f, k, 0, 0).rsplit("/", 1)[0]
                    for f in C.HOLES_VARIANTS for k in range(bake.layers)]
    out = []
    for where in holders:
        spec = layer.GetPrimAtPath(where)
        for tile in spec.nameChildren if spec is not None else []:
            if any(layer.GetNumTimeSamplesForPath(p.path) for p in tile.properties):
                out.append(str(tile.path))
    return out


def merge_files(output: Path, paths: list[Path], n: int) -> None:
    """Merge region files ``paths`` (regions 1..n, in order) into ``output``.

    Each region file is released once its tiles are copied, and a crate
    output is saved (appended) whenever :data:`MERGE_SAVE_BYTES` of region
    files were copied since the last save, so the samples the merge holds in
    memory stay bounded whatever the ground.
    """
    records, tiles, versions, layers = [], [], [], []
    base_info = None
    for k, p in enumerate(paths, start=1):
        layer = open_layer(str(p))
        layers.append(layer if k > 1 else None)
        record = region_record(layer, p)
        if (record.get("k"), record.get("n")) != (k, n):
            raise UsageError(f"@{p}@ records region {record.get('k')} of {record.get('n')}, not {k} of {n}")
        bake = C.read_bake(layer, str(p))
        records.append(record)
        versions.append(bake.version)
        tiles.append(_changed_tiles(layer, bake))
        if k == 1:
            base_info = (list(layer.subLayerPaths), bake)
        del layer
    for p, r in zip(paths[1:], records[1:]):
        if any(r.get(key) != records[0].get(key) for key in ("plan", "fingerprint", "settings")):
            raise UsageError(f"@{p}@ is of another split or another bake than @{paths[0]}@ (its plan, "
                             f"input or parameters differ): bake every region again with the same input and parameters")
    sublayers, bake = base_info
    inp = paths[0].parent / sublayers[0] if sublayers else None
    if inp is None or not inp.exists():
        raise UsageError(f"cannot merge @{output}@: the input @{inp}@ its regions sublayer is missing")
    with Tf.DiagnosticTrap() as trap:
        now = input_fingerprint(open_stage(str(inp)))
        trap.Clear()
    if now != records[0].get("fingerprint"):
        raise UsageError(f"the region files of @{output}@ are stale: the input they sublayer changed "
                         f"since they were baked; bake every region again")
    for p, v in zip(paths[1:], versions[1:]):  # tile frames differ between contract versions (v4)
        if v != bake.version:
            raise UsageError(f"@{p}@ is a bake of contract v{v}, @{paths[0]}@ of v{bake.version}: bake every "
                             f"region again with one usdlayer")
    owner: dict[str, Path] = {}
    for p, got in zip(paths, tiles):
        for tile in got:
            if tile in owner:
                raise UsageError(f"regions @{owner[tile].name}@ and @{p.name}@ both change <{tile}>: "
                                 f"they are not of one split")
            owner[tile] = p
    partial = output.with_name(f"{output.stem}.partial{output.suffix}")
    try:
        if os.path.lexists(partial):
            partial.unlink()
        with atomic_write(output, temp=partial):
            # The first region's file as it is, then the others' tiles added: a
            # crate save appends what changed, so the merge costs what the other
            # regions wrote, not the whole layout again.
            shutil.copyfile(paths[0], partial)
            cached = Sdf.Layer.Find(str(partial)) is not None  # an earlier merge's, in this process
            out = Sdf.Layer.FindOrOpen(str(partial))
            if out is not None and cached:
                out.Reload(force=True)
            if out is None:
                raise WriteError(f"cannot open @{partial}@")
            crate = output.suffix.lower() in (".usdc", ".usd")
            unsaved = 0
            # A region's layer is released only after the save that holds its tiles.
            # The copied samples are zero-copy arrays in the region file's mapping
            # until a crate save reads them back from the output; a region layer
            # released before that copies every one of its pages into private memory
            # first (USD detaches outstanding arrays), which made half of a W5
            # merge's time, in the kernel.
            copied: list[Sdf.Layer] = []
            for i, (p, got) in enumerate(zip(paths[1:], tiles[1:]), start=1):
                layer, layers[i] = layers[i], None
                for tile in got:
                    Sdf.CreatePrimInLayer(out, tile)
                    if not Sdf.CopySpec(layer, tile, out, tile):
                        raise WriteError(f"cannot copy <{tile}> from @{p}@ into @{partial}@")
                copied.append(layer)
                del layer
                unsaved += p.stat().st_size
                # appended: they leave memory
                if crate and unsaved >= MERGE_SAVE_BYTES and i < len(paths) - 1:
                    if not out.Save():
                        raise WriteError(f"cannot save @{partial}@")
                    copied.clear()
                    unsaved = 0
            uvs = out.GetAttributeAtPath(f"{C.GROUND_PATH}.{C.param_attr('uvs')}")
            if uvs is not None and uvs.default:  # region files leave the ground-wide UVs to the merge
                define_st(out, bake.grid)
                if bake.cover is not None:  # (a sparse layout's: contract v7)
                    define_cover_st(out, bake.grid, bake.cover.reached, bake.cover.form)
            prim = out.GetPrimAtPath(C.GROUND_PATH)
            data = dict(prim.customData)
            inner = dict(data.get(C.CUSTOM_DATA_KEY, {}))
            inner.pop("region", None)
            data[C.CUSTOM_DATA_KEY] = inner
            prim.customData = data
            if not out.Save():
                raise WriteError(f"cannot save @{partial}@")
            copied.clear()  # saved: the output holds its samples (text output: copies of them)
    except OSError as exc:
        raise WriteError(f"cannot write @{output}@: {exc.strerror or exc}") from None
    except Tf.ErrorException as exc:
        raise WriteError(f"cannot write @{output}@: {tf_reason(exc)}") from None
