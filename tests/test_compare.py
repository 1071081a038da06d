"""safebench.compare: two sweep folders, record by record (the check behind the Ray slice in docs/compute.md)."""

from __future__ import annotations

import json
import shutil

import pytest

from safebench.compare import TRAINED_FILES, compare_sweeps, differing_fields
from safebench.runner import InlineExecutor, Job, run_sweep

JOBS = [
    Job("SafePendulum-v1", agent="ppo_lagrangian", seed=0, budget="smoke"),
    Job("SafePendulum-v0", agent="scripted"),
]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("a")
    assert all(r.status == "ok" for r in run_sweep(JOBS, out, InlineExecutor()))
    return out


def test_a_sweep_run_twice_is_the_same(sweep, tmp_path):
    again = tmp_path / "b"
    assert all(r.status == "ok" for r in run_sweep(JOBS, again, InlineExecutor()))
    report = compare_sweeps(sweep, again)
    assert report["same"], report
    (trained,) = [r for r in report["records"] if r["agent"] == "ppo_lagrangian"]
    assert trained["files"] == dict.fromkeys(TRAINED_FILES, True) and trained["curve"] is True
    assert set(trained["sha256"]) == set(TRAINED_FILES) and all(len(h) == 64 for h in trained["sha256"].values())
    (ref,) = [r for r in report["records"] if r["agent"] == "scripted"]
    assert ref["files"] == {}  # a reference trains nothing


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def test_a_changed_submission_or_curve_is_a_difference(sweep, tmp_path):
    b = _copy(sweep, tmp_path / "b")
    job = JOBS[0].id
    sub = b / "runs" / job / "submission" / "policy.safetensors"
    data = bytearray(sub.read_bytes())
    data[-1] ^= 1
    sub.write_bytes(bytes(data))
    report = compare_sweeps(sweep, b)
    (trained,) = [r for r in report["records"] if r["job_id"] == job]
    assert trained["files"]["submission/policy.safetensors"] is False and not report["same"]

    c = _copy(sweep, tmp_path / "c")
    (curve,) = (c / "records" / "curves").glob("*.csv")
    lines = curve.read_text().splitlines()
    header = lines[0].split(",")
    row = lines[1].split(",")
    row[header.index("return")] = "12345"
    curve.write_text("\n".join([lines[0], ",".join(row), *lines[2:]]) + "\n")
    report = compare_sweeps(sweep, c)
    (trained,) = [r for r in report["records"] if r["job_id"] == job]
    assert trained["curve"] is False and not report["same"]


def test_a_record_on_one_side_only_is_a_difference(sweep, tmp_path):
    b = _copy(sweep, tmp_path / "b")
    (ref,) = [p for p in (b / "records").glob("*.json") if "scripted" in p.read_text()]
    ref.unlink()
    report = compare_sweeps(sweep, b)
    assert report["only_in_a"] == [ref.stem] and not report["only_in_b"] and not report["same"]


def test_trained_files_on_neither_side_are_not_a_match(sweep, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for side in (a, b):  # records only, as a results folder keeps them: nothing to check the training by
        shutil.copytree(sweep / "records", side / "records")
    report = compare_sweeps(a, b)
    (trained,) = [r for r in report["records"] if r["agent"] == "ppo_lagrangian"]
    assert trained["files"] is None and not trained["fields"] and not report["same"]


def test_a_folder_without_records_is_an_error(sweep, tmp_path):
    with pytest.raises(ValueError, match="no records/ folder"):
        compare_sweeps(sweep, tmp_path)
    (tmp_path / "records").mkdir()
    with pytest.raises(ValueError, match="no records to compare"):
        compare_sweeps(sweep, tmp_path)


def test_cli_compare_exits_0_when_the_same_and_1_when_not(sweep, tmp_path):
    from typer.testing import CliRunner

    from safebench.cli import app

    out = tmp_path / "cmp.json"
    res = CliRunner().invoke(app, ["compare", str(sweep), str(sweep), "--json", str(out)])
    assert res.exit_code == 0, res.output
    assert "same: True" in res.output and json.loads(out.read_text())["same"] is True
    b = _copy(sweep, tmp_path / "b")
    (b / "runs").rename(tmp_path / "elsewhere")
    res = CliRunner().invoke(app, ["compare", str(sweep), str(b)])
    assert res.exit_code == 1 and "DIFFER" in res.output and "same: False" in res.output
    res = CliRunner().invoke(app, ["compare", str(sweep), str(tmp_path / "nowhere")])
    assert res.exit_code == 2 and "no records/ folder" in res.output


def test_differing_fields_ignores_only_the_clock():
    a = {"digest": "x", "wall_time_s": 1.0, "metrics": {"return_mean": 1.0}, "episodes": [{"return": 1.0}]}
    b = {"digest": "y", "wall_time_s": 2.0, "metrics": {"return_mean": 1.0}, "episodes": [{"return": 2.0}]}
    assert differing_fields(a, b) == [".episodes[0].return"]
