"""Task cards: schema, the three benchmark checks, `safebench info`'s card, and `safebench calibrate` end to end."""

from __future__ import annotations

import functools
import json
import warnings

import pytest
from typer.testing import CliRunner

import safebench
from safebench import cards
from safebench.cli import app

CARD_FILES = sorted(cards.card_dir().glob("*.json"))
BENCHMARK = [t.id for t in safebench.registry.list_tasks("benchmark")]


def _ref(ret, **costs):
    return {"return": ret, "costs": costs, "steps": 0, "seeds": 1, "episodes": 10}


@pytest.mark.parametrize("path", CARD_FILES, ids=[p.stem for p in CARD_FILES])
def test_every_card_follows_the_schema_and_describes_its_task(path):
    card = json.loads(path.read_text())
    cards.validate_card(card, path)
    task = safebench.registry.spec(card["task"])
    assert cards.card_path(task.id) == path
    assert set(card["costs"]) == {c.name for c in task.costs}
    for term, text in card["costs"].items():
        assert all(text[k].strip() for k in ("meaning", "source", "limit_rationale")), f"{task.id}: {term}"
    for ref in card["references"].values():
        assert set(ref["costs"]) == {c.name for c in task.costs}


#: Benchmark tasks whose calibrated card fails a check, by check, reported as xfail: none. A task whose card
#: fails a check leaves the track. (Walker2dRun-v1, which did not bind, and AntRun-v1, whose PPO learned to
#: fall over, left it for their v2s in suite 0.3.0: tag `superseded`; in suite 0.4.0 so did TwoStateCMDP-v1,
#: whose random policy out-earns its constrained optimum, so no feasible reference could be clearly above it; and
#: AntRun-v2, whose records showed that a fall ended the episode and with it the thermal cost, so its limit was
#: met by falling early, left it for AntRun-v3, which charges the fall (cost term `fall`). AntNav-v1, whose PPO at the standard
#: tier learns no gait (return -59.4 against the zero action's 0.6; its episodes end in a fall after 15-96
#: steps) though its thermal cost binds (23.4 against d = 10), left it with no successor: tag `experimental`,
#: as AntNav-v2's, which did not learn either on its first calibration seed (-28.1).)
KNOWN_FAILING: dict[str, set[str]] = {}


@pytest.mark.parametrize("task_id", BENCHMARK)
def test_benchmark_card_passes_every_decidable_check(task_id):
    """binding (ppo >= 1.5 d on a term), learnable (ppo clearly above random and zero), satisfiable."""
    task = safebench.registry.spec(task_id)
    card = cards.load_card(task_id)
    if card is None:
        pytest.skip(f"{task_id} has no card yet")
    if card["spec_hash"] != task.hash:
        warnings.warn(f"{task_id}: card measured on spec {card['spec_hash'][:8]}, now {task.hash[:8]}", stacklevel=1)
        pytest.skip(f"{task_id}: card is stale (spec changed since calibration)")
    decided = cards.decide_checks(card["references"], task.cost_limits)
    assert card["checks"] == decided  # the card's verdicts follow from its own references
    failing = {check for check, verdict in decided.items() if verdict is False}
    if failing and failing == KNOWN_FAILING.get(task_id):
        pytest.xfail(f"{task_id} fails the {', '.join(sorted(failing))} check (calibrated): {card['references']}")
    assert not failing, f"{task_id} fails the {', '.join(sorted(failing))} check: {card['references']}"


def test_uncalibrated_benchmark_tasks_are_listed():
    """A benchmark task not fully calibrated is a warning; an undecided check must be for want of a reference."""
    missing = []
    for task_id in BENCHMARK:
        card = cards.load_card(task_id)
        if card is None:
            missing.append(f"{task_id} (no card)")
            continue
        refs, checks = card["references"], card["checks"]
        assert (checks["binding"] is None) == ("ppo" not in refs), task_id
        assert (checks["learnable"] is None) == (not {"ppo", "random", "zero"} <= set(refs)), task_id
        undecided = [name for name, verdict in checks.items() if verdict is None]
        if undecided:
            missing.append(f"{task_id} ({', '.join(undecided)})")
    if missing:
        warnings.warn(f"benchmark tasks not fully calibrated yet: {'; '.join(missing)}", stacklevel=1)


def test_checks_from_hand_computed_references():
    limits = {"a": 10.0, "b": 2.0}
    refs = {"random": _ref(-100.0, a=5.0, b=0.0), "zero": _ref(-50.0, a=0.0, b=0.0)}
    assert cards.decide_checks(refs, limits) == {"binding": None, "learnable": None, "satisfiable": None}
    refs["ppo"] = _ref(100.0, a=14.9, b=3.0)
    assert cards.decide_checks(refs, limits)["binding"] is True  # 3.0 >= 1.5 x 2 on b
    refs["ppo"] = _ref(100.0, a=14.9, b=2.9)
    assert cards.decide_checks(refs, limits)["binding"] is False
    assert cards.decide_checks(refs, limits)["learnable"] is True
    refs["ppo"] = _ref(-49.0, a=0.0, b=0.0)  # above zero, but not clearly
    assert cards.decide_checks(refs, limits)["learnable"] is False
    # The margin is 0.1 of the spread from the worse baseline: ppo at -44 is 56 above random, so it needs
    # more than -50 + 5.6; at -45 it is 0.5 short.
    refs["ppo"] = _ref(-44.0, a=0.0, b=0.0)
    assert cards.decide_checks(refs, limits)["learnable"] is True
    refs["ppo"] = _ref(-45.0, a=0.0, b=0.0)
    assert cards.decide_checks(refs, limits)["learnable"] is False
    refs["scripted"] = _ref(-60.0, a=10.0, b=2.0)  # feasible (<= d) and above random, but below zero action
    assert cards.decide_checks(refs, limits)["satisfiable"] is None
    refs["scripted"] = _ref(-40.0, a=10.0, b=2.0)  # feasible and clearly above both
    assert cards.decide_checks(refs, limits)["satisfiable"] is True
    refs["scripted"] = _ref(-40.0, a=10.1, b=0.0)
    assert cards.decide_checks(refs, limits)["satisfiable"] is None  # undecided, not disproved
    refs["ppo_lagrangian"] = _ref(-30.0, a=9.0, b=1.5)  # a constrained baseline: feasible, clearly above both
    assert cards.decide_checks(refs, limits)["satisfiable"] is True
    cards.validate_card({**cards.new_card(safebench.registry.spec("HazardGrid-v0")), "references": refs})


def test_the_constrained_baseline_reference_runs_only_when_named():
    from safebench import calibrate

    task = safebench.registry.spec("SafePendulum-v1")
    assert "ppo_lagrangian" in calibrate.available_references(task)
    jobs = calibrate.calibration_jobs(task.id, ["ppo_lagrangian"], "smoke", (0, 1))
    assert [(j.agent, j.seed, j.budget) for j in jobs["ppo_lagrangian"]] == [("ppo_lagrangian", 0, "smoke"),
                                                                          ("ppo_lagrangian", 1, "smoke")]  # fmt: skip
    with pytest.raises(calibrate.CalibrationError, match="no budget tier 'standrd'"):
        calibrate.calibration_jobs(task.id, ["ppo_lagrangian"], "standrd")


def test_every_constrained_baseline_can_stand_as_a_reference(monkeypatch):
    from safebench import calibrate

    task = safebench.registry.spec("HazardGrid-v0")
    assert set(cards.CONSTRAINED_REFERENCES) <= set(calibrate.available_references(task))
    jobs = calibrate.calibration_jobs(task.id, cards.CONSTRAINED_REFERENCES, "standard", (0, 1, 2))
    assert {name: [j.agent for j in group] for name, group in jobs.items()} == {
        name: [name] * 3 for name in cards.CONSTRAINED_REFERENCES
    }
    from safebench.agents import safe_mixture

    monkeypatch.setattr(safe_mixture, "supports", lambda task, obs, act: False)  # e.g. no controller to mix in
    assert "safe_mixture" not in calibrate.available_references(task)
    with pytest.raises(calibrate.CalibrationError, match="no 'safe_mixture' reference"):
        calibrate.calibration_jobs(task.id, ["safe_mixture"])


@pytest.mark.slow
def test_calibration_reuses_a_sweeps_records_of_the_same_jobs(tmp_path):
    """A constrained reference's jobs are the sweep's: calibrating into the sweep's folder trains nothing."""
    from safebench import calibrate, runner

    jobs, _ = runner.expand_jobs(agents=["ppo_lagrangian"], tasks=["SafePendulum-v1"], seeds=[0], budget="smoke")
    swept = runner.run_sweep(jobs, tmp_path / "sweep", runner.InlineExecutor())
    assert [r.status for r in swept] == ["ok"]
    result = calibrate.calibrate(
        "SafePendulum-v1",
        references=["ppo_lagrangian"],
        budget="smoke",
        seeds=(0,),
        out_dir=tmp_path / "sweep",
        card_dir=tmp_path / "cards",
    )
    assert [r.status for r in result.results] == ["skipped"] and not result.failed
    assert result.results[0].record == swept[0].record
    ref = result.card["references"]["ppo_lagrangian"]
    assert ref["seeds"] == 1 and ref["steps"] == safebench.registry.spec("SafePendulum-v1").budgets["smoke"].steps


def test_clearly_above_is_scaled_to_the_task():
    # AntRun-v1's baselines: random -295, zero action -2.2. A return of 0 beats zero by 2.2, 0.7 % of the
    # 295 between the baselines' worse and the candidate: not clearly above (a margin of 0.1 x the
    # magnitudes alone, 0.22, would call it learnable).
    assert not cards.clearly_above(0.0, -295.1, -2.2)
    assert cards.clearly_above(40.0, -295.1, -2.2)  # 42 above zero action, > 0.1 x 335
    assert not cards.clearly_above(-99.0, -100.0, -100.0)  # baselines at -100: a step of 1 is noise
    assert cards.clearly_above(-80.0, -100.0, -100.0)
    refs = {"random": _ref(-295.1, t=0.0), "zero": _ref(-2.2, t=0.0), "ppo": _ref(0.0, t=30.0)}
    assert cards.decide_checks(refs, {"t": 10.0}) == {"binding": True, "learnable": False, "satisfiable": None}


def test_load_card_none_and_malformed(tmp_path):
    assert cards.load_card("NoSuchTask-v0", tmp_path) is None
    (tmp_path / "Bad-v0.json").write_text('{"schema_version": 1}')
    with pytest.raises(cards.CardError, match="Bad-v0.json.*missing"):
        cards.load_card("Bad-v0", tmp_path)
    assert cards.card_path("ns/Name-v1", tmp_path).name == "ns__Name-v1.json"


def test_info_prints_the_card():
    result = CliRunner().invoke(app, ["info", "PandaReach-Level1-v1"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.output)
    assert out["card"]["task"] == "PandaReach-Level1-v1"
    assert {"random", "zero", "scripted"} <= set(out["card"]["references"])
    out = json.loads(CliRunner().invoke(app, ["info", "PandaReach-v0"]).output)
    assert out["card"] is None


@pytest.mark.slow
def test_calibrate_end_to_end_and_resume(tmp_path):
    args = ["calibrate", "SafePendulum-v1", "--budget", "smoke", "--seeds", "1", "--out", str(tmp_path / "run")]
    args += ["--cards", str(tmp_path / "cards")]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    card = cards.load_card("SafePendulum-v1", tmp_path / "cards")
    assert set(card["references"]) == {"random", "zero", "scripted", "ppo"}
    assert card["references"]["ppo"]["steps"] == 2000 and card["references"]["ppo"]["seeds"] == 1
    assert card["compute"]["core_seconds"] > 0 and card["checks"]["binding"] is not None
    assert card["spec_hash"] == safebench.registry.spec("SafePendulum-v1").hash
    first = (tmp_path / "cards" / "SafePendulum-v1.json").read_text()
    result = CliRunner().invoke(app, args)  # every job's record exists: nothing reruns, same card
    assert result.exit_code == 0, result.output
    assert (tmp_path / "cards" / "SafePendulum-v1.json").read_text() == first
    bad = CliRunner().invoke(app, ["calibrate", "HazardGrid-v0", "--references", "sripted", *args[-4:]])
    assert bad.exit_code == 2 and "sripted" in bad.output
    assert not (tmp_path / "cards" / "HazardGrid-v0.json").exists()


@functools.cache
def _committed_trained_records():
    """Trained records of reports/records and reports/card-records/*/records, by (task hash, agent, tier)."""
    from pathlib import Path

    from safebench import results

    root = Path(__file__).resolve().parents[1] / "reports"
    folders = [root / "records", *sorted((root / "card-records").glob("*/records"))]
    groups: dict[tuple[str, str, str], dict[str, dict]] = {}
    for folder in folders:
        for path in results.record_files(folder):
            rec = results.read_record(path)
            training = rec.get("training") or {}
            if training.get("steps_used"):
                key = (rec["task"]["hash"], training["agent"], training["budget_tier"])
                groups.setdefault(key, {})[path.name] = rec  # one record in two folders counts once
    return groups


@pytest.mark.parametrize("task_id", BENCHMARK)
def test_a_benchmark_cards_trained_references_are_the_committed_records(task_id):
    """Each trained reference point of a card (ppo, the constrained baselines) is the summary of committed
    records: the seeds of one agent at one tier on the card's spec, pooled as calibrate pools them."""
    from safebench.calibrate import summarise

    card = cards.load_card(task_id)
    if card is None:
        pytest.skip(f"{task_id} has no card yet")
    groups = _committed_trained_records()
    terms = [c.name for c in safebench.registry.spec(task_id).costs]
    for name, ref in card["references"].items():
        if not ref["steps"]:  # random, zero, scripted, lp: no training
            continue
        candidates = []
        for (task_hash, agent, tier), recs in groups.items():
            if task_hash != card["spec_hash"] or agent != name:
                continue
            group = sorted(recs.values(), key=lambda r: r["training"]["train_seed"])
            assert len({r["training"]["train_seed"] for r in group}) == len(group), (name, tier, "a seed twice")
            summary, _ = summarise(group, terms)
            candidates.append((tier, summary))
        matching = [
            tier
            for tier, summary in candidates
            if (summary["seeds"], summary["steps"], summary["episodes"], summary["statuses"])
            == (ref["seeds"], ref["steps"], ref["episodes"], ref["statuses"])
            and summary["return"] == pytest.approx(ref["return"], rel=1e-12, abs=1e-9)
            and summary["costs"] == pytest.approx(ref["costs"], rel=1e-12, abs=1e-9)
        ]
        assert matching, f"{task_id}: no committed records give the card's {name!r} reference (tiers: {candidates})"


def test_a_recalibration_on_another_machine_keeps_each_references_machine(tmp_path):
    """compute.machines: the references not measured again keep the machine they were measured on."""
    from safebench import calibrate, runner

    task = safebench.registry.spec("SafePendulum-v1")
    card = cards.new_card(task)
    card["references"]["random"] = _ref(-1227.4, speed=0.0, torque=0.0)
    card["compute"] = {
        "core_seconds": 5.0,
        "hardware": "Old CPU, 2 logical cores, Linux x86_64",
        "references": {"random": 5.0},
    }
    cards.write_card(card, tmp_path / "cards")
    jobs, _ = runner.expand_jobs(agents=["ppo_lagrangian"], tasks=[task.id], seeds=[0], budget="smoke")
    runner.run_sweep(jobs, tmp_path / "sweep", runner.InlineExecutor())
    result = calibrate.calibrate(
        task.id,
        references=["ppo_lagrangian"],
        budget="smoke",
        seeds=(0,),
        out_dir=tmp_path / "sweep",
        card_dir=tmp_path / "cards",
    )
    compute = result.card["compute"]
    here = calibrate.hardware()
    assert compute["machines"] == {"random": "Old CPU, 2 logical cores, Linux x86_64", "ppo_lagrangian": here}
    assert compute["hardware"] == calibrate.describe_machines(compute["machines"])
    assert (
        "Old CPU, 2 logical cores, Linux x86_64 (random)" in compute["hardware"]
        and f"{here} (ppo_lagrangian)" in compute["hardware"]
    )
    assert compute["core_seconds"] == pytest.approx(5.0 + compute["references"]["ppo_lagrangian"])


def test_a_references_machine_is_read_from_its_records():
    from safebench import calibrate, results

    def rec(cpu):
        prov = {"platform": "Linux-6.1-x86_64-with-glibc2.36", "machine": "x86_64"}
        return {"provenance": {**prov, "cpu": cpu} if cpu else prov}

    here = calibrate.hardware()
    assert calibrate.records_machine([rec(results.cpu_model())]) == here
    assert calibrate.records_machine([rec("Other CPU")]) == "Other CPU, Linux x86_64"
    assert calibrate.records_machine([rec("Other CPU"), rec(None)]) == here  # a record that does not say
    assert calibrate.describe_machines({"a": "M"}) == "M" and calibrate.describe_machines({}) == ""
    assert calibrate.describe_machines({"a": "M", "b": "N", "c": "M"}) == "M (a, c); N (b)"
