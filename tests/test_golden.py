"""End-to-end goldens: each sample baked now equals its golden bake.

A golden guards against regressions; it proves nothing about correctness
(the oracle tests do that). Regenerate with ``python -m tests.goldens``.
"""

from __future__ import annotations

import pytest

from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.tools.validate import validate_file

from .goldens import ATOL, GOLDEN, GOLDEN_NAMES, RTOL, bake_sample


@pytest.mark.parametrize("name", GOLDEN_NAMES)
def test_sample_matches_golden(name, tmp_path):
    out = tmp_path / f"{name}.usdc"
    if name.startswith("xing"):
        # At the goldens' coarse 5 cm cells no face centre falls inside the thin
        # twig (2.5 cm at the surface), so the bake says it leaves no imprint.
        with pytest.warns(UserWarning, match=r"</World/Twig> never touched the ground"):
            bake_sample(name, out)
    else:
        bake_sample(name, out)
    assert validate_file(str(out)) == [], "every bake the tool makes is valid"
    result = diff_files(str(GOLDEN / f"{name}.usdc"), str(out), rtol=RTOL, atol=ATOL, limit=10)
    assert result.count == 0, "\n".join(result.lines)
