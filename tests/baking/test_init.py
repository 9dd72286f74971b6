"""``usdlayer init`` reads the input as a bake does, without allocating the grid."""

from __future__ import annotations

from pxr import Usd

from samples import authoring as A
from tests.helpers import cli


def test_init_on_a_ground_too_large_to_bake_here_writes_with_one_warning(tmp_path):
    """100 m at 1 mm is 1e10 faces: far past this machine, yet init only authors overrides."""
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), up="Z", start=1, end=4)
    A.add_ground(st, "/World/Ground", size=(100.0, 100.0))
    A.add_sphere(st, "/World/Ball", 0.3, [(1, (0.0, 0.0, 0.5)), (4, (0.0, 0.0, 0.0))])
    st.Save()
    (tmp_path / "p.toml").write_text('cell_size = "1mm"\nlayer_count = 8\n')
    out = tmp_path / "shot.usda"
    code, err = cli("init", str(inp), str(out), "--params", str(tmp_path / "p.toml"))
    assert code == 0, err
    warnings = [line for line in err.splitlines() if line.startswith("usdlayer: warning:")]
    assert len(warnings) == 1, err
    assert "100000 x 100000-face, 8-layer ground would need about" in warnings[0] and "GiB" in warnings[0]
    stage = Usd.Stage.Open(str(out))
    ground = stage.GetPrimAtPath("/World/Ground")
    assert ground.GetAttribute("layeredGround:cellSize").Get() == 0.001
    assert ground.GetAttribute("layeredGround:layerCount").Get() == 8
    # A bake of it is refused before anything is allocated, with the same estimate.
    code, err = cli("bake", str(out), str(tmp_path / "o.usdc"))
    assert code == 2 and "GiB, over the limit of" in err


def test_init_authors_a_parameter_file_s_relative_image_path_from_out_s_folder(tmp_path, monkeypatch):
    """hf.toml names maps/h.exr beside itself; init run from elsewhere into another folder
    authors the path USD resolves from OUT's layer to that same image."""
    import numpy as np
    import OpenImageIO as oiio

    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), up="Z", start=1, end=4)
    A.add_ground(st, "/World/Ground", size=(2.0, 2.0))
    A.add_sphere(st, "/World/Ball", 0.2, [(1, (0.0, 0.0, 0.8)), (4, (0.0, 0.0, 0.1))])
    st.Save()
    (tmp_path / "maps").mkdir()
    img = tmp_path / "maps" / "h.exr"
    out_img = oiio.ImageOutput.create(str(img))
    assert out_img.open(str(img), oiio.ImageSpec(5, 5, 1, oiio.FLOAT))
    assert out_img.write_image(np.full((5, 5, 1), 0.1, np.float32)) and out_img.close()
    (tmp_path / "hf.toml").write_text('rest_surface = "heightField"\nrest_height_field = "maps/h.exr"\n'
                                      'cell_size = 0.5\n')
    for d in ("sub", "shots", "shots/a"):
        (tmp_path / d).mkdir()
    monkeypatch.chdir(tmp_path / "sub")
    code, err = cli("init", "../in.usda", "../shots/a/shot.usda", "--params", "../hf.toml")
    assert code == 0, err
    stage = Usd.Stage.Open(str(tmp_path / "shots" / "a" / "shot.usda"))
    attr = stage.GetPrimAtPath("/World/Ground").GetAttribute("layeredGround:restHeightField")
    assert attr.Get().path == "../../maps/h.exr"
    assert attr.Get().resolvedPath == str(img)
