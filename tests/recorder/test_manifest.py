"""Run manifest: atomic updates, load, precise errors."""

from __future__ import annotations

import json
import os

import pytest

from rig.recorder import ManifestError, RunManifest, manifest_path_for


def test_create_update_load_round_trip(tmp_path):
    mcap = tmp_path / "run_007.mcap"
    m = RunManifest.create(mcap, operator="ada")
    assert m.path == tmp_path / "run_007.manifest.json" == manifest_path_for(mcap)
    assert RunManifest.load(m.path).status == "running"
    m.add_step(0, {"frequency_hz": 1.0, "phase_deg": 0.0}, 100, 25_000_000_100)
    m.add_step(1, {"frequency_hz": 1.0, "phase_deg": 2.5}, 25_000_000_200, 30_000_000_000)
    back = RunManifest.load(m.path)
    assert back.run_id == "run_007" and back.mcap_file == "run_007.mcap" and back.mcap_path == mcap
    assert [s.index for s in back.steps] == [0, 1]
    assert back.steps[1].parameters == {"frequency_hz": 1.0, "phase_deg": 2.5}
    assert back.steps[0].t_end_ns - back.steps[0].t_start_ns == 25_000_000_000
    assert back.extra == {"operator": "ada"} and back.finished_indices == {0, 1}
    back.abort("drive 2 fault: MF peak current")
    again = RunManifest.load(m.path)
    assert again.status == "aborted" and again.reason.startswith("drive 2 fault")
    with pytest.raises(ManifestError, match="aborted"):
        again.add_step(2, {}, 1, 2)


def test_every_save_is_atomic(tmp_path, monkeypatch):
    m = RunManifest.create(tmp_path / "r.mcap")
    m.add_step(0, {}, 1, 2)
    before = m.path.read_text()

    def crash(*_a, **_k):  # the crash happens between writing the .tmp and the rename
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(ManifestError, match="cannot write manifest"):
        m.add_step(1, {}, 3, 4)
    assert m.path.read_text() == before  # the old manifest is intact
    monkeypatch.undo()
    assert [s.index for s in RunManifest.load(m.path).steps] == [0]


def test_step_errors(tmp_path):
    m = RunManifest.create(tmp_path / "r.mcap")
    with pytest.raises(ManifestError, match="t_end_ns"):
        m.add_step(0, {}, 10, 5)
    with pytest.raises(ManifestError, match="field t_start_ns"):
        m.add_step(0, {}, -1, 5)
    m.add_step(0, {}, 1, 5)
    with pytest.raises(ManifestError, match="already"):
        m.add_step(0, {}, 6, 7)


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda d: d.update(status="done"), "field status"),
        (lambda d: d.update(status="aborted", reason=None), "needs a reason"),
        (lambda d: d["steps"].append({"index": 0, "parameters": {}, "t_start_ns": 1, "t_end_ns": 2}), "appears twice"),
        (lambda d: d["steps"][0].update(index=-3), r"field steps\.0\.index"),
        (lambda d: d.pop("run_id"), "field run_id"),
        (lambda d: d.update(colour="red"), "field colour"),
    ],
)
def test_bad_manifest_names_the_field(tmp_path, mutate, match):
    m = RunManifest.create(tmp_path / "r.mcap")
    m.add_step(0, {}, 1, 2)
    data = json.loads(m.path.read_text())
    mutate(data)
    m.path.write_text(json.dumps(data))
    with pytest.raises(ManifestError, match=match) as exc:
        RunManifest.load(m.path)
    assert str(m.path) in str(exc.value)


def test_unreadable_manifests(tmp_path):
    with pytest.raises(ManifestError, match="not found"):
        RunManifest.load(tmp_path / "none.manifest.json")
    p = tmp_path / "x.manifest.json"
    p.write_text("{not json")
    with pytest.raises(ManifestError, match="not valid JSON.*line 1"):
        RunManifest.load(p)
    p.write_text("[1, 2]")
    with pytest.raises(ManifestError, match="JSON object"):
        RunManifest.load(p)
