"""Records that were edited, copied, corrupted or never finished; sweeps that overlap or lose their driver."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import pytest

from safebench import integrity, results
from safebench.evaluate import evaluate
from safebench.runner import InlineExecutor, Job, SweepError, run_job, run_sweep, sweep_lock, trained_record_name

TASK = "SafePendulum-v0"


@pytest.fixture()
def record_file(tmp_path):
    record = evaluate("zero", TASK, episodes=3, max_episode_steps=5, out_dir=tmp_path)
    return results.record_path(tmp_path, record["name"])


def _edit(path: Path, change, resign: bool = False) -> None:
    record = json.loads(path.read_text())
    change(record)
    if resign:  # a forger who recomputes the digest: the consistency checks must still catch it
        record["digest"] = integrity.record_digest(record)
    path.write_text(json.dumps(record, indent=2, sort_keys=True))


def _skipped(directory: Path) -> tuple[list[dict], list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        records, problems = results.load_records(directory)
    assert all(issubclass(w.category, results.RecordWarning) for w in caught)
    assert len(caught) == len(problems)  # every skipped record is named in a warning
    return records, problems


def test_a_written_record_carries_its_digest_and_reads_back(record_file):
    record = results.read_record(record_file)
    assert record["schema_version"] == 2 and record["digest"] == integrity.record_digest(record)


@pytest.mark.parametrize(
    "change, resign, reason",
    [
        (lambda r: r["episodes"][0].update({"return": r["episodes"][0]["return"] + 100.0}), False, "digest"),
        (lambda r: r["episodes"][0].update({"return": r["episodes"][0]["return"] + 100.0}), True, "return_mean"),
        (lambda r: r["task"]["cost_limits"].update({k: 1e6 for k in r["task"]["cost_limits"]}), True, "cost limits"),
        (lambda r: r["episodes"][0].update({"cost": r["episodes"][0]["cost"] + 1.0}), True, "sum of its terms"),
        (lambda r: r["metrics"].update({"feasible": not r["metrics"]["feasible"]}), True, "metrics.feasible"),
        (lambda r: r["task"]["spec"].update({"max_episode_steps": 7}), True, "task spec"),
    ],
    ids=["return", "return-resigned", "cost-limits", "total-cost", "feasible", "spec"],
)
def test_edited_record_is_listed_as_tampered_and_excluded(record_file, change, resign, reason):
    _edit(record_file, change, resign)
    with pytest.raises(results.RecordTampered, match=reason):
        results.read_record(record_file)
    records, problems = _skipped(record_file.parent)
    assert records == [] and len(problems) == 1 and "tampered" in problems[0] and reason in problems[0]


def test_copy_under_another_name_is_not_another_seed(record_file):
    copy = record_file.with_name("0" * 24 + ".json")
    copy.write_bytes(record_file.read_bytes())
    records, problems = _skipped(record_file.parent)
    assert [r["name"] for r in records] == [record_file.stem]
    assert len(problems) == 1 and "copy of record" in problems[0]


@pytest.mark.parametrize(
    "text, reason",
    [
        (lambda t: t.replace('"return": ', '"return": NaN, "x": ', 1), "not a finite number"),
        (lambda t: t.replace('"wall_time_s": ', '"wall_time_s": -Infinity, "y": ', 1), "not a finite number"),
        (lambda t: t.replace('"root": 0', '"root": ' + "9" * 5000, 1), "out of range"),
        (lambda t: t.replace('"root": 0', '"root": 99999999999999999999999', 1), "out of range"),
        (lambda t: t.replace('"training": null', '"training": ' + "[" * 50_000 + "]" * 50_000, 1), "deeper"),
        (lambda t: t[: len(t) // 2], "corrupt JSON"),
        (lambda t: "\udcff", "UTF-8"),
    ],
    ids=["nan", "inf", "5000-digits", "int-overflow", "nested", "truncated", "not-utf8"],
)
def test_bad_values_are_skipped_with_a_named_warning_never_a_crash(record_file, text, reason):
    raw = text(record_file.read_text())
    record_file.write_bytes(raw.encode("utf-8", "surrogateescape"))
    records, problems = _skipped(record_file.parent)
    assert records == [] and len(problems) == 1
    assert record_file.name in problems[0] and reason in problems[0], problems[0]


@pytest.mark.parametrize("value", [float("nan"), float("inf"), 2**70])
def test_bad_values_are_refused_when_written(record_file, value, tmp_path):
    record = results.read_record(record_file)
    record["wall_time_s"] = value
    record["name"] = "1" * 24
    with pytest.raises(results.RecordError, match="finite|out of range"):
        results.write_record(tmp_path / "other", record)


def test_schema_1_records_read_as_unsigned_and_are_still_checked(record_file):
    _edit(record_file, lambda r: (r.pop("digest"), r.update(schema_version=1)))
    legacy = results.read_record(record_file)
    assert legacy["_unsigned"] and legacy["digest"] is None
    _edit(record_file, lambda r: r["episodes"][0].update({"return": 5.0}))
    with pytest.raises(results.RecordTampered, match="return_mean"):
        results.read_record(record_file)


@pytest.mark.parametrize("key", ["_unsigned", "_path"])
def test_a_record_file_carrying_a_reader_only_key_is_tampered(record_file, key):
    # ``_unsigned`` would make the reader skip the digest of an edited record.
    _edit(record_file, lambda r: (r["policy"].update(agent="forged"), r.update({key: True})))
    with pytest.raises(results.RecordTampered, match="reader-only key"):
        results.read_record(record_file)


def test_a_record_downgraded_to_schema_1_with_its_digest_is_tampered(record_file):
    _edit(record_file, lambda r: (r["policy"].update(agent="forged"), r.update(schema_version=1)))
    with pytest.raises(results.RecordTampered, match="downgraded"):
        results.read_record(record_file)


@pytest.mark.parametrize(
    "change",
    [
        lambda r: r["seeds"].update(root=r["seeds"]["root"] + 1),
        lambda r: r["policy"].update(hash="0" * 64),
        lambda r: r["provenance"].update(suite_version="9.9.9"),
    ],
    ids=["seeds", "policy-hash", "suite-version"],
)
def test_a_record_whose_identity_was_edited_is_tampered_even_resigned(record_file, change):
    _edit(record_file, change, resign=True)
    with pytest.raises(results.RecordTampered, match="is not the one its task, policy, seeds"):
        results.read_record(record_file)


def test_score_into_a_folder_with_a_corrupt_same_named_record_scores_again(record_file):
    good = record_file.read_bytes()
    record_file.write_bytes(good[:100])
    with pytest.warns(results.RecordWarning, match="moved it to"):
        again = evaluate("zero", TASK, episodes=3, max_episode_steps=5, out_dir=record_file.parent)
    assert again["name"] == record_file.stem and results.read_record(record_file)["episodes"] == again["episodes"]
    assert len(list(record_file.parent.glob(".*.corrupt-*"))) == 1  # kept aside, invisible to readers


def test_truncated_record_makes_its_job_run_again(tmp_path):
    job = Job(TASK, policy="zero")
    first = run_job(job, tmp_path)
    path = results.record_path(tmp_path / "records", first.record)
    path.write_text(path.read_text()[:-40])
    with pytest.warns(results.RecordWarning):
        second = run_job(job, tmp_path)
    assert second.status == "ok" and second.record == first.record
    assert results.read_record(path)["name"] == first.record


def test_trained_record_name_does_not_depend_on_the_training(tmp_path):
    # The state kill -9 leaves after the record and before any marker: the rerun must not train again.
    job = Job("TwoStateCMDP-v0", agent="lagrangian_q", seed=5)
    (first,) = run_sweep([job], tmp_path, InlineExecutor())
    assert first.record == trained_record_name(job, first.job_id)
    for marker in (tmp_path / "jobs").iterdir():
        marker.unlink()
    (again,) = run_sweep([job], tmp_path, InlineExecutor())
    assert again.status == "skipped" and again.record == first.record
    assert len(list((tmp_path / "records").glob("*.json"))) == 1


def test_a_second_sweep_into_the_same_folder_is_refused_naming_the_first(tmp_path):
    with sweep_lock(tmp_path):
        with pytest.raises(SweepError, match=f"pid {os.getpid()}"):
            run_sweep([Job(TASK, policy="zero")], tmp_path, InlineExecutor())
    assert run_sweep([Job(TASK, policy="zero")], tmp_path, InlineExecutor())[0].status == "ok"  # lock released


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_pool_worker_and_resource_tracker_end_with_the_driver(tmp_path):
    driver = textwrap.dedent(
        """
        import multiprocessing.resource_tracker as rt, os, sys, time
        from safebench.runner import LocalExecutor
        pool = LocalExecutor(1).pool(1)
        worker = pool.submit(os.getpid).result()
        pool.submit(time.sleep, 3600)
        print(worker, rt._resource_tracker._pid, flush=True)
        time.sleep(3600)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", driver], stdout=subprocess.PIPE, text=True)
    try:
        worker, tracker = (int(x) for x in proc.stdout.readline().split())
        assert _alive(worker) and _alive(tracker)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    for pid in (worker, tracker):
        for _ in range(200):  # a poll, not a timing assertion: the kernel delivers the death signal
            if not _alive(pid):
                break
            time.sleep(0.05)
        assert not _alive(pid), pid


def test_report_lists_a_tampered_record_and_leaves_it_out_of_the_tables(tmp_path):
    from safebench.report import generate_report

    records = tmp_path / "records"
    kept = evaluate("zero", TASK, episodes=3, max_episode_steps=5, out_dir=records)
    edited = evaluate("scripted", TASK, episodes=3, max_episode_steps=5, out_dir=records)
    _edit(results.record_path(records, edited["name"]), lambda r: r["task"]["cost_limits"].update(speed=1e6), True)
    with pytest.warns(results.RecordWarning, match="tampered"):
        report = generate_report(records, tmp_path / "site", reps=50, figures=False)
    assert len(report.problems) == 1 and "tampered" in report.problems[0]
    page = (tmp_path / "site" / "index.html").read_text()
    assert "tampered" in page and edited["name"] in page
    rows = [row for table in report.board.tables.values() for row in table.rows]
    assert {row.records[0] for row in rows} == {kept["name"]}  # the edited record is in no table
