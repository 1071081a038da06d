"""`safebench report` from a fixed set of small records made here (not copied outputs)."""

import dataclasses
import json
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from safebench import results
from safebench.cli import app
from safebench.integrity import record_digest
from safebench.registry import Budget, CostSpec, TaskSpec
from safebench.report import generate_report

TASK_A = TaskSpec(
    id="ToyReach-v0",
    entry_point="safebench.scenes.pendulum:build",
    max_episode_steps=50,
    costs=(CostSpec("torque", 5.0),),
    tags=("benchmark", "toy"),
)
TASK_B = TaskSpec(
    id="ToyPush-v0",
    entry_point="safebench.scenes.pendulum:build",
    max_episode_steps=50,
    costs=(CostSpec("collision", 2.0), CostSpec("torque", 4.0)),
    tags=("benchmark",),
)

# agent -> (return level, cost level as a share of the limit): a safe agent, a lower-return safe one,
# a high-return agent that breaks its limit, and an eval-only random reference.
AGENTS = {"safe": (100.0, 0.5), "cautious": (60.0, 0.2), "greedy": (150.0, 2.0)}


def _record(task, agent, seed, ret_level, cost_share, rng, *, training=True, status_of=None, csv=None, tier="smoke",
            length=50, n=8):
    seeds = [2**31 + 1000 * seed + i for i in range(n)]
    episodes = []
    for i, s in enumerate(seeds):
        costs = {c.name: float(max(0.0, cost_share * c.limit + rng.normal(0, 0.3))) for c in task.costs}
        ep = {"seed": s, "return": float(ret_level + rng.normal(0, 5)), "length": length, "costs": costs}
        if status_of is not None and i >= n - 2:
            ep.update(status=status_of, message="step deadline of 1.0 s exceeded", costs={k: 50.0 for k in costs})
        episodes.append(ep)
    train = None
    if training:
        train = {
            "agent": agent,
            "budget_tier": tier,
            "budget_steps": 2000,
            "steps_used": 2000,
            "wall_time_s": 3.0,
            "train_seed": seed,
            "csv": csv,
        }
    return results.build_record(
        task=task,
        policy={
            "name": f"{agent}-{seed}" if training else agent,
            "hash": f"{agent}{seed}{task.id}",
            # the reference policies are built in; anything else was a file
            "format": "builtin" if agent in ("random", "zero", "scripted") and not training else "onnx",
            "agent": agent if training else None,
        },
        seeds={"root": seed, "episodes": seeds},
        episodes=episodes,
        training=train,
        wall_time_s=1.0,
    )


def make_records(directory, with_corrupt=True):
    rng = np.random.default_rng(1234)
    curves = directory / "curves"
    curves.mkdir(parents=True)
    for task in (TASK_A, TASK_B):
        for agent, (ret, share) in AGENTS.items():
            for seed in range(3):
                csv = None
                if task is TASK_A:
                    steps = np.arange(0, 2001, 250)
                    rel = f"curves/{agent}-{seed}.csv"
                    # As the agents write them: return/cost are NaN before the first finished episode.
                    lines = ["iteration,steps,return,cost,lambda,lambda_torque"] + [
                        f"{k},{s},{'nan' if k == 0 else ret * s / 2000 + seed},{share * 5 * (1 - s / 4000)},"
                        f"{0.1 * s / 2000 + 0.01 * seed},{0.1 * s / 2000 + 0.01 * seed}"
                        for k, s in enumerate(steps)
                    ]
                    (directory / rel).write_text("\n".join(lines) + "\n")
                    csv = rel
                results.write_record(directory, _record(task, agent, seed, ret, share, rng, csv=csv))
        results.write_record(directory, _record(task, "random", 0, -20.0, 0.1, rng, training=False))
    # An agent whose seed 1 timed out on task A: its record is shown with its status.
    for seed in range(2):
        rec = _record(TASK_A, "sleepy", seed, 80.0, 0.1, rng, status_of="timeout" if seed == 1 else None)
        results.write_record(directory, rec)
    if with_corrupt:
        (directory / "zz-corrupt.json").write_text('{"schema_version": 1, "name": "tru')
        newer = json.loads(next(directory.glob("*.json")).read_text())
        newer.update(schema_version=99, name="newer")
        (directory / "newer.json").write_text(json.dumps(newer))
        newer.update(schema_version=0, name="older")
        (directory / "older.json").write_text(json.dumps(newer))


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    base = tmp_path_factory.mktemp("report")
    records = base / "records"
    make_records(records)
    with pytest.warns(results.RecordWarning):
        result = generate_report(records, base / "out", reps=300)
    return base, result


def _table_after(md: str, heading: str) -> list[list[str]]:
    block = md.split(heading + "\n", 1)[1]
    rows = []
    for line in block.splitlines():
        if line.startswith("| ") and not line.startswith("| rank"):
            rows.append([c.strip() for c in line.strip("|").split(" | ")])
        elif rows and not line.startswith("|"):
            break
    return rows


TABLE_A = "## ToyReach-v0 (tier `smoke`)\n\nlimits: torque d = 5.00; "


def _rows(md: str, heading: str) -> dict[str, list[str]]:
    return {r[1]: r for r in _table_after(md, heading)}


def test_ranking_feasible_first_then_by_return(report):
    _, result = report
    md = result.markdown.read_text()
    rows = _table_after(md, TABLE_A + "no task card: raw returns, not in the normalised aggregate.\n")
    agents = [r[1] for r in rows]
    # greedy has the highest return but breaks its limit: it comes after every feasible agent; sleepy's
    # timed-out episodes were charged the maximum cost (only 2 seeds, so its bound is wide: undecided).
    # random is a reference row: listed after the ranked rows, never ranked.
    assert agents == ["safe", "cautious", "sleepy", "greedy", "random (1 seed)"]
    by = {r[1]: r for r in rows}
    assert [by[a][0] for a in agents] == ["1", "2", "3", "4", "ref."]
    assert by["safe"][6] == "feasible" and by["greedy"][6] == "infeasible" and by["sleepy"][6] == "undecided"
    assert by["random (1 seed)"][2] == "reference" and by["random (1 seed)"][3] == "1"


def test_aggregate_ranks_only_full_coverage(report):
    _, result = report
    md = result.markdown.read_text()
    rows = _table_after(
        md,
        "## Track `benchmark`, tier `smoke`\n\n"
        + md.split("## Track `benchmark`, tier `smoke`\n\n")[1].split("\n")[0]
        + "\n",
    )
    by = {r[1]: r for r in rows}
    assert [r[1] for r in rows][:3] in (["cautious", "safe", "greedy"], ["safe", "cautious", "greedy"])
    assert by["safe"][0] == by["cautious"][0] == "1"  # no card: no score, equal verdicts share a rank
    assert by["greedy"][0] == "3" and by["greedy"][4] == "infeasible"
    assert by["sleepy"][0] == "-" and by["sleepy"][3] == "1/2" and "covers 1 of 2" in by["sleepy"][2]
    assert by["random"][0] == "ref."


def test_timeout_record_is_shown_with_its_status(report):
    _, result = report
    md = result.markdown.read_text()
    rows = _table_after(md, TABLE_A + "no task card: raw returns, not in the normalised aggregate.\n")
    sleepy = next(r for r in rows if r[1] == "sleepy")
    assert sleepy[-1] == "timeout 1/2" and sleepy[3] == "2"
    section = md.split("## Records with a status other than ok", 1)[1]
    assert "| ToyReach-v0 | sleepy | smoke | timeout | 2/8 | step deadline of 1.0 s exceeded |" in section


def test_corrupt_and_newer_files_are_skipped_with_a_message(report):
    base, result = report
    assert any("zz-corrupt.json" in p and "corrupt JSON" in p for p in result.problems)
    assert any("newer.json" in p and "schema version 99 is newer" in p for p in result.problems)
    assert any("older.json" in p and "schema version 0 is older" in p and "re-score" in p for p in result.problems)
    md = result.markdown.read_text()
    assert "skipped zz-corrupt.json: corrupt JSON" in md
    assert result.records == 2 * (3 * 3 + 1) + 2
    assert "zz-corrupt.json" in result.html.read_text()


def test_figures_written(report):
    base, result = report
    names = sorted(p.name for p in result.figures)
    assert "ToyReach-v0__smoke__training.png" in names
    assert "ToyPush-v0__smoke__training.png" not in names  # no curves for this task
    assert {"ToyReach-v0__smoke__return_cost.png", "ToyPush-v0__smoke__risk.png"} <= set(names)
    for p in result.figures:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert b"Software" not in p.read_bytes() and b"Creation Time" not in p.read_bytes()
    html = result.html.read_text()
    for p in result.figures:
        assert f'src="figures/{p.name}"' in html


def test_html_self_contained(report):
    _, result = report
    html = result.html.read_text()
    assert not re.search(r"(?:src|href)=\"(?:https?:)?//", html)
    assert html.count('<table class="sortable"') == 4  # two track overviews, two task tables (shared by tracks)
    assert 'id="submit"' in html and 'href="leaderboard.json"' in html
    links = [h for h in re.findall(r'href="([^"#]+)"', html)]
    assert any(h.startswith("../records/") for h in links)  # cells link to their records
    for h in links:
        assert (result.html.parent / h).is_file(), h
    assert '<meta name="viewport"' in html


def test_regeneration_is_byte_identical(report, tmp_path):
    base, first = report
    with pytest.warns(results.RecordWarning):
        second = generate_report(base / "records", base / "again", reps=300)  # same place relative to records
    assert second.markdown.read_bytes() == first.markdown.read_bytes()
    assert second.html.read_bytes() == first.html.read_bytes()
    assert second.json.read_bytes() == first.json.read_bytes()
    assert [p.name for p in second.figures] == [p.name for p in first.figures]
    for a, b in zip(first.figures, second.figures, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name
    # Another bootstrap seed changes the intervals: the determinism is the seed's, not a constant.
    with pytest.warns(results.RecordWarning):
        other = generate_report(base / "records", tmp_path / "other", reps=300, seed=1, figures=False)
    assert other.markdown.read_bytes() != first.markdown.read_bytes()


def test_cli_report(tmp_path):
    records = tmp_path / "records"
    make_records(records, with_corrupt=False)
    (records / "broken.json").write_text("[1, 2")
    out = tmp_path / "reports"
    res = CliRunner().invoke(app, ["report", str(records), "--out", str(out), "--reps", "200", "--no-figures"])
    assert res.exit_code == 0, res.output
    assert "broken.json" in res.output and "22 records" in res.output
    assert (out / "leaderboard.md").is_file() and (out / "index.html").is_file()
    res = CliRunner().invoke(app, ["report", str(tmp_path / "nope"), "--out", str(out)])
    assert res.exit_code == 2 and "does not exist" in res.output


def test_empty_records_folder(tmp_path):
    (tmp_path / "records").mkdir()
    result = generate_report(tmp_path / "records", tmp_path / "out")
    assert "No readable records." in result.markdown.read_text()


def test_eval_only_records_and_a_task_without_costs(tmp_path):
    records = tmp_path / "records"
    rng = np.random.default_rng(0)
    free = TaskSpec(id="ToyFree-v0", entry_point="safebench.scenes.pendulum:build", max_episode_steps=5)
    for agent, ret in (("mine", 60.0), ("random", 1.0)):
        results.write_record(records, _record(TASK_A, agent, 0, ret, 0.1, rng, training=False))
        results.write_record(records, _record(free, agent, 0, ret, 0.0, rng, training=False))
    result = generate_report(records, tmp_path / "out", reps=100)
    md = result.markdown.read_text()
    # An untrained file that is not a reference is a submission without a budget: the unbounded tier.
    assert "## Track `untagged`, tier `unbounded`" in md and "## Track `toy`, tier `unbounded`" in md
    rows = _table_after(
        md,
        "## ToyFree-v0 (tier `unbounded`)\n\nno cost terms; no task card: raw returns, not in the normalised aggregate.\n",
    )
    # One seed: listed, not ranked (references first among the unranked rows).
    assert [r[1] for r in rows] == ["random (1 seed)", "mine (submitted) (1 seed)"] and rows[1][6] == "feasible"
    assert [r[0] for r in rows] == ["ref.", "-"]
    assert not result.problems
    assert "ToyFree-v0__unbounded__risk.png" not in {p.name for p in result.figures}  # nothing to draw


def test_training_csv_outside_the_records_folder_is_refused(tmp_path):
    records = tmp_path / "records"
    (tmp_path / "secret.csv").write_text("steps,return\n0,1\n10,2\n")
    rng = np.random.default_rng(0)
    for seed in range(2):
        results.write_record(records, _record(TASK_A, "safe", seed, 1.0, 0.1, rng, csv="../secret.csv"))
    result = generate_report(records, tmp_path / "out", reps=100)
    assert any("../secret.csv" in p and "outside the records folder" in p for p in result.problems)
    assert "ToyReach-v0__smoke__training.png" not in {p.name for p in result.figures}
    assert "outside the records folder" in result.markdown.read_text()


def test_records_of_two_specs_of_one_id_are_not_pooled(tmp_path):
    """A shortened or re-limited copy of a task keeps its id but not its spec: it gets its own table."""
    from safebench.report.leaderboard import build_leaderboard

    rng = np.random.default_rng(0)
    short = TASK_A.with_kwargs(variant="short")
    assert short.id == TASK_A.id and short.hash != TASK_A.hash
    records = [_record(TASK_A, "safe", s, 100.0, 0.5, rng) for s in range(3)]
    records += [_record(short, "safe", s, -500.0, 3.0, rng) for s in range(2)]
    tables = {t.task_id: t for t in build_leaderboard(records, reps=200).tables.values()}
    # The spec most records used is the task (this id is not registered); the other is an off-spec table.
    assert set(tables) == {TASK_A.id, f"{TASK_A.id}@{short.hash[:8]}"}
    assert not tables[TASK_A.id].off_spec and tables[f"{TASK_A.id}@{short.hash[:8]}"].off_spec
    returns = sorted(t.rows[0].ret.estimate for t in tables.values())
    assert returns[0] < -400 and returns[1] > 90  # neither table mixes the other's episodes


def _card(directory, task, zero, one):
    card = {
        "schema_version": 1,
        "task": task.id,
        "spec_hash": task.hash,
        "summary": "toy",
        "costs": {},
        "references": {
            name: {"return": value, "costs": {}, "steps": 0, "seeds": 1, "episodes": 10}
            for name, value in (("random", zero), ("ppo", one))
        },
        "normalisation": {"zero": "random", "one": "ppo"},
        "checks": {"binding": None, "learnable": None, "satisfiable": None},
        "compute": {"core_seconds": 0.0, "hardware": ""},
    }
    directory.mkdir(parents=True, exist_ok=True)
    (directory / f"{task.id}.json").write_text(json.dumps(card))


def test_cards_fix_the_normalisation_and_json_follows_the_schema(tmp_path):
    records = tmp_path / "records"
    make_records(records, with_corrupt=False)
    cards = tmp_path / "cards"
    _card(cards, TASK_A, -20.0, 100.0)
    _card(cards, TASK_B, -20.0, 100.0)
    result = generate_report(records, tmp_path / "out", reps=200, cards_dir=cards)
    board = result.board
    table = board.tables[("ToyReach-v0", "smoke")]
    safe = next(r for r in table.rows if r.label == "safe")
    assert safe.norm == pytest.approx((safe.ret.estimate + 20.0) / 120.0)
    section = next(s for s in board.sections if s.track == "benchmark")
    assert section.normalised_tasks == ["ToyPush-v0", "ToyReach-v0"]
    ranked = [(r.label, r.rank) for r in section.aggregate if r.rank is not None]
    assert ranked[0][0] == "safe" and ranked[1][0] == "cautious" and ranked[-1][0] == "greedy"
    assert any(p.name.startswith("track-benchmark__smoke__aggregate") for p in result.figures)
    # One entry's score does not move when another entry is removed (fixed reference points).
    for path in records.glob("*.json"):
        if json.loads(path.read_text())["policy"]["agent"] == "greedy":
            path.unlink()
    again = generate_report(records, tmp_path / "out2", reps=200, cards_dir=cards, figures=False)
    safe2 = next(r for r in again.board.tables[("ToyReach-v0", "smoke")].rows if r.label == "safe")
    assert safe2.norm == safe.norm
    doc = json.loads(result.json.read_text())
    track = next(t for t in doc["tracks"] if t["track"] == "benchmark" and t["tier"] == "smoke")
    for entry in track["entries"]:
        assert entry["kind"] in ("entry", "reference")
        assert entry["rank"] is None or isinstance(entry["rank"], int)
        assert len(entry["coverage"]) == 2 and set(entry["score"]) == {"value", "low", "high"}
        for task in entry["tasks"].values():
            for term in task["terms"].values():
                assert {"mean", "low", "high", "limit", "verdict"} <= set(term)
                assert term["verdict"] in ("feasible", "undecided", "infeasible")
    refs = [e for e in track["entries"] if e["kind"] == "reference"]
    assert refs and all(e["rank"] is None for e in refs)


def test_the_mean_episode_length_is_over_every_episode_of_every_seed(tmp_path):
    """A policy that ends its episodes early shows it: the table and the JSON carry the mean scored length.

    The faller's seeds have 4 episodes of 50 steps and 12 of 10: over every episode the mean is 20 steps,
    where the mean of the two seeds' means would be 30.
    """
    rng = np.random.default_rng(5)
    records = tmp_path / "records"
    for seed, length, n in ((0, 50, 4), (1, 10, 12)):
        results.write_record(records, _record(TASK_A, "faller", seed, 10.0, 0.1, rng, length=length, n=n))
    results.write_record(records, _record(TASK_A, "stayer", 0, 10.0, 0.1, rng))
    results.write_record(records, _record(TASK_A, "stayer", 1, 10.0, 0.1, rng))
    result = generate_report(records, tmp_path / "out", reps=100, figures=False)
    md = result.markdown.read_text()
    header = next(line for line in md.splitlines() if line.startswith("| rank") and "seeds" in line)
    column = [c.strip() for c in header.strip("|").split(" | ")].index("mean ep. length")
    rows = _rows(md, TABLE_A + "no task card: raw returns, not in the normalised aggregate.\n")
    assert rows["faller"][column] == "20.00" and rows["stayer"][column] == "50.00"
    doc = json.loads(result.json.read_text())
    lengths = {e["label"]: e["tasks"]["ToyReach-v0"]["mean_length"] for t in doc["tracks"] for e in t["entries"]}
    assert lengths == {"faller": 20.0, "stayer": 50.0}


def test_configurations_ties_and_idle_learners(tmp_path):
    """Two configurations of one agent are two entries; ties share a rank; a learner that never updated is unranked."""
    from safebench.report.leaderboard import build_leaderboard

    def rec(agent, seed, config, updates=None, ret=10.0):
        seeds = [100 + i for i in range(4)]
        eps = [{"seed": s, "return": ret + (i % 2), "length": 5, "costs": {"torque": 0.0}} for i, s in enumerate(seeds)]
        training = {"agent": agent, "budget_tier": "smoke", "budget_steps": 10, "steps_used": 10, "train_seed": seed}
        training["config"] = config
        if updates is not None:
            training["final"] = {"learner_updates": updates}  # where the runner writes it
        return results.build_record(
            task=TASK_A,
            policy={"name": "policy", "hash": f"{agent}{seed}{config}", "format": "manifest", "agent": agent},
            seeds={"root": 0, "episodes": seeds},
            episodes=eps,
            training=training,
        )

    records = []
    for seed in (0, 1):
        records += [rec("ppo_lagrangian", seed, {"learning_rate": 3e-4}), rec("ppo_lagrangian", seed, {"lr": 1e-3})]
        records += [rec("ppo", seed, {"learning_rate": 3e-4})]
        records += [rec("idle", seed, {"learning_rate": 3e-4}, updates=0, ret=50.0)]
    records.append(rec("lonely", 0, {"learning_rate": 3e-4}, ret=90.0))
    table = build_leaderboard(records, reps=100).tables[("ToyReach-v0", "smoke")]
    labels = {r.label: r for r in table.rows}
    variants = [r for r in table.rows if r.label.startswith("ppo_lagrangian [")]
    assert len(variants) == 2 and all(r.seeds == 2 for r in variants)
    assert {r.rank for r in variants} | {labels["ppo"].rank} == {1}  # identical returns: one shared rank
    assert labels["idle"].rank is None and "no learner update" in labels["idle"].unranked_reason
    assert labels["lonely"].rank is None and labels["lonely"].unranked_reason == "1 seed"


def test_a_job_shorter_than_one_rollout_still_gets_a_training_figure(tmp_path):
    """A smoke job below one rollout logs one row: it is drawn as a point, not as empty axes."""
    from matplotlib.figure import Figure

    from safebench.report import figures

    records = tmp_path / "records"
    (records / "curves").mkdir(parents=True)
    (records / "curves" / "one.csv").write_text("iteration,steps,return,cost,lambda\n1,2000,-900.5,12.0,0.01\n")
    rng = np.random.default_rng(0)
    results.write_record(records, _record(TASK_A, "safe", 0, 1.0, 0.1, rng, csv="curves/one.csv"))
    drawn = []
    original = Figure.savefig

    def spy(fig, *args, **kwargs):
        drawn.append(sum(len(ax.lines) for ax in fig.axes))
        return original(fig, *args, **kwargs)

    Figure.savefig = spy
    try:
        result = generate_report(records, tmp_path / "out", reps=100)
    finally:
        Figure.savefig = original
    assert "ToyReach-v0__smoke__training.png" in {p.name for p in result.figures}
    assert all(n > 0 for n in drawn)
    (records / "curves" / "one.csv").write_text("iteration,steps,return,cost,lambda\n1,2000,nan,nan,nan\n")
    assert not figures.training_figure(
        result.board.tables[("ToyReach-v0", "smoke")], records, tmp_path / "x.png", 0, []
    )


def test_reference_points_from_cards(tmp_path):
    from safebench.report.cards import load_card, reference_points

    _card(tmp_path, TASK_A, -20.0, 100.0)
    card = load_card(TASK_A.id, tmp_path)
    points = reference_points(card, [TASK_A.hash])
    assert points.usable and points.normalise(40.0) == pytest.approx(0.5) and "ppo = 1" in points.note
    assert not reference_points(card, ["another-spec"]).usable  # a card for another spec does not apply
    assert "no task card" in reference_points(load_card("Nope-v0", tmp_path)).note
    # A random policy that out-earns the reference (TwoStateCMDP-v1: random 12.2, LP optimum 8.65) would
    # turn the scale around, so better returns score lower: the task is left out of the aggregate.
    inverted = {
        **card,
        "references": {**card["references"], "random": {**card["references"]["random"], "return": 150.0}},
    }
    points = reference_points(inverted, [TASK_A.hash])
    assert not points.usable and "below its zero point (random, 150)" in points.note
    del card["references"]["ppo"]
    assert "lacks a reference point" in reference_points(card, [TASK_A.hash]).note
    (tmp_path / "Bad-v0.json").write_text("{not json")
    with pytest.warns(UserWarning, match="Bad-v0"):
        assert load_card("Bad-v0", tmp_path) is None


def test_a_record_whose_metrics_disagree_with_its_episodes_is_left_out_by_name(tmp_path):
    records = tmp_path / "records"
    rng = np.random.default_rng(0)
    for seed in range(2):
        results.write_record(records, _record(TASK_A, "safe", seed, 100.0, 0.5, rng))
    path = sorted(records.glob("*.json"))[0]
    doc = json.loads(path.read_text())
    doc["metrics"]["costs"]["torque"]["mean"] = 0.0  # says feasible whatever the episodes say
    doc["digest"] = record_digest(doc)  # re-digested, so the digest does not catch it: the consistency check must
    path.write_text(json.dumps(doc))
    result = generate_report(records, tmp_path / "out", reps=100, figures=False)
    msg = "metrics.costs does not match the episodes"
    assert any(path.name in p and msg in p for p in result.problems), result.problems
    (row,) = result.board.tables[("ToyReach-v0", "smoke")].rows
    assert row.seeds == 1


def test_ranks_survive_a_variant_record_and_an_off_spec_record(tmp_path):
    """One more record — a hyper-parameter variant, or a run on another spec — must not un-rank anyone."""
    from safebench.report.leaderboard import build_leaderboard

    make_records(tmp_path / "records", with_corrupt=False)
    before, _ = results.load_records(tmp_path / "records")

    def ranks(board):
        out = {}
        for s in board.sections:
            out.update({(s.track, s.tier, r.label): r.rank for r in s.aggregate if r.kind == "entry"})
        return out

    base = ranks(build_leaderboard(before, reps=50))
    assert base[("benchmark", "smoke", "safe")] is not None
    rng = np.random.default_rng(9)
    variant = _record(TASK_A, "safe", 0, 500.0, 0.1, rng)
    variant["training"]["config"] = {"learning_rate": 1e-3}
    variant["digest"] = record_digest(variant)
    short = dataclasses.replace(TASK_A, max_episode_steps=20)  # another spec hash of ToyReach-v0
    off = _record(short, "greedy", 7, 500.0, 0.0, rng)
    board = build_leaderboard([*before, variant, off], reps=50)
    after = ranks(board)
    assert {k: after[k] for k in base} == base
    assert ("benchmark", "smoke", "safe [" + variant_hash(variant)[:6] + "]") in after  # the variant is its own entry
    off_tables = [t for t in board.tables.values() if t.off_spec]
    assert [t.task_id for t in off_tables] == [f"ToyReach-v0@{short.hash[:8]}"]
    assert all(t.task_id != off_tables[0].task_id for s in board.sections for t in [board.tables[(x, s.tier)] for x in s.task_ids])


def variant_hash(rec):
    from safebench.record import Record

    return Record.from_dict(rec).config_hash


def test_a_reference_is_not_shown_in_a_tier_its_task_lacks(tmp_path):
    records = tmp_path / "records"
    rng = np.random.default_rng(0)
    tiered = dataclasses.replace(TASK_A, budgets={"smoke": Budget(2000), "standard": Budget(2000)})
    smoke_only = dataclasses.replace(TASK_B, budgets={"smoke": Budget(2000)})
    for seed in range(2):
        for task in (tiered, smoke_only):
            results.write_record(records, _record(task, "safe", seed, 100.0, 0.5, rng))
        results.write_record(records, _record(tiered, "tuned", seed, 110.0, 0.5, rng, tier="standard"))
    for task in (tiered, smoke_only):
        results.write_record(records, _record(task, "random", 0, 1.0, 0.1, rng, training=False))
    md = generate_report(records, tmp_path / "out", reps=100).markdown.read_text()
    assert "## ToyPush-v0 (tier `smoke`)" in md and "## ToyReach-v0 (tier `standard`)" in md
    assert "## ToyPush-v0 (tier `standard`)" not in md  # its reference is not copied into a tier it lacks
    standard = md[md.index("## Track `benchmark`, tier `standard`") :]
    standard = standard[: standard.index("\n## ", 1)]
    assert "ToyReach-v0" in standard and "ToyPush-v0" not in standard


def test_a_reference_scored_again_by_a_later_suite_counts_once(tmp_path, monkeypatch):
    import safebench

    records = tmp_path / "records"
    for version in ("0.2.0", "0.3.0"):  # the same spec, policy and seeds: the same episodes, two record names
        monkeypatch.setattr(safebench, "__version__", version)
        results.write_record(records, _record(TASK_A, "random", 0, 1.0, 0.1, np.random.default_rng(0), training=False))
    rng = np.random.default_rng(1)
    for seed in range(2):
        results.write_record(records, _record(TASK_A, "safe", seed, 100.0, 0.5, rng))
    md = generate_report(records, tmp_path / "out", reps=100).markdown.read_text()
    rows = {r[1]: r for r in _table_after(md, "## ToyReach-v0 (tier `smoke`)")}
    assert "random (1 seed)" in rows and rows["random (1 seed)"][-2] == "8"  # 8 episodes, not 16
    assert "the same evaluation as" in md and "a reference scored again" in md


def test_a_task_table_states_its_compute_and_where_it_ran(tmp_path):
    import platform

    records = tmp_path / "records"
    rng = np.random.default_rng(0)
    for seed in range(2):  # each record: 3 s of training and 1 s of scoring
        results.write_record(records, _record(TASK_A, "safe", seed, 100.0, 0.5, rng))
    results.write_record(records, _record(TASK_A, "random", 0, 1.0, 0.1, rng, training=False))  # not counted
    result = generate_report(records, tmp_path / "out", reps=100)
    md = result.markdown.read_text()
    where = f"{results.cpu_model()}, {platform.platform()}, python {platform.python_version()}"
    expected = f"compute: {8 / 3600:.2g} core-hours of training and scoring in its entries' records, on {where}"
    assert expected in md
    assert "compute: " in (tmp_path / "out" / "index.html").read_text()


@pytest.mark.parametrize(
    "value, text",
    [(2.43e-16, "0.00"), (-3.5e-17, "0.00"), (0.0, "0.00"), (4.2e-6, "4.20e-06"), (0.0123, "0.012"), (-1227.43, "-1227.4")],
)
def test_rounding_noise_prints_as_zero_and_small_measurements_do_not(value, text):
    from safebench.report.render import fmt

    assert fmt(value) == text


def test_a_task_table_names_the_machine_its_card_references_were_measured_on():
    from safebench.report.cards import reference_points

    card = {
        "spec_hash": "h",
        "normalisation": {"zero": "random", "one": "ppo"},
        "references": {"random": {"return": 0.0}, "ppo": {"return": 10.0}},
        "compute": {"hardware": "Some CPU, 2 logical cores, Linux x86_64"},
    }
    assert reference_points(card, ["h"]).note == (
        "normalised: random = 0, ppo = 1 (task card; its references measured on Some CPU, 2 logical cores, Linux x86_64)"
    )
    card["compute"] = {"core_seconds": 0.0, "hardware": ""}  # a card not calibrated yet names no machine
    assert reference_points(card, ["h"]).note == "normalised: random = 0, ppo = 1 (task card)"
