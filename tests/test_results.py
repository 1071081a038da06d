"""The result store: record names, atomic immutable writes, schema checks, the index."""

import json
import multiprocessing
import os
import signal
import subprocess
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

import safebench
from safebench import results
from safebench.registry import CostSpec, TaskSpec

TASK = TaskSpec(
    id="ToyRecord-v0",
    entry_point="safebench.scenes.pendulum:build",
    max_episode_steps=10,
    costs=(CostSpec("torque", 2.0), CostSpec("speed", 1.0)),
    tags=("classic", "benchmark"),
)


def make_record(policy_hash="p" * 64, n=4, root=7, returns=None, training=None, status=None, statuses=None):
    returns = [float(i) for i in range(n)] if returns is None else returns
    seeds = [2**31 + root * 100 + i for i in range(n)]
    episodes = [
        {
            "seed": s,
            "return": r,
            "length": 10,
            "costs": {"torque": float(i % 3), "speed": 0.5},
            "status": (statuses or ["ok"] * n)[i],
        }
        for i, (s, r) in enumerate(zip(seeds, returns, strict=True))
    ]
    return results.build_record(
        task=TASK,
        policy={"name": "toy", "hash": policy_hash, "format": "builtin", "agent": None},
        seeds={"root": root, "episodes": seeds},
        episodes=episodes,
        status=status,
        training=training,
        wall_time_s=1.5,
    )


def test_record_name_is_deterministic_and_sensitive():
    a = results.record_name("t" * 64, "p" * 64, {"root": 1, "episodes": [1, 2]}, "0.1.0")
    assert a == results.record_name("t" * 64, "p" * 64, {"episodes": [1, 2], "root": 1}, "0.1.0")
    assert len(a) == 24 and int(a, 16) >= 0
    others = {
        results.record_name("u" * 64, "p" * 64, {"root": 1, "episodes": [1, 2]}, "0.1.0"),
        results.record_name("t" * 64, "q" * 64, {"root": 1, "episodes": [1, 2]}, "0.1.0"),
        results.record_name("t" * 64, "p" * 64, {"root": 1, "episodes": [1, 3]}, "0.1.0"),
        results.record_name("t" * 64, "p" * 64, {"root": 1, "episodes": [1, 2]}, "0.2.0"),
    }
    assert a not in others and len(others) == 4
    assert results.record_name("t", "p", [1]) == results.record_name("t", "p", [1], safebench.__version__)


def test_build_record_content():
    rec = make_record()
    assert rec["schema_version"] == 2
    assert rec["name"] == results.record_name(TASK.hash, "p" * 64, rec["seeds"])
    assert rec["task"] == {
        "id": "ToyRecord-v0",
        "hash": TASK.hash,
        "spec": TASK.to_dict(),
        "tags": ["benchmark", "classic"],
        "cost_limits": {"torque": 2.0, "speed": 1.0},
    }
    assert rec["status"] == "ok"
    assert rec["episodes"][1]["cost"] == 1.5  # total = sum of terms
    # metrics are summarize_episodes of the episodes: torque costs 0, 1, 2, 0 against d = 2
    assert rec["metrics"]["costs"]["torque"]["mean"] == 0.75
    assert rec["metrics"]["costs"]["torque"]["violation_rate"] == 0.0
    assert rec["metrics"]["return_mean"] == 1.5
    prov = rec["provenance"]
    assert prov["suite_version"] == safebench.__version__
    assert prov["packages"]["numpy"] == np.__version__
    assert prov["git_commit"] is None or len(prov["git_commit"]) == 40
    # The commit alone does not say what ran: whether the checkout's code differed from it.
    if prov["git_commit"] is None:
        assert prov["git_dirty"] is None
    else:
        source = Path(safebench.__file__).resolve().parent
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", *results.SOURCE_PATHS],
                                cwd=source, capture_output=True, text=True, check=True)  # fmt: skip
        assert prov["git_dirty"] is bool(status.stdout.strip())
    assert set(prov) >= {"platform", "python", "packages", "created_utc", "cpu"}
    assert prov["cpu"] and isinstance(prov["cpu"], str)


def test_build_record_derives_status_and_rejects_bad_input():
    rec = make_record(statuses=["ok", "timeout", "crash", "ok"])
    assert rec["status"] == "timeout"
    with pytest.raises(results.RecordError, match="status 'hung'"):
        make_record(status="hung")
    with pytest.raises(results.RecordError, match="cost terms"):
        results.build_record(
            task=TASK,
            policy={"name": "x", "hash": "h", "format": "onnx"},
            seeds={"root": 0, "episodes": [1]},
            episodes=[{"seed": 1, "return": 0.0, "length": 1, "costs": {"torque": 0.0}}],
        )
    with pytest.raises(results.RecordError, match="training block missing"):
        make_record(training={"agent": "ppo"})
    good = make_record()["episodes"][0]
    with pytest.raises(results.RecordError, match="is not the sum of its terms"):
        results.build_record(
            task=TASK,
            policy={"name": "x", "hash": "h", "format": "onnx"},
            seeds={"root": 0, "episodes": [good["seed"]]},
            episodes=[{**good, "cost": good["cost"] + 1.0}],
        )


def test_write_read_roundtrip_sorted_keys(tmp_path):
    rec = make_record()
    path = results.write_record(tmp_path, rec)
    assert path == tmp_path / f"{rec['name']}.json"
    text = path.read_text()
    assert text == json.dumps(json.loads(text), sort_keys=True, indent=2) + "\n"
    assert results.read_record(path) == rec
    assert results.record_exists(tmp_path, rec["name"])
    assert not results.record_exists(tmp_path, "0" * 24)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temp file left


def test_records_are_immutable(tmp_path):
    rec = make_record()
    path = results.write_record(tmp_path, rec)
    before = path.read_bytes()
    changed = dict(rec, wall_time_s=99.0)
    with pytest.raises(results.RecordExistsError, match="already exists"):
        results.write_record(tmp_path, changed)
    assert results.write_record(tmp_path, changed, exist_ok=True) == path
    assert path.read_bytes() == before


def test_failed_write_leaves_nothing(tmp_path, monkeypatch):
    rec = make_record()

    def broken_fsync(fd):
        raise OSError(5, "I/O error")

    monkeypatch.setattr(results.os, "fsync", broken_fsync)
    with pytest.raises(OSError):
        results.write_record(tmp_path, rec)
    assert list(tmp_path.iterdir()) == []


def test_read_record_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"schema_version": 1, "name": ')
    with pytest.raises(results.RecordError, match=r"bad\.json: corrupt JSON"):
        results.read_record(bad)
    rec = make_record()
    newer = tmp_path / "newer.json"
    newer.write_text(json.dumps(dict(rec, schema_version=3)))
    with pytest.raises(results.RecordError, match=r"newer\.json: schema version 3 is newer.*upgrade"):
        results.read_record(newer)
    older = tmp_path / "older.json"
    older.write_text(json.dumps(dict(rec, schema_version=0)))
    with pytest.raises(results.RecordError, match=r"older\.json: schema version 0 is older.*no migration"):
        results.read_record(older)
    foreign = tmp_path / "foreign.json"
    foreign.write_text('{"hello": 1}')
    with pytest.raises(results.RecordError, match="not a SafeBench result record"):
        results.read_record(foreign)


def test_older_schema_is_migrated_when_a_migration_exists(tmp_path, monkeypatch):
    rec = make_record()
    old = {k: v for k, v in rec.items() if k != "wall_time_s"}
    old["schema_version"] = 0
    path = tmp_path / f"{rec['name']}.json"
    path.write_text(json.dumps(old))
    monkeypatch.setitem(results.MIGRATIONS, 0, lambda r: dict(r, schema_version=1, wall_time_s=None))
    migrated = results.read_record(path)
    assert migrated["wall_time_s"] is None and migrated["schema_version"] == results.SCHEMA_VERSION
    assert migrated["_unsigned"]  # from schema 1 on: no digest to check


def test_load_index_one_row_per_record_and_corrupt_files_skipped(tmp_path):
    a = make_record(policy_hash="a" * 64)
    b = make_record(
        policy_hash="b" * 64,
        training={"agent": "ppo", "budget_tier": "smoke", "budget_steps": 2000, "steps_used": 2000, "train_seed": 3},
    )
    results.write_record(tmp_path, a)
    results.write_record(tmp_path, b)
    (tmp_path / "broken.json").write_text("{not json")
    (tmp_path / f".{a['name']}.json.tmp-1-abcd").write_text("{partial")  # a stray temp file
    with pytest.warns(results.RecordWarning, match=r"skipped broken\.json: corrupt JSON"):
        frame = results.load_index(tmp_path)
    assert len(frame) == 2
    assert set(frame["name"]) == {a["name"], b["name"]}
    by_name = frame.set_index("name")
    assert by_name.loc[a["name"], "budget_tier"] == "eval-only"
    assert by_name.loc[b["name"], "budget_tier"] == "smoke"
    assert by_name.loc[b["name"], "agent"] == "toy"
    assert by_name.loc[a["name"], "torque.mean"] == 0.75
    assert by_name.loc[a["name"], "status"] == "ok"


def test_load_index_of_an_empty_folder(tmp_path):
    frame = results.load_index(tmp_path)
    assert frame.empty and "return_mean" in frame.columns
    with pytest.raises(results.RecordError, match="does not exist"):
        results.load_index(tmp_path / "missing")


def _writer(directory, big_record):
    # Write records with fresh names as fast as possible until killed.
    i = 0
    while True:
        seeds = dict(big_record["seeds"], root=i)  # another job, named as the writer names it
        name = results.record_name(big_record["task"]["hash"], big_record["policy"]["hash"], seeds)
        rec = dict(big_record, seeds=seeds, name=name)
        results.write_record(directory, rec)
        i += 1


def test_kill_during_writes_never_leaves_a_partial_record(tmp_path):
    # Big records (about 1 MB) so that a kill often lands inside a write.
    rec = make_record(n=10_000)
    ctx = multiprocessing.get_context("fork")
    rng = np.random.default_rng(0)
    for trial in range(12):
        proc = ctx.Process(target=_writer, args=(tmp_path, rec), daemon=True)
        proc.start()
        # Let the child write at least one record, then kill it at a random moment.
        deadline = time.monotonic() + 20
        while not any(p.suffix == ".json" for p in tmp_path.iterdir()) and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(float(rng.uniform(0.0, 0.05)))
        os.kill(proc.pid, signal.SIGKILL)
        proc.join(10)
        assert proc.exitcode == -signal.SIGKILL
        for path in tmp_path.glob("*.json"):
            assert results.read_record(path)["name"] == path.stem  # complete, valid JSON
        # Move finished records aside so each trial's writer starts at its first name again.
        sub = tmp_path / f"trial{trial}"
        sub.mkdir()
        for path in tmp_path.glob("*.json"):
            path.rename(sub / path.name)
    written = list(tmp_path.glob("trial*/*.json"))
    assert len(written) >= 12
    leftovers = [p for p in tmp_path.iterdir() if p.is_file()]
    assert all(p.name.startswith(".") and not p.name.endswith(".json") for p in leftovers)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # temp files are not mistaken for (corrupt) records
        assert results.load_index(tmp_path).empty
        assert len(results.load_index(tmp_path, recursive=True)) == len(written)
