"""The Python API: the same bakes as the command line, the same exceptions, and
no process state touched, so it runs in a worker thread or a DCC's Python."""

from __future__ import annotations

import logging
import signal
import subprocess
import sys
import threading
import warnings

import pytest

import usd_layered_ground as lg
from usd_layered_ground.cli import main
from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.errors import InputError, LayeredGroundError, ParameterError, RenamedWarning, UsageError
from tests.conftest import ROOT

SMALL = {"cell_size": 0.1, "layer_count": 3, "tile_size": 8}


def test_api_bake_equals_the_command_line_bake(sample, tmp_path):
    inp = sample("ball_drop")
    a, b = tmp_path / "api.usdc", tmp_path / "cli.usdc"
    report = lg.bake(inp, a, **SMALL)
    assert isinstance(report, lg.BakeReport) and report.carved_faces > 0 and len(report.frames) == 36
    assert main(["bake", str(inp), str(b), "--cell-size", "0.1", "--layer-count", "3", "--tile-size", "8", "-q"]) == 0
    d = diff_files(str(a), str(b), rtol=0, atol=0)
    assert d.count == 0, d.lines


def test_keywords_rank_where_flags_rank(sample, tmp_path):
    """Above a parameter file and the ground's authored layeredGround:* values, as flags are."""
    inp = sample("ball_drop")  # its ground authors layerCount = 16
    (tmp_path / "p.toml").write_text("layer_count = 9\nblend_fraction = 0.25\n")
    got = lg.read_input(inp, params_file=tmp_path / "p.toml", layer_count=5)
    assert got.params.layer_count == 5 and got.params.origin["layer_count"] == "keyword layer_count"
    assert got.params.blend_fraction == 0.25  # the file's, where nothing stronger gives it
    assert got.merged.cell_size is None and got.params.cell_size == pytest.approx(2.0 / 128)
    assert got.ground.path == "/World/Ground" and [c.path for c in got.colliders] == ["/World/Ball"]
    assert got.frames[0] == 1.0 and got.frames[-1] == 36.0
    with pytest.warns(RenamedWarning, match=r"keyword: layers is deprecated, use layer_count "
                                            r"\(layeredGround:layerCount\)") as caught:
        got = lg.read_input(inp, layers=7)  # the old spelling: the same parameter, with a warning
    assert got.params.layer_count == 7 and got.params.origin["layer_count"] == "keyword layers"
    assert [w.filename for w in caught] == [__file__]  # the warning names the line that spelled it


def test_api_errors_are_the_cli_exception_tree(sample, tmp_path):
    with pytest.raises(InputError) as e:
        lg.bake(tmp_path / "missing.usda", tmp_path / "o.usdc")
    assert e.value.exit_code == 1 and "no such file" in str(e.value)
    with pytest.raises(ParameterError) as e:
        lg.bake(sample("ball_drop"), tmp_path / "o.usdc", layer_count=0)
    assert e.value.exit_code == 2 and "keyword layer_count" in str(e.value)
    with pytest.raises(UsageError):
        lg.bake(sample("ball_drop"), tmp_path / "o.usdc", no_such_parameter=1)
    assert issubclass(UsageError, LayeredGroundError)
    assert not (tmp_path / "o.usdc").exists() and not (tmp_path / "o.partial.usdc").exists()


def _process_state():
    return (warnings.showwarning, [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM,
                                                                 signal.SIGPIPE)],
            list(logging.getLogger().handlers), logging.getLogger().level)


def test_a_bake_in_a_worker_thread_leaves_process_state_alone(sample, tmp_path):
    """As a Dask worker thread would run it: no signal handler, warning hook or logging set up."""
    before = _process_state()
    box = {}

    def work():
        try:
            with warnings.catch_warnings(record=True) as seen:
                warnings.simplefilter("always")
                box["report"] = lg.bake(sample("ball_drop"), tmp_path / "t.usdc", **SMALL)
            box["warnings"] = seen
        except BaseException as exc:  # pragma: no cover - shown by the assertion below
            box["error"] = exc

    t = threading.Thread(target=work)
    t.start()
    t.join()
    assert "error" not in box, box.get("error")
    assert box["report"].carved_faces > 0
    assert _process_state() == before


def test_the_cli_restores_the_process_state_it_sets(sample, tmp_path):
    before = _process_state()
    assert main(["bake", str(sample("ball_drop")), str(tmp_path / "o.usdc"), "--cell-size", "0.1",
                 "--layer-count", "3", "-q"]) == 0
    assert main(["info", str(tmp_path / "o.usdc")]) == 0
    assert _process_state() == before


def test_info_runs_with_sigpipe_at_its_default(sample, tmp_path, monkeypatch, capsys):
    """`usdlayer info BAKE | head` ends quietly: SIGPIPE kills it as it kills usdcat."""
    from usd_layered_ground.commands import info

    seen, before = [], signal.getsignal(signal.SIGPIPE)
    assert before != signal.SIG_DFL  # Python ignores SIGPIPE and raises BrokenPipeError instead
    monkeypatch.setattr(info, "run", lambda a: seen.append(signal.getsignal(signal.SIGPIPE)) or 0)
    assert main(["info", str(tmp_path / "any.usdc")]) == 0
    assert seen == [signal.SIG_DFL]
    assert signal.getsignal(signal.SIGPIPE) == before  # restored afterwards


def test_python_dash_m_is_usdlayer():
    got = subprocess.run([sys.executable, "-m", "usd_layered_ground", "--version"],
                         capture_output=True, text=True)
    assert got.returncode == 0 and got.stdout.strip() == f"usdlayer {lg.__version__}"


def test_collider_purpose_picks_a_models_proxy_or_render_geometry(tmp_path):
    """A character shipping both: its proxy collides by default, its render geometry on request."""
    from pxr import UsdGeom

    from samples import authoring as A

    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), up="Z", start=1, end=4)
    A.add_ground(st, "/World/Ground", size=(2.0, 2.0))
    UsdGeom.Xform.Define(st, "/World/Hero")
    for name, x, purpose in (("Render", -0.5, UsdGeom.Tokens.render), ("Proxy", 0.5, UsdGeom.Tokens.proxy)):
        s = A.add_sphere(st, f"/World/Hero/{name}", 0.2, [(1, (x, 0.0, 0.3)), (4, (x, 0.0, 0.0))])
        s.CreatePurposeAttr(purpose)
    st.Save()
    assert lg.read_input(inp, colliders=["/World/Hero"]).colliders[0].path == "/World/Hero/Proxy"
    got = lg.read_input(inp, colliders=["/World/Hero"], collider_purpose="render")
    assert [c.path for c in got.colliders] == ["/World/Hero/Render"]
    assert main(["bake", str(inp), str(tmp_path / "o.usdc"), "--collider", "/World/Hero", "--cell-size", "0.1",
                 "--layer-count", "3", "-qq", "--collider-purpose", "render", "--report", str(tmp_path / "r.json")]) == 0
    import json
    assert json.loads((tmp_path / "r.json").read_text())["colliders"] == ["/World/Hero/Render"]


def test_the_bakes_keywords_are_declared_once_on_bake_request(sample, tmp_path):
    """``bake`` and ``request`` take BakeRequest's keyword fields, and show them in their
    signatures and docs; docs/api.md lists each; every other keyword is a parameter."""
    import dataclasses
    import inspect

    from usd_layered_ground.baking.baker import KEYWORDS, BakeRequest

    fields = {f.name: f for f in dataclasses.fields(BakeRequest)}
    assert list(KEYWORDS) == [n for n in fields if n not in ("input", "output", "params",
                                                             "stage_params", "region", "sparse")]
    P = inspect.Parameter
    for fn, own in ((lg.bake, ["progress", "stop", "preset", "params_file"]),
                    (lg.request, ["preset", "params_file"])):
        sig = inspect.signature(fn).parameters
        assert list(sig) == ["input", "output", *KEYWORDS, *own, "params"], fn
        assert all(sig[k].default == fields[k].default and sig[k].kind is P.KEYWORD_ONLY
                   for k in KEYWORDS)
        assert sig["params"].kind is P.VAR_KEYWORD
        assert all(f"    {k} : {doc}" in fn.__doc__ for k, doc in KEYWORDS.items())
    docs = (ROOT / "docs" / "api.md").read_text()
    assert all(f"| `{k}` | `{fields[k].default!r}`".replace("'", '"') in docs for k in KEYWORDS)

    req = lg.request(tmp_path / "in.usda", tmp_path / "out.usdc", frames="2:5", overwrite=True,
                     edits=tmp_path / "e.usda", colliders=["/World/Ball"], layers=3, preset="snow")
    assert (req.input, req.output) == (str(tmp_path / "in.usda"), str(tmp_path / "out.usdc"))
    assert req.frames == (2.0, 5.0) and req.overwrite and req.edits == str(tmp_path / "e.usda")
    assert req.colliders == ["/World/Ball"] and req.writer == "inline" and not req.resume
    assert req.params.above == [("keyword preset", {"preset": "snow"}), ("keyword layers", {"layers": 3})]
    assert lg.request("a", "b", frames=(1, 4)).frames == (1.0, 4.0)
    with pytest.raises(UsageError, match=r"^frames = 'x': give \(first, last\), both included, or 'A:B'$"):
        lg.bake(tmp_path / "in.usda", tmp_path / "o.usdc", frames="x")
    # a field that is no keyword (region, stage_params) is an unknown parameter, as before
    with pytest.raises(ParameterError, match="region"):
        lg.bake(sample("ball_drop"), tmp_path / "o.usdc", region=(1, 2))


def test_a_stop_event_stops_the_bake_with_a_checkpoint_and_the_same_call_continues(sample, tmp_path):
    """``stop`` set from the progress callback (another thread sets it the same way): the
    bake raises Interrupted after that frame, keeps its partial file, and the same call
    again continues it into the uninterrupted bake's output, byte for byte in values."""
    from usd_layered_ground.errors import Interrupted

    inp = sample("ball_drop")
    whole = tmp_path / "whole.usdc"
    lg.bake(inp, whole, save_every=8, **SMALL)
    out, stop = tmp_path / "o.usdc", threading.Event()
    with pytest.raises(Interrupted) as e:
        lg.bake(inp, out, stop=stop, progress=lambda done, total, t: done == 20 and stop.set(),
                save_every=8, **SMALL)
    assert e.value.signum == signal.SIGTERM and "partial bake" in str(e.value) and not out.exists()
    with pytest.warns(UserWarning, match="continuing the partial bake .* after frame 20"):
        report = lg.run(lg.request(inp, out, save_every=8, **SMALL))
    assert report.resumed_at == 20 and len(report.frames) == 16  # frames 21 to 36
    d = diff_files(str(whole), str(out), rtol=0, atol=0)
    assert d.count == 0, d.lines
