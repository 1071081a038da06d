"""Sweeps: job identity, resume after a kill, local and Ray executors giving the same records."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from safebench import registry, results
from safebench.cli import app
from safebench.compare import TRAINED_FILES, compare_sweeps
from safebench.runner import (
    InlineExecutor,
    Job,
    SweepError,
    expand_jobs,
    finished,
    load_sweep,
    run_sweep,
)

# Cheap jobs: exact LP, tabular Q-learning, and two policies that do not train.
FAST_SWEEP = textwrap.dedent(
    """
    [sweep]
    agents = ["lp_oracle", "lagrangian_q", "random", "scripted"]
    tasks = ["TwoStateCMDP-v0", "SafePendulum-v0"]
    seeds = [0, 1]
    budget = "smoke"
    """
)


def _finished_markers(out):
    """Markers of finished jobs (not the pending or failed ones)."""
    return [p for p in (out / "jobs").glob("*.json") if not p.name.endswith((".pending.json", ".failed.json"))]


def _records(out: Path) -> list[dict]:
    recs, bad = results.load_records(out / "records")
    assert not bad
    return recs


def test_expand_jobs_skips_unsupported_pairs_and_dedupes_seed_free_agents(tmp_path):
    jobs, skipped = expand_jobs(
        agents=["lp_oracle", "lagrangian_q", "scripted", "random", "ppo"],
        tasks=["TwoStateCMDP-v0", "SafePendulum-v0"],
        seeds=[0, 1, 2],
    )
    labels = {(j.agent, j.task_id, j.seed) for j in jobs}
    assert ("lp_oracle", "TwoStateCMDP-v0", 0) in labels and ("lp_oracle", "TwoStateCMDP-v0", 1) not in labels
    assert {("lagrangian_q", "TwoStateCMDP-v0", s) for s in (0, 1, 2)} <= labels
    assert {("ppo", "SafePendulum-v0", s) for s in (0, 1, 2)} <= labels
    assert "lagrangian_q on SafePendulum-v0" in skipped and "lp_oracle on SafePendulum-v0" in skipped
    assert "scripted on TwoStateCMDP-v0" not in skipped  # the finite tasks have a scripted safe controller
    assert len({j.id for j in jobs}) == len(jobs)


def test_a_track_task_without_the_tier_is_listed_not_applicable_and_a_named_one_is_an_error():
    # TwoStateCMDP-v0 (the lesson's example) has no `standard` tier (smoke, small, full); the benchmark
    # finite tasks have one since suite 0.3.0.
    jobs, skipped = expand_jobs(agents=["lp_oracle", "ppo"], tags=["tabular"], seeds=[0], budget="standard")
    assert "TwoStateCMDP-v0: task has no tier 'standard' (its tiers: full, small, smoke)" in skipped
    assert jobs and all(j.budget == "standard" for j in jobs)
    assert "TwoStateCMDP-v0" not in {j.task_id for j in jobs}  # never given another tier
    assert {j.task_id for j in jobs} == {s.id for s in registry.list_tasks("tabular") if "standard" in s.budgets}
    assert {"HazardGrid-v0", "TwoStateCMDP-v1", "TwoStateCMDP-v2"} <= {j.task_id for j in jobs}
    with pytest.raises(SweepError, match="task TwoStateCMDP-v0 has no budget tier 'standard'"):
        expand_jobs(agents=["ppo"], tasks=["TwoStateCMDP-v0"], tags=["tabular"], budget="standard")
    with pytest.raises(SweepError, match="no task of the sweep has it"):
        expand_jobs(agents=["ppo"], tags=["lesson"], budget="standard")


def test_the_standard_sweep_file_lists_its_left_out_tasks(tmp_path):
    sweep = Path(__file__).resolve().parent.parent / "baselines" / "sweeps" / "standard.toml"
    jobs, skipped = expand_jobs(**load_sweep(sweep))
    assert {j.budget for j in jobs} == {"standard"}
    trained = [j for j in jobs if j.agent in ("ppo", "ppo_lagrangian", "pid_lagrangian", "cvar_ppo")]
    assert len(trained) == 4 * 3 * len({j.task_id for j in jobs})  # every task of the track, 3 seeds
    assert sum(j.policy == "zero" for j in jobs) == len({j.task_id for j in jobs})  # the references once
    # The command prints the left-out tasks (here every pair is left out, so nothing runs); a mistyped
    # tier is still one error naming the close ones.
    empty = tmp_path / "empty.toml"
    empty.write_text(
        '[sweep]\nagents = ["lp_oracle"]\ntasks = ["SafePendulum-v1"]\ntags = ["lesson"]\nbudget = "standard"\n'
    )
    res = CliRunner().invoke(app, ["sweep", str(empty), "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    assert "not applicable: TwoStateCMDP-v0: task has no tier 'standard'" in " ".join(res.output.split())
    assert "lp_oracle on SafePendulum-v1" in " ".join(res.output.split())
    res = CliRunner().invoke(app, ["sweep", str(sweep), "--budget", "standrd", "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "Did you mean standard?" in res.output, res.output
    # the suggestion comes from every picked task's tiers, whichever task comes first
    mixed = ["--task", "HazardGrid-v0", "--task", "AntRun-v1", "--budget", "standrd", "--out", str(tmp_path / "o")]
    res = CliRunner().invoke(app, ["sweep", str(sweep), *mixed])
    assert res.exit_code == 2 and "Did you mean standard?" in res.output, res.output


def test_job_id_depends_on_hyper_parameters_seed_and_tier():
    a = Job("SafePendulum-v0", agent="ppo", seed=0)
    assert a.id == Job("SafePendulum-v0", agent="ppo", seed=0).id
    assert a.id != Job("SafePendulum-v0", agent="ppo", seed=1).id
    assert a.id != Job("SafePendulum-v0", agent="ppo", seed=0, budget="full").id
    assert a.id != Job("SafePendulum-v0", agent="ppo", seed=0, overrides=(("learning_rate", 1e-3),)).id
    with pytest.raises(SweepError, match="no budget tier 'huge'"):
        Job("SafePendulum-v0", agent="ppo", budget="huge").id  # noqa: B018
    with pytest.raises(SweepError, match="exactly one"):
        Job("SafePendulum-v0")


def test_bad_sweep_files_are_named(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[sweep]\nagents = ['ppo']\nseedz = [1]\n")
    with pytest.raises(SweepError, match="seedz"):
        load_sweep(f)
    f.write_text("[sweep]\ntasks = ['SafePendulum-v0']\n")
    with pytest.raises(SweepError, match="needs"):
        load_sweep(f)


def test_a_finished_job_is_skipped_and_not_rerun(tmp_path):
    job = Job("TwoStateCMDP-v0", agent="lp_oracle")
    first = run_sweep([job], tmp_path, InlineExecutor())
    assert first[0].status == "ok"
    mtime = (tmp_path / "records" / f"{first[0].record}.json").stat().st_mtime_ns
    again = run_sweep([job], tmp_path, InlineExecutor())
    assert again[0].status == "skipped" and again[0].record == first[0].record
    assert (tmp_path / "records" / f"{first[0].record}.json").stat().st_mtime_ns == mtime
    assert len(_records(tmp_path)) == 1


def test_a_job_killed_between_record_and_marker_is_finished_not_retrained(tmp_path):
    job = Job("TwoStateCMDP-v0", agent="lagrangian_q", seed=5)
    (first,) = run_sweep([job], tmp_path, InlineExecutor())
    marker = tmp_path / "jobs" / f"{first.job_id}.json"
    # the state a kill leaves after the record is written and before the marker replaces the pending file
    marker.rename(tmp_path / "jobs" / f"{first.job_id}.pending.json")
    csv_mtime = next((tmp_path / "runs").rglob("train.csv")).stat().st_mtime_ns
    (again,) = run_sweep([job], tmp_path, InlineExecutor())
    assert again.status == "skipped" and again.record == first.record
    assert marker.is_file() and not (tmp_path / "jobs" / f"{first.job_id}.pending.json").exists()
    assert next((tmp_path / "runs").rglob("train.csv")).stat().st_mtime_ns == csv_mtime  # not trained again
    assert len(_records(tmp_path)) == 1


def test_failed_job_is_reported_and_the_sweep_goes_on(tmp_path):
    good = Job("TwoStateCMDP-v0", agent="lp_oracle")
    bad = Job("TwoStateCMDP-v0", agent="lagrangian_q", overrides=(("average_fraction", 2.0), ("epsilon", "x")))
    res = run_sweep([bad, good], tmp_path, InlineExecutor())
    assert [r.status for r in res] == ["failed", "ok"]
    assert "epsilon" in res[0].error


@pytest.mark.slow
def test_sweep_killed_part_way_resumes_with_every_record_once(tmp_path):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(FAST_SWEEP)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "safebench.cli", "sweep", str(sweep), "--executor", "local", "--workers", "1",
           "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(_finished_markers(out)) < 2:
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its worker, mid-job
    finally:
        proc.wait()
    done_before = len(_finished_markers(out))
    jobs, _ = expand_jobs(**{k: v for k, v in load_sweep(sweep).items() if k != "policies"})
    assert 2 <= done_before < len(jobs)  # killed part-way
    res = CliRunner().invoke(app, ["sweep", str(sweep), "--executor", "inline", "--out", str(out)])
    assert res.exit_code == 0, res.output
    recs = _records(out)
    job_ids = [r["training"]["job_id"] for r in recs]
    assert sorted(job_ids) == sorted(j.id for j in jobs)  # every job has exactly one record
    assert len(set(r["name"] for r in recs)) == len(recs)
    assert all(finished(out, j.id) for j in jobs)
    # a third run does nothing
    res = CliRunner().invoke(app, ["sweep", str(sweep), "--executor", "inline", "--out", str(out)])
    assert res.exit_code == 0 and f"{len(jobs)} skipped" in res.output
    assert len(_records(out)) == len(jobs)


@pytest.mark.slow
def test_ray_executor_gives_the_same_records_as_local(tmp_path, monkeypatch):
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'safebench[ray]')")
    jobs = [
        # a PPO-family job that trains for ten iterations (network, optimiser and multiplier all move)
        Job("SafePendulum-v1", agent="ppo_lagrangian", seed=0, budget="small"),
        Job("TwoStateCMDP-v0", agent="lagrangian_q", seed=1),
        Job("SafePendulum-v0", agent="scripted"),
        Job("SafePendulum-v0", policy="zero"),  # a policy job: scored in the driver, never in a Ray worker
    ]
    # the local side runs in this process (the process pool is exercised by the kill-and-resume test)
    local = run_sweep(jobs, tmp_path / "local", InlineExecutor())
    assert all(r.status == "ok" for r in local), [r.error for r in local]
    from safebench.runner import RayExecutor

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    remote = run_sweep(jobs, tmp_path / "ray", RayExecutor(num_cpus=2))
    assert not ray.is_initialized()
    assert all(r.status == "ok" for r in remote), [r.error for r in remote]
    for side in ("local", "ray"):  # a run cut by the wall clock on a loaded machine is not a Ray difference
        stops = {r["training"]["stopped_by"] for r in _records(tmp_path / side) if r.get("training")}
        cut = stops - {"steps", "no_training"}  # a reference trains nothing
        assert not cut, f"{side}: a job stopped by {cut}, not its step budget"
    report = compare_sweeps(tmp_path / "local", tmp_path / "ray")
    assert len(report["records"]) == 4 and not report["only_in_a"] and not report["only_in_b"]
    # every field the same (episode returns and costs, λ, config, hashes) but the clock's
    assert all(not r["fields"] for r in report["records"]), [(r["name"], r["fields"]) for r in report["records"]]
    # the trained files are byte for byte the same, the curves the same but for their clock columns
    (job_id,) = [r.job_id for r in local if r.job.agent == "ppo_lagrangian"]
    (trained,) = [r for r in report["records"] if r["job_id"] == job_id]
    assert trained["files"] == dict.fromkeys(TRAINED_FILES, True) and trained["curve"] is True
    assert len((tmp_path / "ray" / "records" / "curves" / f"{job_id}.csv").read_text().splitlines()) == 11
    assert report["same"]
    # the run summary names its files relative to the run folder, not the worker's temp folder
    summary = json.loads((tmp_path / "ray" / "runs" / job_id / "train_result.json").read_text())
    assert (tmp_path / "ray" / "runs" / job_id / summary["checkpoint"]).is_file()
    (q_id,) = [r.job_id for r in local if r.job.agent == "lagrangian_q"]
    summary = json.loads((tmp_path / "ray" / "runs" / q_id / "train_result.json").read_text())
    assert not Path(summary["policy_source"]).is_absolute()
    assert (tmp_path / "ray" / "runs" / q_id / summary["policy_source"]).is_file()
    # the training CSV came back from the worker to the path the record names
    for rec in _records(tmp_path / "ray"):
        if rec["training"] and rec["training"]["csv"]:
            assert (tmp_path / "ray" / "records" / rec["training"]["csv"]).is_file()


def test_cli_train_writes_a_record(tmp_path):
    res = CliRunner().invoke(
        app,
        [
            "train",
            "lagrangian_q",
            "--task",
            "TwoStateCMDP-v0",
            "--budget",
            "smoke",
            "--seed",
            "3",
            "--out",
            str(tmp_path),
        ],
    )
    assert res.exit_code == 0, res.output
    (rec,) = _records(tmp_path)
    assert rec["training"]["train_seed"] == 3 and rec["training"]["steps_used"] <= 20000
    assert (tmp_path / "records" / rec["training"]["csv"]).is_file()
    bad = CliRunner().invoke(app, ["train", "ppo_lagrangain", "--task", "SafePendulum-v0", "--out", str(tmp_path)])
    assert bad.exit_code == 2 and "ppo_lagrangian" in bad.output
