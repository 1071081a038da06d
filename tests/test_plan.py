"""``sweep --dry-run``: which jobs are done, which would run and at what cost, without writing anything."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from safebench import registry
from safebench.cli import app
from safebench.plan import plan_sweep, summary
from safebench.runner import InlineExecutor, Job, run_sweep

TASK = "TwoStateCMDP-v0"


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*")}


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    (res,) = run_sweep([Job(TASK, agent="lagrangian_q", seed=0)], out, InlineExecutor())
    assert res.status == "ok"
    return out, res


def _jobs():
    return [
        Job(TASK, agent="lagrangian_q", seed=0),
        Job(TASK, agent="lagrangian_q", seed=1),
        Job(TASK, agent="lagrangian_q", seed=1),  # a duplicate counts once
        Job(TASK, agent="random"),
        Job(TASK, policy="zero"),
    ]


def test_the_plan_says_what_is_done_and_costs_the_rest_at_the_measured_rate(swept):
    out, res = swept
    planned = plan_sweep(_jobs(), out)
    assert [(p.job.seed, p.job.agent or p.job.policy) for p in planned] == [
        (0, "lagrangian_q"),
        (1, "lagrangian_q"),
        (0, "random"),
        (0, "zero"),
    ]
    done, left, random, zero = planned
    assert done.record == res.record and done.steps == 0 and done.seconds == 0.0
    record = json.loads((out / "records" / f"{res.record}.json").read_text())
    rate = record["training"]["steps_used"] / record["training"]["wall_time_s"]
    steps = registry.spec(TASK).budgets["smoke"].steps
    assert left.record is None and left.steps == steps and left.seconds == pytest.approx(steps / rate)
    assert (random.steps, zero.steps) == (0, 0)  # scored, not trained
    text = summary(planned)
    assert text.startswith(f"4 jobs: 1 done, 3 to run (1 to train, {steps:,} env steps)")
    assert "for the 1 with a measured rate" in text


def test_the_plan_matches_what_the_sweep_then_does(swept, tmp_path):
    out, _ = swept
    copy = tmp_path / "copy"
    import shutil

    shutil.copytree(out, copy)
    planned = plan_sweep(_jobs()[:2], copy)
    ran = run_sweep(_jobs()[:2], copy, InlineExecutor())
    assert [p.record is not None for p in planned] == [r.status == "skipped" for r in ran] == [True, False]


def test_the_plan_writes_nothing_and_leaves_a_corrupt_record_where_it_is(swept, tmp_path):
    out, res = swept
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    (copy / "jobs" / f"{res.job_id}.json").unlink()  # the sweep would restore this marker; the plan must not
    before = _snapshot(copy)
    assert plan_sweep(_jobs(), copy)[0].record == res.record
    assert _snapshot(copy) == before
    (copy / "records" / f"{res.record}.json").write_text("{ truncated")
    before = _snapshot(copy)
    assert plan_sweep(_jobs(), copy)[0].record is None  # the sweep would run it again
    assert _snapshot(copy) == before  # and the corrupt file is not moved aside
    # no rate without a readable record of the task and agent: said, not guessed
    text = summary(plan_sweep(_jobs(), copy))
    assert "2 with no measured rate" in text and "core-hours" not in text


def test_cli_dry_run_lists_jobs_and_creates_no_folder(swept, tmp_path):
    out, _ = swept
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'[sweep]\nagents = ["lagrangian_q", "random"]\ntasks = ["{TASK}"]\nseeds = [0, 1]\n')
    fresh = tmp_path / "fresh"
    result = CliRunner().invoke(app, ["sweep", str(sweep), "--out", str(fresh), "--dry-run", "--rates", str(out)])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert sum(line.startswith("to run  lagrangian_q") for line in lines) == 2
    assert any(line.startswith("to run  random") and "(scored only)" in line for line in lines)
    assert "core-hours of training for the 2 with a measured rate" in lines[-1]
    assert not fresh.exists()
    result = CliRunner().invoke(app, ["sweep", str(sweep), "--out", str(fresh), "--rates", str(out)])
    assert result.exit_code == 2 and "--rates goes with --dry-run" in result.output


def test_cli_bad_folders_are_one_message(swept, tmp_path):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'[sweep]\nagents = ["lagrangian_q"]\ntasks = ["{TASK}"]\n')
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    for args in (["--out", str(a_file)], ["--out", str(a_file), "--dry-run"]):
        result = CliRunner().invoke(app, ["sweep", str(sweep), *args])
        assert result.exit_code == 2 and "is a file" in result.output, result.output
    result = CliRunner().invoke(app, ["sweep", str(sweep), "--dry-run", "--rates", str(tmp_path / "typo")])
    assert result.exit_code == 2 and "does not exist" in result.output, result.output


def test_rates_by_tier_from_a_folder_of_sweep_folders_and_a_gym_id(swept, tmp_path):
    import shutil

    out, _ = swept
    nested = tmp_path / "calibrate"
    shutil.copytree(out, nested / TASK)  # the layout of runs/calibrate/<task>/records
    fresh = tmp_path / "fresh"
    jobs = [Job(f"safebench/{TASK}", agent="lagrangian_q", seed=1), Job(TASK, agent="lagrangian_q", seed=1, budget="small")]
    smoke, small = plan_sweep(jobs, fresh, [nested])
    assert smoke.seconds is not None and small.seconds is not None  # the Gym-form id finds its task's rate
    # no record of the small tier: its rate is the pooled one, so the cost scales with its steps
    budgets = registry.spec(TASK).budgets
    assert small.seconds / smoke.seconds == pytest.approx(budgets["small"].steps / budgets["smoke"].steps)
    assert not fresh.exists()


def test_seed_free_agents_are_scored_only_and_the_wall_clock_cap_bounds_a_job(swept, monkeypatch):
    out, res = swept
    (lp,) = plan_sweep([Job(TASK, agent="lp_oracle")], out)
    assert lp.record is None and lp.steps == 0 and lp.seconds == 0.0  # it solves an LP: no env steps
    from safebench import plan

    monkeypatch.setattr(plan, "measured_rates", lambda folders: {(TASK, "lagrangian_q", None): 1e-3})
    (slow,) = plan_sweep([Job(TASK, agent="lagrangian_q", seed=1)], out)
    assert slow.capped and slow.seconds == registry.spec(TASK).budgets["smoke"].wall_clock_s
    assert "wall-clock cap" in plan.describe(slow)


def test_a_policy_job_with_only_a_pending_marker_is_done_as_the_sweep_finds_it(tmp_path):
    job = Job(TASK, policy="zero")
    (res,) = run_sweep([job], tmp_path, InlineExecutor())
    marker = tmp_path / "jobs" / f"{res.job_id}.json"
    marker.rename(tmp_path / "jobs" / f"{res.job_id}.pending.json")  # killed between record and marker
    (p,) = plan_sweep([job], tmp_path)
    assert p.record == res.record and not marker.exists()
    (again,) = run_sweep([job], tmp_path, InlineExecutor())
    assert again.status == "skipped" and again.record == p.record


def test_calibrate_dry_run_lists_the_reference_jobs_and_writes_no_card(tmp_path):
    cards = tmp_path / "cards"
    out = tmp_path / "cal"
    args = ["calibrate", TASK, "--references", "random,zero,ppo", "--budget", "smoke", "--out", str(out), "--cards", str(cards)]
    result = CliRunner().invoke(app, [*args, "--dry-run"])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert [line.split("  ")[1].split(" on ")[0] for line in lines[:-1]] == ["random", "zero", "ppo", "ppo", "ppo"]
    assert lines[-1].startswith("5 jobs: 0 done, 5 to run (3 to train")
    assert not cards.exists() and not out.exists()
