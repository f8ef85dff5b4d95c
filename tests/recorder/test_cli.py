"""``rig salvage`` through typer's CliRunner on a small app."""

from __future__ import annotations

import json

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from rig.cli import recorder_cmds
from rig.recorder import read_topics
from tests.recorder.helpers import make_recording


@pytest.fixture()
def app():
    a = typer.Typer()
    recorder_cmds.register(a)

    @a.command("noop")
    def _noop() -> None:  # a second command so typer keeps `salvage` as a sub-command name
        pass

    return a


@pytest.fixture()
def crashed(tmp_path):
    path = tmp_path / "run.mcap"
    w = make_recording(path, n_fsm=2000, n_drive=10, chunk_size=4096)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    return path, w


def test_salvage_default_output_and_json(app, crashed):
    path, w = crashed
    r = CliRunner().invoke(app, ["salvage", str(path), "--json"])
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)
    out = path.with_name("run.salvaged.mcap")
    assert rep["dst"] == str(out) and out.exists() and rep["lost_tail"] > 0 and not rep["complete"]
    t = read_topics(out, ["/fsm/volts"])["/fsm/volts"]["t_ns"]
    assert rep["topics"]["/fsm/volts"] == t.size > 0
    assert np.array_equal(t, w["t_fsm"][: t.size])
    # second run refuses to overwrite: exit 2, one line
    r2 = CliRunner().invoke(app, ["salvage", str(path)])
    assert r2.exit_code == 2 and "--force" in r2.output
    r3 = CliRunner().invoke(app, ["salvage", str(path), "--force"])
    assert r3.exit_code == 0 and "salvaged" in r3.output


def test_salvage_out_option(app, crashed, tmp_path):
    path, _ = crashed
    out = tmp_path / "fixed.mcap"
    r = CliRunner().invoke(app, ["salvage", str(path), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert out.exists() and "lost tail" in r.output


@pytest.mark.parametrize("content, words", [(b"", "empty"), (b"GIF89a....", "not an MCAP file")])
def test_salvage_bad_input_exit_2(app, tmp_path, content, words):
    p = tmp_path / "x.mcap"
    p.write_bytes(content)
    r = CliRunner().invoke(app, ["salvage", str(p)])
    assert r.exit_code == 2
    assert words in r.output and "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1


def test_salvage_missing_file(app, tmp_path):
    r = CliRunner().invoke(app, ["salvage", str(tmp_path / "nope.mcap")])
    assert r.exit_code == 2 and "no such file" in r.output
