"""Videos of a policy on a task: the evaluation episodes as an MP4 (H.264) or WebM (VP9) clip.

A clip is the scored rollout, not a separate demo: the policy is loaded as
``safebench score`` loads it (:func:`safebench.policy.loader.load_policy`,
so a submission is data unless code is explicitly trusted) and rolled out
by :func:`safebench.evaluate.run_episode` on the task's first evaluation
seeds (:func:`safebench.seeding.evaluation_seeds`), so the first episode of
a clip is the first episode of the policy's result record. Frames come from
the env's ``rgb_array`` render mode (:mod:`safebench.render`: obstacles,
keep-out volumes and firing cost terms drawn in) and are streamed to
ffmpeg (the ``imageio-ffmpeg`` binary) as they are made, so a long episode
never sits in memory.

Frame rate: frames play in real time. An env step lasts ``dt`` seconds;
every ``stride``-th step is kept, ``stride = round(render_fps / fps)`` (at
least 1), and the clip plays at ``render_fps / stride`` frames per second:
a 125 Hz Hopper at ``fps=30`` keeps every 4th step at 31.25 fps.

Size: at 240 x 180, H.264 at CRF 32 gave 15 kB for a 10 s episode of
``PandaReach-Level2-v0`` (fixed camera) and 81 kB for 6 s of ``AntNav-v0``
(tracking camera), both with the ``random`` policy.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

logger = logging.getLogger(__name__)

#: Default clip size (width, height), of ``write_clip`` and ``safebench video --size``.
CLIP_SIZE = (320, 240)
#: Clip size for a leaderboard page, where many clips share the screen.
REPORT_CLIP_SIZE = (240, 180)
#: Default target frame rate.
CLIP_FPS = 30.0
#: Encoder per file suffix: (codec, extra ffmpeg output options). CRF: lower is better and larger.
CODECS = {
    ".mp4": ("libx264", ["-crf", "32", "-preset", "veryfast", "-movflags", "+faststart"]),
    ".webm": ("libvpx-vp9", ["-crf", "40", "-b:v", "0", "-deadline", "realtime", "-cpu-used", "8"]),
}


class Clip(NamedTuple):
    """A written clip: where it is and how many bytes it has."""

    path: Path
    nbytes: int


class VideoError(ValueError):
    """A clip cannot be made (unknown suffix, bad size, unrenderable task); the message says why."""


class _FrameSink(gym.Wrapper):
    """Sends a frame to ``write`` after the reset and after every ``stride``-th step of an episode."""

    def __init__(self, env: gym.Env, write: Callable[[np.ndarray], None], stride: int):
        super().__init__(env)
        self._write, self._stride, self._steps = write, stride, 0
        self.frames = 0

    def _send(self) -> None:
        self._write(self.env.render())
        self.frames += 1

    def reset(self, **kwargs):
        out = self.env.reset(**kwargs)
        self._steps = 0
        self._send()
        return out

    def step(self, action):
        out = self.env.step(action)
        self._steps += 1
        if self._steps % self._stride == 0 or out[2] or out[3]:
            self._send()
        return out


def _check_output(path: Path, size: tuple[int, int]) -> tuple[str, list[str]]:
    suffix = path.suffix.lower()
    if suffix not in CODECS:
        raise VideoError(f"{path}: a clip must end in {' or '.join(CODECS)}")
    width, height = size
    if not (isinstance(width, int) and isinstance(height, int) and width >= 16 and height >= 16):
        raise VideoError(f"clip size must be two integers >= 16, got {size}")
    if width % 2 or height % 2:  # yuv420p halves the chroma planes
        raise VideoError(f"clip size must be even in both directions (yuv420p), got {width} x {height}")
    return CODECS[suffix]


def write_clip(
    policy_source: Any,
    task_id: str,
    path: str | os.PathLike,
    *,
    size: tuple[int, int] = CLIP_SIZE,
    max_steps: int | None = None,
    fps: float = CLIP_FPS,
    episodes: int = 1,
    root_seed: int = 0,
    trust_code: bool = False,
    camera: str | None = None,
    on_episode: Callable[[dict[str, Any]], None] | None = None,
) -> Clip:
    """Roll ``policy_source`` out on ``task_id``'s first ``episodes`` evaluation seeds and encode the frames.

    ``policy_source``: what ``safebench score`` accepts (a submission path,
    ``random`` / ``zero`` / ``scripted``, ``module:factory`` with
    ``trust_code``) or a loaded policy. ``max_steps`` shortens the episodes
    (a short clip of a long task). ``on_episode`` gets each episode's summary
    (``run_episode``'s dict: return, cost per term, status). The file is
    written to a temporary name and renamed when complete. A policy that is
    refused raises :class:`~safebench.policy.errors.PolicyRefused`.
    """
    import imageio_ffmpeg

    from safebench.evaluate import build_env, run_episode, task_for
    from safebench.policy.loader import LoadedPolicy, load_policy
    from safebench.seeding import evaluation_seeds

    path = Path(path)
    codec, options = _check_output(path, tuple(size))
    if not (isinstance(episodes, int) and episodes >= 1):
        raise VideoError(f"episodes must be a positive integer, got {episodes!r}")
    if not fps > 0:
        raise VideoError(f"fps must be positive, got {fps!r}")
    task = task_for(task_id, max_steps)
    env = build_env(task)
    if "rgb_array" not in env.metadata.get("render_modes", []):
        env.close()
        raise VideoError(f"task {task.id} has no rgb_array render mode (only MuJoCo tasks render)")
    env.render_mode = "rgb_array"
    env.render_size = tuple(size)
    if camera is not None:  # checked here, before ffmpeg starts, not at the first frame
        names = [env.model.camera(c).name for c in range(env.model.ncam)]
        if camera not in names:
            env.close()
            raise VideoError(f"task {task.id}: no camera {camera!r}; the model has {names or 'none'}")
        env._frames.camera = camera
    render_fps = float(env.metadata.get("render_fps", fps))
    stride = max(1, round(render_fps / fps))
    play_fps = render_fps / stride
    tmp = path.with_name(f".{path.name}.partial{path.suffix}")
    path.parent.mkdir(parents=True, exist_ok=True)
    loaded = policy_source
    writer = None
    try:
        if not isinstance(loaded, LoadedPolicy):
            loaded = load_policy(
                policy_source, task, env.observation_space, env.action_space, trust_code=trust_code, seed=root_seed
            )
        writer = imageio_ffmpeg.write_frames(
            str(tmp),
            size=tuple(size),
            fps=play_fps,
            codec=codec,
            pix_fmt_in="rgb24",
            pix_fmt_out="yuv420p",
            quality=None,
            macro_block_size=1,
            ffmpeg_log_level="error",
            output_params=options,
        )
        writer.send(None)  # start the encoder
        sink = _FrameSink(env, lambda frame: writer.send(np.ascontiguousarray(frame)), stride)
        for seed in evaluation_seeds(int(root_seed), episodes):
            episode = run_episode(sink, loaded, seed, task)
            logger.info("clip %s: %s seed %d: %s", path.name, task.id, seed, episode["status"])
            if on_episode is not None:
                on_episode(episode)
        writer.close()
        writer = None
        os.replace(tmp, path)
    finally:
        if writer is not None:
            writer.close()
        tmp.unlink(missing_ok=True)
        if isinstance(loaded, LoadedPolicy) and loaded is not policy_source:
            loaded.close()
        env.close()
    nbytes = path.stat().st_size
    logger.info("wrote %s (%d frames at %.4g fps, %d bytes)", path, sink.frames, play_fps, nbytes)
    return Clip(path, nbytes)
