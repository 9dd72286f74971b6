"""Every bake of the reference set (tests/reference/make.py), made before the
redesign of the code, is reproduced bit for bit: ``usdlayer diff --rtol 0
--atol 0`` finds no difference."""

from __future__ import annotations

import pytest

from tests.reference import make as ref
from usd_layered_ground.tools.diff import diff_files


@pytest.mark.parametrize("name", list(ref.CASES))
def test_bake_is_identical_to_the_reference(tmp_path, name):
    out = tmp_path / f"{name}.usdc"
    ref.bake_case(name, out)
    d = diff_files(str(ref.BAKED / out.name), str(out), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)
