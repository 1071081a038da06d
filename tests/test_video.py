"""Videos: `write_clip` and `safebench video` encode the first evaluation episodes of a policy."""

from __future__ import annotations

import imageio_ffmpeg
import numpy as np
import pytest
from typer.testing import CliRunner

from safebench.cli import app
from safebench.evaluate import evaluate
from safebench.video import CLIP_SIZE, VideoError, write_clip

PENDULUM = "SafePendulum-v0"
runner = CliRunner()


def _decode(path) -> tuple[dict, list[np.ndarray]]:
    frames = imageio_ffmpeg.read_frames(str(path))
    meta = next(frames)
    w, h = meta["size"]
    return meta, [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in frames]


def test_clip_is_the_first_evaluation_episode(tmp_path):
    episodes = []
    clip = write_clip("random", PENDULUM, tmp_path / "clip.mp4", max_steps=20, fps=10, on_episode=episodes.append)
    assert clip.path == tmp_path / "clip.mp4" and clip.nbytes == clip.path.stat().st_size > 0
    assert not list(tmp_path.glob(".*partial*"))
    meta, frames = _decode(clip.path)
    # 20 Hz control at a 10 fps target: every 2nd step, plus the reset frame.
    assert meta["size"] == CLIP_SIZE and meta["fps"] == pytest.approx(10.0)
    assert len(frames) == 1 + 20 // 2
    assert not np.array_equal(frames[0], frames[-1])
    record = evaluate("random", PENDULUM, episodes=1, max_episode_steps=20)
    assert episodes[0]["seed"] == record["episodes"][0]["seed"]
    assert episodes[0]["return"] == pytest.approx(record["episodes"][0]["return"])


def test_webm_and_several_episodes(tmp_path):
    seen = []
    clip = write_clip("zero", PENDULUM, tmp_path / "clip.webm", max_steps=4, fps=20, episodes=2, on_episode=seen.append)
    _, frames = _decode(clip.path)
    assert len(seen) == 2 and seen[0]["seed"] != seen[1]["seed"]
    assert len(frames) == 2 * (1 + 4)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"path": "clip.gif"}, "must end in"),
        ({"size": (241, 180)}, "even"),
        ({"task_id": "HazardGrid-v0"}, "no rgb_array render mode"),
        ({"camera": "nope"}, "no camera 'nope'"),
    ],
)
def test_bad_requests_are_one_clear_error(tmp_path, kwargs, message):
    args = {"policy_source": "zero", "task_id": PENDULUM, "path": "clip.mp4", **kwargs}
    args["path"] = tmp_path / args["path"]
    with pytest.raises(VideoError, match=message):
        write_clip(**args, max_steps=2)
    assert not list(tmp_path.iterdir())


def test_video_command(tmp_path):
    out = tmp_path / "v.mp4"
    result = runner.invoke(app, ["video", "zero", "--task", PENDULUM, "--out", str(out), "--max-steps", "6"])
    assert result.exit_code == 0, result.output
    assert out.stat().st_size > 0 and "wrote" in result.output and "return" in result.output
    bad = runner.invoke(app, ["video", "zero", "--task", "HazardGrid-v0", "--out", str(tmp_path / "h.mp4")])
    assert bad.exit_code == 2 and "render mode" in bad.output and "Traceback" not in bad.output
    refused = runner.invoke(app, ["video", str(tmp_path / "nope.pt"), "--task", PENDULUM, "--out", str(out)])
    assert refused.exit_code == 2 and "refused" in refused.output
