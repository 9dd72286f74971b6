"""The mesh-collider references, and W1's, bake to the same bits whatever the
numeric libraries do on this machine: OpenBLAS on one thread or two, numpy with
its SIMD dispatch on or off (``core/fixed.py`` says why they could differ).

Each setting is made in the bake's process alone; the suite's own process,
and the machine's ``OPENBLAS_CORETYPE`` or ``OPENBLAS_L2_SIZE`` if it sets them,
are left as they are. Every OpenBLAS kernel in turn is ``benchmarks/check_numerics.py``'s,
run on purpose: a kernel is chosen by ``OPENBLAS_CORETYPE``, which the suite does not touch.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.reference import make as ref
from tests.helpers import same_where_reached

CASES = ["yup-cm-rigid-mesh", "w3-small", "w1-small", "yup-cm-rigid-mesh-contour", "w1-small-contour"]


def _dispatch_on() -> list[str]:
    """numpy's dispatch groups this CPU runs: the ones to turn off."""
    from numpy._core import _multiarray_umath as um

    return [g for g in um.__cpu_dispatch__ if um.__cpu_features__.get(g)]


def _features_in_child(env: dict[str, str]) -> dict[str, bool]:
    code = ("import json; from numpy._core import _multiarray_umath as um; "
            "print(json.dumps({g: bool(um.__cpu_features__.get(g)) for g in um.__cpu_dispatch__}))")
    r = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, **env),
                       capture_output=True, text=True, check=True)
    return json.loads(r.stdout)


#: Each setting moves two things away from the suite's own: OpenBLAS's threads (1 or 2) and
#: numpy's SIMD dispatch (off, or on), so two bakes a case cover every one of them.
SETTINGS = {
    "openblas-1-thread-numpy-dispatch-off": {"OPENBLAS_NUM_THREADS": "1",
                                             "NPY_DISABLE_CPU_FEATURES": " ".join(_dispatch_on())},
    "openblas-2-threads": {"OPENBLAS_NUM_THREADS": "2"},
}


def test_the_dispatch_setting_turns_every_group_off():
    on = _dispatch_on()
    seen = _features_in_child(SETTINGS["openblas-1-thread-numpy-dispatch-off"])
    assert not any(seen[g] for g in on), f"still on: {[g for g in on if seen[g]]}"


@pytest.mark.parametrize("setting", list(SETTINGS))
@pytest.mark.parametrize("name", CASES)
def test_reference_is_the_same_bits_under(tmp_path, name, setting):
    out = tmp_path / f"{name}.usdc"
    ref.bake_case(name, out, env=SETTINGS[setting])
    lines = same_where_reached(ref.BAKED / out.name, out)  # diff --rtol 0 --atol 0, a cover set aside
    assert not lines, "\n".join(lines[:10])
