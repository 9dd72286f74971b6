"""Every bake of the reference set (tests/reference/make.py), made before the
redesign of the code, is reproduced bit for bit: ``usdlayer diff --rtol 0
--atol 0`` finds no difference but in the parameters' documentation text. A bake that now takes the sparse layout
(contract v7: some tile out of every collider's reach) is the reference, made in
the dense layout, but for the layouts' own difference: every tile the colliders
reach holds the very same specs and samples, and every other tile reads as the
reference's rest tile through the cover (:func:`tests.helpers.same_where_reached`)."""

from __future__ import annotations

import pytest

from tests.helpers import same_where_reached
from tests.reference import make as ref


@pytest.mark.parametrize("name", list(ref.CASES))
def test_bake_is_identical_to_the_reference(tmp_path, name):
    out = tmp_path / f"{name}.usdc"
    ref.bake_case(name, out)
    lines = same_where_reached(ref.BAKED / out.name, out)
    assert not lines, "\n".join(lines[:10])
