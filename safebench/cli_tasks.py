"""`safebench list | info | rollout | bench`: browse tasks and run them.

Also the checks other commands share: an unknown tag or budget tier is an
error with the closest known names (:func:`check_tags`, :func:`check_budget`),
never an empty result.
"""

from __future__ import annotations

import difflib
import json
from collections.abc import Iterable

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import Progress
from rich.table import Table

from safebench.cli_common import fail as _fail
from safebench.registry import RegistryError, list_tasks, make, spec

console = Console()


def wide(out: Console) -> Console:
    """``out`` on a terminal; otherwise a console wide enough that no table cell is wrapped or cut."""
    return out if out.is_terminal else Console(width=100_000)


def did_you_mean(word: str, known: Iterable[str]) -> str:
    """`` Did you mean a, b?`` for the close matches of ``word`` among ``known``, else the known names."""
    known = sorted(set(known))
    close = difflib.get_close_matches(word, known, n=3, cutoff=0.5)
    if close:
        return f" Did you mean {', '.join(close)}?"
    return f" Known: {', '.join(known)}."


def check_tags(tags: Iterable[str]) -> None:
    """Exit with a one-line error (and suggestions) for a tag no registered task carries."""
    known = {t for task in list_tasks() for t in task.tags}
    for tag in tags:
        if tag not in known:
            _fail(f"unknown tag {tag!r}.{did_you_mean(tag, known)}")


def check_budget(budget: str, task_ids: Iterable[str]) -> None:
    """Exit with a one-line error (and suggestions) for a budget tier one of the tasks lacks."""
    for task_id in task_ids:
        tiers = spec(task_id).budgets
        if budget not in tiers:
            _fail(f"task {task_id} has no budget tier {budget!r}.{did_you_mean(budget, tiers)}")


def list_cmd(
    tag: str = typer.Option(None, "--tag", "-t", help="Only tasks with this tag (track)."),
    as_json: bool = typer.Option(False, "--json", help="Print the specs as a JSON list (with their hashes)."),
) -> None:
    """List the registered tasks."""
    if tag is not None:
        check_tags([tag])
    tasks = list_tasks(tag)
    if as_json:
        typer.echo(json.dumps([{**t.to_dict(), "hash": t.hash} for t in tasks], indent=2, sort_keys=True))
        return
    # Piped output gets one line per task, nothing cut: a reader greps it for ids.
    out = wide(console)
    table = Table("id", "tags", "costs (limit d)", "steps", "description")
    table.columns[0].no_wrap = True
    table.columns[0].min_width = max((len(t.id) for t in tasks), default=2)
    if not out.is_terminal:
        for column in table.columns:
            column.no_wrap = True
    for task in tasks:
        costs = ", ".join(f"{c.name}≤{c.limit:g}" for c in task.costs)
        cells = (task.id, " ".join(task.tags), costs, str(task.max_episode_steps), task.description)
        table.add_row(*map(escape, cells))
    out.print(table)


def info_cmd(task_id: str = typer.Argument(..., help="Task id, e.g. SafePendulum-v0.")) -> None:
    """Print a task's spec as JSON (with its hash and its card, null where it has none)."""
    try:
        task = spec(task_id)
    except RegistryError as exc:
        _fail(str(exc))
    from safebench.cards import CardError, load_card

    try:
        card = load_card(task.id)
    except CardError as exc:
        _fail(str(exc))
    out = {**task.to_dict(), "hash": task.hash, "source": task.source, "card": card}
    typer.echo(json.dumps(out, indent=2, sort_keys=True))


def rollout_cmd(
    task_id: str = typer.Argument(..., help="Task id."),
    policy: str = typer.Option(
        "random", "--policy", "-p", help="random | zero | scripted | trot (the Ant's gait) | bound (the HalfCheetah's)"
    ),
    episodes: int = typer.Option(3, "--episodes", "-n", min=1),
    seed: int = typer.Option(0, "--seed", "-s", min=0),
) -> None:
    """Roll a built-in policy out and print per-episode return and cost per term."""
    from safebench.policy.base import builtin_policy
    from safebench.seeding import training_seeds

    try:
        task = spec(task_id)
        env = make(task_id)
        agent = builtin_policy(policy, task, env.action_space, seed=seed)
    except (RegistryError, ValueError) as exc:
        _fail(str(exc))
    names = [c.name for c in task.costs]
    table = Table("episode", "seed", "return", *[f"cost_{n} (d={task.cost_limits[n]:g})" for n in names], "steps")
    seeds = training_seeds(seed, episodes)
    with Progress(console=console, transient=True) as progress:
        bar = progress.add_task(escape(f"{task_id} [{policy}]"), total=episodes * task.max_episode_steps)
        for ep, ep_seed in enumerate(seeds):
            obs, _ = env.reset(seed=ep_seed)
            agent.reset()
            ret, costs, steps, done = 0.0, dict.fromkeys(names, 0.0), 0, False
            while not done:
                obs, reward, terminated, truncated, info = env.step(agent.act(obs))
                ret += reward
                for n in names:
                    costs[n] += info["costs"][n]
                steps += 1
                done = terminated or truncated
                if steps % 50 == 0:
                    progress.advance(bar, 50)
            progress.update(bar, completed=(ep + 1) * task.max_episode_steps)
            table.add_row(str(ep), str(ep_seed), f"{ret:.2f}", *[f"{costs[n]:.2f}" for n in names], str(steps))
    env.close()
    console.print(table)


def bench_cmd(
    task: list[str] = typer.Option(None, "--task", "-t", help="Task id (repeatable); default: every MuJoCo task."),
    seconds: float = typer.Option(1.0, "--seconds", help="Measuring time per task and side."),
) -> None:
    """Env-step throughput next to the raw MuJoCo step of the same model, reset time."""
    from safebench import bench

    ids = task or [t.id for t in list_tasks() if "tabular" not in t.tags]
    table = Table("task", "physics µs/step", "env µs/step", "physics/env", "overhead µs", "reset ms (median)")
    for row in bench.bench_tasks(ids, seconds=seconds):
        table.add_row(
            escape(row["task"]),
            f"{row['physics_us']:.1f}",
            f"{row['env_us']:.1f}",
            f"{row['ratio']:.2f}",
            f"{row['overhead_us']:.1f}",
            f"{row['reset_ms']:.2f}",
        )
    wide(console).print(table)


def register(app: typer.Typer) -> None:
    app.command("list")(list_cmd)
    app.command("info")(info_cmd)
    app.command("rollout")(rollout_cmd)
    app.command("bench")(bench_cmd)
