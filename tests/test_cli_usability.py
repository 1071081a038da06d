"""The command as a new user meets it: version, listing, typo suggestions, help, following and rerunning training."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

import safebench
from safebench import progress
from safebench.cli import app
from safebench.cli_training import SweepFollower, read_rows

runner = CliRunner()


def test_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.output.strip() == f"safebench {safebench.__version__}"


def test_list_json_has_every_task_with_its_hash():
    result = runner.invoke(app, ["list", "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.output)
    assert [d["id"] for d in doc] == [t.id for t in safebench.list_tasks()]
    assert all(d["hash"] == safebench.spec(d["id"]).hash for d in doc)


def test_piped_list_keeps_every_id_whole_on_one_line():
    result = runner.invoke(app, ["list"])  # CliRunner's output is not a terminal
    lines = result.output.splitlines()
    for task in safebench.list_tasks():
        row = [line for line in lines if f" {task.id} " in line]
        assert len(row) == 1 and task.description in row[0]


@pytest.mark.parametrize(
    ("args", "hint"),
    [
        (["list", "--tag", "manipulaton"], "Did you mean manipulation?"),
        (["score", "zero", "--tag", "clasic"], "Did you mean classic"),
        (["train", "ppo", "--task", "SafePendulum-v0", "--budget", "smok"], "Did you mean smoke?"),
    ],
)
def test_typos_in_tags_and_tiers_are_errors_with_suggestions(args, hint):
    result = runner.invoke(app, args)
    assert result.exit_code == 2 and hint in result.output, result.output


def test_an_unknown_tag_never_widens_a_sweep_to_every_task(tmp_path):
    baseline = Path(__file__).resolve().parent.parent / "baselines" / "ppo.toml"
    out = tmp_path / "sweep"
    result = runner.invoke(app, ["sweep", str(baseline), "--tag", "manipulaton", "--out", str(out)])
    assert result.exit_code == 2 and "Did you mean manipulation?" in result.output
    assert not out.exists()


def test_help_shows_flags_as_flags():
    for command in [[], *([name] for name in ("list", "score", "train", "sweep", "video", "report", "export"))]:
        result = runner.invoke(app, [*command, "--help"])
        assert result.exit_code == 0, result.output
        assert "<bool>" not in result.output and "BOOLEAN" not in result.output
    assert "--trust-code " in runner.invoke(app, ["score", "--help"]).output


def test_tensorboard_groups():
    assert progress.tensorboard_tag("return") == "rollout/return"
    assert progress.tensorboard_tag("cost_torque") == "rollout/cost_torque"
    assert progress.tensorboard_tag("steps_per_s") == "time/steps_per_s"
    assert progress.tensorboard_tag("lambda_torque") == "train/lambda_torque"
    assert progress.tensorboard_tag("pg_loss") == "train/pg_loss"


def test_observers_see_rows_and_a_failing_one_is_dropped():
    seen = []

    def broken(row):
        raise RuntimeError("boom")

    with progress.observing(seen.append), progress.observing(broken):
        progress.notify({"steps": 1})
        progress.notify({"steps": 2})
    progress.notify({"steps": 3})
    assert seen == [{"steps": 1}, {"steps": 2}]
    assert progress._observers == []


def test_progress_line_names_steps_rate_return_costs_and_multipliers():
    from rich.console import Console

    follow = progress.TrainingProgress("job", 1000, Console(file=io.StringIO()), terminal=False)
    row = {"iteration": 2, "steps": 500, "steps_per_s": 250.0, "return": -3.5, "cost_torque": 4.0,
           "lambda_torque": 0.25, "pg_loss": 0.1}  # fmt: skip
    line = follow.line(row)
    for part in ("iter 2", "steps 500/1000", "250 steps/s", "ETA", "return -3.5", "cost_torque 4", "λ_torque 0.25"):
        assert part in line, line


def test_progress_eta_follows_the_runs_own_clock_when_rows_are_read_late():
    from rich.console import Console

    # A sweep reads a job's rows from train.csv in batches: each row's ETA must come from its own
    # wall_time_s, not from when the follower happens to print it.
    follow = progress.TrainingProgress("job", 10_000, Console(file=io.StringIO()), terminal=False)
    first = follow.line({"iteration": 1, "steps": 1000, "wall_time_s": 10.0})
    second = follow.line({"iteration": 2, "steps": 2000, "wall_time_s": 20.0})
    assert "ETA 1m30s" in first and "ETA 1m20s" in second, (first, second)


def test_read_rows_leaves_a_half_written_line(tmp_path):
    csv = tmp_path / "train.csv"
    csv.write_text("iteration,steps\n1,100\n2,2")
    assert read_rows(csv) == [{"iteration": "1", "steps": "100"}]
    csv.write_text("iteration,steps\n1,100\n2,200\n")
    assert [r["steps"] for r in read_rows(csv)] == ["100", "200"]
    assert read_rows(tmp_path / "missing.csv") == []


def test_sweep_follower_prints_each_new_iteration_once(tmp_path):
    from rich.console import Console

    from safebench.runner import Job

    job = Job("SafePendulum-v0", agent="ppo", seed=0, budget="smoke")
    run = tmp_path / "runs" / job.id
    run.mkdir(parents=True)
    console = Console(record=True, file=io.StringIO(), force_terminal=False)
    follower = SweepFollower(tmp_path, console, lambda: "jobs")
    follower.start(job)
    (run / "train.csv").write_text("iteration,steps,return\n1,1000,-5\n")
    follower.poll()
    (run / "train.csv").write_text("iteration,steps,return\n1,1000,-5\n2,2000,-4\n")
    follower.end(job)
    text = console.export_text()
    assert text.count("iter 1") == 1 and text.count("iter 2") == 1 and "steps 2000/2000" in text


@pytest.mark.slow
def test_train_follows_reruns_with_force_and_exports_what_it_prints(tmp_path, monkeypatch):
    out = tmp_path / "train"
    args = ["train", "ppo_lagrangian", "--task", "SafePendulum-v0", "--out", str(out), "--set", "rollout_steps=512"]
    first = runner.invoke(app, args)
    assert first.exit_code == 0, first.output
    iterations = [line for line in first.output.splitlines() if "  iter " in line]
    assert len(iterations) == 4 and "steps 2000/2000" in iterations[-1] and "λ_torque" in iterations[-1]
    printed = {line.split(":", 1)[0]: line.split(":", 1)[1].strip() for line in first.output.splitlines()
               if line.split(":", 1)[0] in ("record", "submission", "checkpoint")}  # fmt: skip
    assert set(printed) == {"record", "submission", "checkpoint"}
    entered = []
    with monkeypatch.context() as m:  # a job that will not run gets no progress bar
        m.setattr(progress.TrainingProgress, "__enter__", lambda self: entered.append(self) or self)
        again = runner.invoke(app, args)
    assert entered == []
    assert "finished before" in again.output and "  iter " not in again.output
    forced = runner.invoke(app, [*args, "--force"])
    assert forced.exit_code == 0 and "  iter 4" in forced.output
    assert len(list((out / "records").glob("*.json"))) == 1  # the rerun replaced the record, not added one
    exported = runner.invoke(app, ["export", printed["record"], "--format", "onnx", "--out", str(tmp_path / "p.onnx")])
    assert exported.exit_code == 0, exported.output
    scored = runner.invoke(app, ["score", str(tmp_path / "p.onnx"), "--task", "SafePendulum-v0", "-n", "1",
                                 "--out", str(tmp_path / "scored")])  # fmt: skip
    assert scored.exit_code == 0, scored.output
    events = list((out / "runs").glob("*/tensorboard/events.*"))
    if events:  # TensorBoard is optional: where it is installed, tags are grouped
        ea = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
        acc = ea.EventAccumulator(str(events[0].parent))
        acc.Reload()
        tags = acc.Tags()["scalars"]
        assert "rollout/return" in tags and "train/lambda_torque" in tags
        assert all(t.split("/")[0] in ("rollout", "time", "train") for t in tags)
