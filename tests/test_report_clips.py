"""Clips on the leaderboard: filmed from real records, cached by record name, checked against the record.

The records come from real jobs (two PPO smoke trainings and the random and
zero references on SafePendulum-v1, about 10 s) written into a sweep folder
and copied into a report folder, as a leaderboard is made: the trained
submissions stay in the sweep folder, found through ``--policies``.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import imageio_ffmpeg
import pytest
from typer.testing import CliRunner

from safebench import results
from safebench.cli import app
from safebench.evaluate import evaluate, task_for
from safebench.report import generate_report
from safebench.report.clips import NO_BUDGET, NO_SUBMISSION, ClipMismatch, check_replay, clip_format
from safebench.runner import Job, run_job
from safebench.video import REPORT_CLIP_SIZE

FMT = clip_format()
TASK = "SafePendulum-v1"
JOBS = [
    Job(TASK, agent="ppo", seed=0),
    Job(TASK, agent="ppo", seed=1),
    Job(TASK, policy="random"),
    Job(TASK, policy="zero"),
]


def _read(path: Path) -> dict:
    return json.loads(path.read_text())


def _names(records: Path) -> dict[str, list[str]]:
    """Policy label (agent or built-in name) -> record names, sorted."""
    out: dict[str, list[str]] = {}
    for path in sorted(records.glob("*.json")):
        rec = _read(path)
        out.setdefault(rec["policy"].get("agent") or rec["policy"]["name"], []).append(rec["name"])
    return {k: sorted(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    base = tmp_path_factory.mktemp("clips")
    for job in JOBS:
        assert run_job(job, base / "sweep").status == "ok"
    return base


def _report_folder(sweep: Path, where: Path) -> Path:
    """A report folder with a copy of the sweep's records (the submissions stay behind)."""
    shutil.copytree(sweep / "sweep" / "records", where / "records")
    return where


@pytest.fixture(scope="module")
def filmed(sweep):
    site = _report_folder(sweep, sweep / "site")
    result = generate_report(site / "records", site, reps=100, figures=False, policies=[sweep / "sweep"])
    return site, result


def _frames(path: Path) -> tuple[dict, int]:
    gen = imageio_ffmpeg.read_frames(str(path))
    meta = next(gen)
    return meta, sum(1 for _ in gen)


def test_one_clip_per_row_valid_and_checked(filmed, sweep):
    site, result = filmed
    names = _names(site / "records")
    # One clip per row: the PPO entry's first record (name order) and each reference.
    expected = {f"{names['ppo'][0]}-{FMT}.mp4", f"{names['random'][0]}-{FMT}.mp4", f"{names['zero'][0]}-{FMT}.mp4"}
    assert {p.name for p in (site / "clips").iterdir()} == expected
    assert result.clips.made == 3 and result.clips.left_out == 0 and result.clips.problems == []
    assert result.clips.nbytes == sum((site / "clips" / n).stat().st_size for n in expected)
    for name in expected:
        path = site / "clips" / name
        head = path.read_bytes()[:12]
        assert head[4:8] == b"ftyp" and path.stat().st_size > 1000
        meta, n = _frames(path)
        # 200 steps at 20 Hz = the whole 10 s episode; one frame per step plus the reset frame.
        assert tuple(meta["size"]) == REPORT_CLIP_SIZE and n == 201
    page = result.html.read_text()
    assert page.count("<video ") == 3
    assert f'<video src="clips/{names["ppo"][0]}-{FMT}.mp4" controls muted loop playsinline preload="metadata"' in page
    assert "ppo · evaluation episode 1, the whole of it (10 s, seed " in page
    md = result.markdown.read_text()
    assert f"(clips/{names['random'][0]}-{FMT}.mp4)" in md
    doc = json.loads(result.json.read_text())
    clips = {e["label"]: e["tasks"][TASK]["clip"] for t in doc["tracks"] for e in t["entries"]}
    assert clips["ppo"] == f"clips/{names['ppo'][0]}-{FMT}.mp4"


def test_regenerating_reuses_clips_byte_for_byte(filmed, sweep):
    site, first = filmed
    before = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in (site / "clips").iterdir()}
    page = first.html.read_bytes()
    # No --policies now: the trained clip is found in the cache, not filmed again.
    again = generate_report(site / "records", site, reps=100, figures=False)
    assert again.clips.made == 0 and again.clips.reused == 3
    assert {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in (site / "clips").iterdir()} == before
    assert again.html.read_bytes() == page


def test_no_videos_leaves_clips_alone(filmed, sweep, tmp_path):
    site = _report_folder(sweep, tmp_path)
    (site / "clips").mkdir()
    (site / "clips" / "stale.mp4").write_bytes(b"not ours to judge")
    res = CliRunner().invoke(app, ["report", str(site / "records"), "--out", str(site), "--reps", "100", "--no-videos"])
    assert res.exit_code == 0, res.output
    assert [p.name for p in (site / "clips").iterdir()] == ["stale.mp4"]
    page = (site / "index.html").read_text()
    assert "<video" not in page and "clips/" not in page and ".clips{" not in page
    assert '"clip"' not in (site / "leaderboard.json").read_text()
    assert "clips/" not in (site / "leaderboard.md").read_text()


def test_without_the_submission_and_under_a_tiny_budget(filmed, sweep, tmp_path):
    site = _report_folder(sweep, tmp_path / "a")
    # The reference clips are in the cache already; the trained one cannot be found without --policies.
    shutil.copytree(filmed[0] / "clips", site / "clips")
    names = _names(site / "records")
    (site / "clips" / f"{names['ppo'][0]}-{FMT}.mp4").unlink()
    result = generate_report(site / "records", site, reps=100, figures=False)
    assert result.clips.made == 0 and len(result.clips.paths) == 2
    assert f"ppo: {NO_SUBMISSION}" in result.html.read_text()
    # A budget below the first clip's size: no clip at all, and the page says how many were left out.
    small = _report_folder(sweep, tmp_path / "b")
    res = CliRunner().invoke(
        app,
        ["report", str(small / "records"), "--out", str(small), "--reps", "100", "--no-figures"]
        + ["--policies", str(sweep / "sweep"), "--clip-budget-mb", "0.001"],
    )
    assert res.exit_code == 0, res.output
    assert "3 clip(s) left out for the budget" in res.output
    page = (small / "index.html").read_text()
    assert "<video" not in page and page.count(NO_BUDGET) == 3 and "3 clip(s) left out for the budget" in page
    assert list((small / "clips").glob("*.mp4")) == []


def _swap_in(sweep: Path, copy: Path, into: str, source: str) -> None:
    """Overwrite record ``into``'s submission in ``copy`` with record ``source``'s (a valid, other policy)."""

    def files(root: Path, name: str) -> list[Path]:
        sub = _read(root / "records" / f"{name}.json")["training"]["submission"]
        manifest = root / "records" / sub["path"]
        return [manifest, manifest.with_suffix(".safetensors")]

    for src, dst in zip(files(sweep, source), files(copy, into), strict=True):
        shutil.copyfile(src, dst)


def test_a_changed_submission_is_not_filmed(filmed, sweep, tmp_path):
    # A copy of the sweep where the first PPO record's submission files now hold the other seed's policy.
    copy = tmp_path / "sweep"
    shutil.copytree(sweep / "sweep", copy)
    names = _names(copy / "records")
    first, second = names["ppo"]
    _swap_in(sweep / "sweep", copy, first, second)
    site = _report_folder(sweep, tmp_path / "one")
    shutil.copytree(filmed[0] / "clips", site / "clips")  # the references' clips, reused
    (site / "clips" / f"{first}-{FMT}.mp4").unlink()
    result = generate_report(site / "records", site, reps=100, figures=False, policies=[copy])
    # Refused by its hash; the row's next record (seed 1) is filmed instead.
    assert any(first in p and "is not the scored submission" in p for p in result.clips.problems), result.clips.problems
    assert result.clips.by_row[(TASK, "smoke", "ppo:baseline")] == f"clips/{second}-{FMT}.mp4"

    _swap_in(sweep / "sweep", copy, second, first)  # now both files hold the other seed's policy
    site = _report_folder(sweep, tmp_path / "two")
    shutil.copytree(filmed[0] / "clips", site / "clips")
    (site / "clips" / f"{first}-{FMT}.mp4").unlink()
    result = generate_report(site / "records", site, reps=100, figures=False, policies=[copy])
    assert sum("is not the scored submission" in p for p in result.clips.problems) == 2
    assert f"ppo: {NO_SUBMISSION}" in result.html.read_text()
    assert (TASK, "smoke", "ppo:baseline") not in result.clips.by_row


def test_a_replay_that_is_not_the_record_is_dropped(tmp_path):
    # A record that claims the random policy but holds the zero policy's episodes (valid, signed): the replay of
    # "random" on its seeds gives another return, so the clip would not show what was scored.
    task = task_for(TASK, 40)
    zero = evaluate("zero", task, episodes=2)
    claimed = {"name": "random", "hash": hashlib.sha256(b"builtin:random").hexdigest(), "format": "builtin"}
    records = tmp_path / "records"
    results.write_record(
        records, results.build_record(task=task, policy=claimed, seeds=zero["seeds"], episodes=zero["episodes"])
    )
    entry = evaluate("zero", task, episodes=2)  # an entry row, so the table is shown: a file nobody has
    entry = results.build_record(
        task=task,
        policy={"name": "mine", "hash": "f" * 64, "format": "onnx", "agent": None},
        seeds=entry["seeds"],
        episodes=entry["episodes"],
    )
    results.write_record(records, entry)
    result = generate_report(records, tmp_path, reps=100, figures=False)
    assert any("left out" in p and "return" in p for p in result.clips.problems), result.clips.problems
    assert not list((tmp_path / "clips").glob("*.mp4"))
    page = result.html.read_text()
    assert "random: no clip (the replay did not match the record)" in page and "<video" not in page
    assert "mine (submitted): " + NO_SUBMISSION in page

    first = zero["episodes"][0]
    check_replay(zero, dict(first), 200)  # the record's own episode passes
    with pytest.raises(ClipMismatch, match="return"):
        check_replay(zero, {**first, "return": first["return"] + 1e-3}, 200)
    with pytest.raises(ClipMismatch, match="ended after 10 steps"):
        check_replay(zero, {**first, "length": 10}, 20)  # a clip cut at 20 steps must run to the cut


def test_a_submitted_onnx_is_found_by_its_hash(tmp_path):
    import torch

    from safebench.export import torch_to_onnx

    task = task_for(TASK, 40)
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(3, 1), torch.nn.Tanh())
    folder = tmp_path / "submitted" / "mine"
    onnx = torch_to_onnx(net, 3, folder / f"{TASK}.onnx")
    records = tmp_path / "records"
    evaluate(str(onnx), task, episodes=2, out_dir=records)
    site = tmp_path / "site"
    result = generate_report(records, site, reps=100, figures=False)
    assert "<video" not in result.html.read_text() and NO_SUBMISSION in result.html.read_text()
    # Found by its sha256 anywhere under a --policies folder (the file name does not matter).
    onnx.rename(folder / "renamed.onnx")
    result = generate_report(records, site, reps=100, figures=False, policies=[tmp_path / "submitted"])
    assert result.clips.made == 1 and result.clips.problems == []
    assert "first 2 s of evaluation episode 1" not in result.html.read_text()
    assert "evaluation episode 1, the whole of it (2 s, seed " in result.html.read_text()


@pytest.mark.slow
def test_first_clip_plays_in_chromium(filmed):
    browser = pytest.importorskip("test_report_browser", reason="the Chromium helpers of test_report_browser")
    if browser.CHROMIUM is None:
        pytest.skip("Chromium is not installed (apt-get install chromium)")
    site, result = filmed
    cdp = browser.PipeCDP(site / "profile")
    try:
        target = cdp.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = cdp.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        cdp.send("Page.enable", {}, session)
        cdp.send(
            "Emulation.setDeviceMetricsOverride",
            {"width": 390, "height": 844, "deviceScaleFactor": 1, "mobile": True},
            session,
        )
        cdp.send("Page.navigate", {"url": result.html.resolve().as_uri()}, session)
        cdp.wait_event("Page.loadEventFired", session)
        script = """new Promise(resolve => {
          const v = document.querySelector('video');
          const done = what => resolve([what, v.readyState, v.videoWidth, v.videoHeight, v.duration]);
          if (v.readyState >= 2) { done('loaded'); return; }
          v.addEventListener('loadeddata', () => done('loaded'));
          v.addEventListener('error', () => done('error ' + (v.error && v.error.code)));
          setTimeout(() => done('timeout'), 30000);
          v.preload = 'auto'; v.load();
        })"""
        out = cdp.send("Runtime.evaluate", {"expression": script, "awaitPromise": True, "returnByValue": True}, session)
        state, ready, width, height, duration = out["result"]["value"]
        assert state == "loaded" and ready >= 2, out
        assert (width, height) == REPORT_CLIP_SIZE and duration == pytest.approx(10.0, abs=0.2)
        # On a phone the gallery wraps: the page itself does not scroll sideways.
        width = cdp.send(
            "Runtime.evaluate", {"expression": "document.documentElement.scrollWidth", "returnByValue": True}, session
        )["result"]["value"]
        assert width <= 390 + 1
    finally:
        cdp.close()


def test_a_record_cannot_point_the_report_outside_its_folders(filmed, sweep, tmp_path):
    # A record is data: a submission path that climbs out of the records and policies folders is not followed.
    site = _report_folder(sweep, tmp_path / "site")
    names = _names(site / "records")
    path = site / "records" / f"{names['ppo'][0]}.json"
    record = _read(path)
    record["training"]["submission"]["path"] = "../../../../../../../../etc/hostname"
    path.unlink()
    record.pop("digest", None)
    results.write_record(site / "records", record)
    result = generate_report(site / "records", site, reps=100, figures=False, policies=[sweep / "sweep"])
    assert not any("hostname" in p for p in result.clips.problems), result.clips.problems
    assert not any("hostname" in p for p in result.problems), result.problems
