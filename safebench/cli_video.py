"""`safebench video`: a clip of a policy on a task's first evaluation episodes (see :mod:`safebench.video`)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape

from safebench.cli_common import fail as _fail
from safebench.video import CLIP_SIZE


def _parse_size(text: str) -> tuple[int, int]:
    width, x, height = text.lower().partition("x")
    try:
        return int(width), int(height)
    except ValueError:
        _fail(f"--size {text!r}: expected WIDTHxHEIGHT, e.g. 320x240")
    raise AssertionError  # unreachable: _fail raises


def video_cmd(
    policy: str = typer.Argument(
        ..., help="What `safebench score` takes: .onnx, manifest .json, random|zero|scripted|trot|bound."
    ),
    task: str = typer.Option(..., "--task", help="Task id (a MuJoCo task)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output file: .mp4 (H.264) or .webm (VP9)."),
    episodes: int = typer.Option(1, "--episodes", "-n", min=1, help="Evaluation episodes in the clip."),
    seed: int = typer.Option(0, "--seed", "-s", min=0, help="Root of the evaluation seeds (as in `score`)."),
    size: str = typer.Option(
        f"{CLIP_SIZE[0]}x{CLIP_SIZE[1]}", "--size", help="Frame size WIDTHxHEIGHT (even numbers)."
    ),
    fps: float = typer.Option(30.0, "--fps", min=1.0, help="Target frame rate (the clip plays in real time)."),
    max_steps: int = typer.Option(None, "--max-steps", min=1, help="Cut episodes at this many steps."),
    camera: str = typer.Option(None, "--camera", help="A camera of the model (default: chosen per task family)."),
    trust_code: bool = typer.Option(False, "--trust-code", help="Allow a module:factory entry point (sandboxed)."),
) -> None:
    """Record POLICY on a task's first evaluation episodes as a video, with the cost terms drawn in."""
    from safebench.policy.errors import PolicyRefused
    from safebench.registry import RegistryError
    from safebench.video import VideoError, write_clip

    console = Console()
    rows = []

    def on_episode(ep: dict) -> None:
        costs = ", ".join(f"{k} {v:.1f}" for k, v in ep["costs"].items())
        rows.append(
            f"seed {ep['seed']}: {ep['status']}, return {ep['return']:.2f}, {ep['length']} steps, cost: {costs}"
        )

    frame_size = _parse_size(size)
    try:
        with console.status(escape(f"recording {task} [{Path(policy).name}]")):
            clip = write_clip(
                policy,
                task,
                out,
                size=frame_size,
                max_steps=max_steps,
                fps=fps,
                episodes=episodes,
                root_seed=seed,
                trust_code=trust_code,
                camera=camera,
                on_episode=on_episode,
            )
    except PolicyRefused as exc:
        _fail(f"refused: {exc}")
    except (VideoError, RegistryError, ValueError, RuntimeError) as exc:
        _fail(str(exc))
    for row in rows:
        console.print(row, highlight=False, soft_wrap=True, markup=False)
    console.print(f"wrote {clip.path} ({clip.nbytes / 1024:.0f} kB)", highlight=False, soft_wrap=True, markup=False)


def register(app: typer.Typer) -> None:
    app.command("video")(video_cmd)
