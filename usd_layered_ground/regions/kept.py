"""A finished region file, kept: a region task run again bakes nothing again.

A farm retries a task whose machine it lost, and a ``--workers`` bake
stopped by Ctrl-C is run again as the same command. A region file that is
already there, finished, with the record this very task would write (the
region, the split's plan, the input's fingerprint and the settings' digest:
:func:`..baking.plan.record`), and with its report beside it, is the result this
task would bake again bit for bit, so it is kept. Any difference (another
input, other parameters, another split, another usdlayer) bakes the region
again, as does ``--restart``.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..baking import plan as region_plan
from ..baking.checkpoint import Session
from ..baking.report import region_report_path
from ..errors import LayeredGroundError


def finished_region(baker) -> dict | None:
    """The head of the region report (its JSON, frames left out) of ``baker``'s region file
    when that file is a finished bake of this very region task; None otherwise."""
    from ..usd.stage_files import open_layer
    from .files import region_record

    request = baker.request
    out = Path(request.output)
    report = region_report_path(out)
    if baker.region_record is None or request.restart or not out.is_file() or not report.is_file():
        return None
    try:
        stored = region_record(open_layer(str(out)), out)
        head = json.loads(report.read_text(encoding="utf-8"))
    except (LayeredGroundError, OSError, ValueError):
        return None  # not a region file, or damaged: baked again
    session = Session(baker.input, baker.state, None, output=request.output,
                      skip_bad_frames=request.skip_bad_frames)
    expected = region_plan.record(baker.region_record, session)
    if {key: stored.get(key) for key in expected} != expected:
        return None
    region = head.get("region") or {}
    if (region.get("k"), region.get("n"), region.get("plan")) != \
            (expected["k"], expected["n"], expected["plan"]):
        return None  # a report of another task's region file
    head.pop("frames", None)
    return head
