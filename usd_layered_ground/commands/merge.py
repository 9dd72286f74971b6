"""``usdlayer merge``: put the region files of a split bake together into OUT."""

from __future__ import annotations

import argparse

from . import HELP


def add_parser(sub) -> None:
    m = sub.add_parser(
        "merge", help=HELP["merge"],
        description="Merge the region files that 'usdlayer bake IN OUT --region K/N' wrote beside OUT "
                    "(OUT's name with .regionKofN before its extension: out.region1of4.usdc, ... for "
                    "out.usdc) into OUT: the values of a bake of the whole ground, sample for sample "
                    "(usdlayer diff --rtol 0 --atol 0 finds nothing). "
                    "Refused, in one line naming them, when a region file is missing, unfinished, "
                    "of another split or bake, or stale (its input changed since).",
        epilog="example, on any farm scheduler:\n"
               "  for k in 1 2 3 4; do usdlayer bake shot.usda out.usdc --region $k/4; done   # 4 tasks\n"
               "  usdlayer merge out.usdc                                                   # then this",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    m.add_argument("output", metavar="OUT", help="the bake to write; its region files lie beside it")
    m.add_argument("--regions", metavar="N", type=int,
                   help="the split's region count (default: the one the region files name)")
    m.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    m.add_argument("--keep", action="store_true", help="keep the region files and their reports "
                                                       "(default: remove them)")
    m.add_argument("--report", metavar="FILE.json",
                   help="also merge the reports the region tasks wrote beside their files "
                        "(the region file's name + .report.json: out.region1of4.usdc.report.json) into the report of the whole bake, as "
                        "'bake --report' writes it")
    m.add_argument("-q", "--quiet", action="store_true", help="no summary line")
    m.add_argument("-v", "--verbose", action="store_true", help="tracebacks on failure")


def run(a: argparse.Namespace) -> int:
    from ..baking.report import check_report_path
    from ..regions import dask as farm

    if a.report:
        check_report_path(a.report, input=None, output=a.output)
    used = farm.merge_with_report(a.output, a.regions, overwrite=a.overwrite, report=a.report, keep=a.keep)
    if not a.quiet:
        a.console.say(f"usdlayer: wrote @{a.output}@ from {len(used)} region file(s)"
                      + ("" if a.keep else "; removed them"))
    return 0
