"""Refusals of the file a command writes: an OUT that is a directory is said at once, and an
OUT that exists is refused in the caller's own words (--overwrite, or overwrite=True)."""

from __future__ import annotations

import pytest

from usd_layered_ground import api
from usd_layered_ground.errors import UsageError

from ..helpers import FAST, cli, one_error_line


@pytest.mark.parametrize("overwrite", [[], ["--overwrite"]])
def test_an_out_that_is_a_directory_is_said_at_once(sample, tmp_path, overwrite):
    inp = sample("ball_drop")
    (tmp_path / "d.usdc").mkdir()
    (tmp_path / "r.json").mkdir()
    (tmp_path / "img.png").mkdir()
    cases = [("bake", inp, tmp_path / "d.usdc", *FAST),
             ("init", inp, tmp_path / "d.usdc"),
             ("merge", tmp_path / "d.usdc"),  # no region file beside it either
             ("bake", inp, tmp_path / "o.usdc", "--report", tmp_path / "r.json", *FAST),
             ("merge", tmp_path / "m.usdc", "--report", tmp_path / "r.json")]
    for case in cases:
        code, err = cli(*case, *overwrite)
        assert code == 2, (case, err)
        line = one_error_line(err)
        assert "is a directory" in line and "exists" not in line, (case, line)
        assert ("d.usdc@" in line) or ("r.json@" in line), (case, line)
    assert not (tmp_path / "o.usdc").exists()
    bake = tmp_path / "b.usdc"
    assert cli("bake", inp, bake, *FAST)[0] == 0
    code, err = cli("preview", bake, "--frame", "1", "--top", "-o", tmp_path / "img.png")
    assert code == 2 and "img.png@ is a directory" in one_error_line(err), err


def test_an_existing_out_is_refused_in_the_callers_own_words(sample, tmp_path):
    inp = sample("ball_drop")
    out = tmp_path / "o.usdc"
    assert cli("bake", inp, out, *FAST)[0] == 0
    for case in [("bake", inp, out, *FAST), ("init", inp, out), ("merge", out),
                 ("maps", out, "-o", tmp_path)]:
        if case[0] == "maps":
            assert cli("maps", out, "-o", tmp_path, "--frames", "1:1")[0] == 0
            case = (*case, "--frames", "1:1")
        code, err = cli(*case)
        line = one_error_line(err)
        assert code == 2 and "exists" in line and "pass --overwrite to replace" in line, (case, line)
        assert "overwrite=True" not in line, line
    with pytest.raises(UsageError) as got:
        api.bake(inp, out, cell_size=0.1, layer_count=3, tile_size=8)
    assert str(got.value).endswith("o.usdc@ exists; pass overwrite=True to replace it"), got.value
    assert "--overwrite" not in str(got.value)
    from usd_layered_ground.tools.maps import write_maps

    with pytest.raises(UsageError, match=r"exists; pass overwrite=True to replace them$"):
        write_maps(str(out), str(tmp_path), frames=(1, 1))
