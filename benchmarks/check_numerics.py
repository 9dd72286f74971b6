"""The whole reference set under each OpenBLAS kernel, compared bit for bit.

    python benchmarks/check_numerics.py [--kernels Haswell,SkylakeX,...] [--smoke] [CASE ...]

Run on purpose, not by the suite (about a minute per kernel on 2 cores). For
each kernel, a child process with ``OPENBLAS_CORETYPE`` set in it alone (and
``OPENBLAS_VERBOSE=2``) first reports the ``Core:`` line its OpenBLAS prints;
the line is checked against the kernel asked for, and a kernel this CPU cannot
run (OpenBLAS falls back, or the child fails) is skipped, saying so. Then
every case of ``tests/reference/make.py`` is baked with that kernel and
compared with ``tests/reference/baked`` as ``tests/test_reference.py`` compares them
(``usdlayer diff --rtol 0 --atol 0``, a sparse bake's cover set aside:
``tests.helpers.same_where_reached``).
Prints a table of cases by kernels (0: identical; a number: differing
values) and exits 1 when any bake differs. docs/numerics.md says why.
``--smoke``: one case (``ball_drop-mud``) under one kernel, the first of
``--kernels`` this CPU runs.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.reference import make as ref  # noqa: E402
from tests.helpers import same_where_reached  # noqa: E402

#: OPENBLAS_CORETYPE -> the Core: line that numpy 2.4's OpenBLAS 0.3.x prints
#: for it (a kernel may run another's code: Prescott runs Katmai's, Zen Haswell's)
KERNELS = {"Haswell": "Haswell", "SkylakeX": "SkylakeX", "Prescott": "Katmai",
           "Sandybridge": "Sandybridge", "Nehalem": "Nehalem", "Zen": "Haswell",
           "CooperLake": "SkylakeX"}
#: kernels whose Core: lines all differ
DEFAULT = ["Haswell", "SkylakeX", "Prescott", "Sandybridge", "Nehalem"]
SMOKE_CASE = "ball_drop-mud"


def core_line(kernel: str) -> tuple[str | None, str]:
    """The Core: name OpenBLAS reports in a child with this kernel set, and its output."""
    env = dict(os.environ, OPENBLAS_CORETYPE=kernel, OPENBLAS_VERBOSE="2")
    code = "import numpy as np; a = np.ones((64, 64)); print(float((a @ a)[0, 0]))"
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    out = r.stdout + r.stderr
    if r.returncode != 0:
        return None, out.strip().splitlines()[-1] if out.strip() else f"exit {r.returncode}"
    for line in out.splitlines():
        if line.startswith("Core:"):
            return line.split(":", 1)[1].strip(), out
    return None, out


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kernels", default=",".join(DEFAULT),
                    help=f"OPENBLAS_CORETYPE values, comma-separated (default {','.join(DEFAULT)}; "
                         f"known: {', '.join(KERNELS)})")
    ap.add_argument("cases", nargs="*", help=f"reference cases (default: all; with --smoke {SMOKE_CASE})")
    ap.add_argument("--smoke", action="store_true",
                    help="one case under one kernel (the first of --kernels this CPU runs): that it runs")
    a = ap.parse_args(argv)
    cases = a.cases or ([SMOKE_CASE] if a.smoke else list(ref.CASES))
    unknown = [c for c in cases if c not in ref.CASES]
    if unknown:
        ap.error(f"no reference case {unknown[0]!r}")
    print(f"default kernel here: {core_line('')[0] or 'unknown'}")
    table: dict[str, dict[str, int]] = {}
    for kernel in [k for k in a.kernels.split(",") if k]:
        if a.smoke and table:
            break  # one kernel
        core, out = core_line(kernel)
        want = KERNELS.get(kernel, kernel)
        if core is None:
            print(f"{kernel}: skipped: this CPU's OpenBLAS cannot run it ({out.strip()[-200:]})")
            continue
        if core != want:
            print(f"{kernel}: skipped: OpenBLAS runs {core!r} for it here, not {want!r} "
                  f"(the CPU lacks its instructions)")
            continue
        print(f"{kernel}: Core: {core}; baking {len(cases)} cases", flush=True)
        table[kernel] = {}
        with tempfile.TemporaryDirectory() as d:
            for name in cases:
                work = Path(d) / name
                work.mkdir()
                out_path = work / f"{name}.usdc"
                ref.bake_case(name, out_path, env={"OPENBLAS_CORETYPE": kernel})
                table[kernel][name] = len(same_where_reached(ref.BAKED / out_path.name, out_path))
    if not table:
        print("no kernel ran")
        return 1
    kernels = list(table)
    width = max(len(c) for c in cases)
    print()
    print(f"| {'case':<{width}} | " + " | ".join(f"{k} ({KERNELS.get(k, k)})" for k in kernels) + " |")
    print(f"|{'-' * (width + 2)}|" + "|".join("-" * (len(f"{k} ({KERNELS.get(k, k)})") + 2) for k in kernels) + "|")
    for name in cases:
        print(f"| {name:<{width}} | " + " | ".join(
            f"{'identical' if table[k][name] == 0 else str(table[k][name]) + ' differ':<{len(f'{k} ({KERNELS.get(k, k)})')}}"
            for k in kernels) + " |")
    bad = sum(v != 0 for k in kernels for v in table[k].values())
    print(f"\n{len(cases)} cases x {len(kernels)} kernels: "
          f"{'every bake identical to the reference' if not bad else f'{bad} bakes differ'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
