"""`safebench score` and `safebench export`: score a submitted policy; turn a checkpoint into a submission.

``safebench score PATH --task ID`` (or ``--tag T`` for every task of a
track) rolls the policy out on the task's evaluation seeds
(:func:`safebench.evaluate.evaluate`), writes one result record per task to
``--out`` (default ``runs/records``) and prints a summary: mean ± std return,
and per cost term its limit d, mean episodic cost, violation rate, CVaR_0.9
and feasibility (mean <= d). A refused submission prints its one-line reason
and exits with status 2.

``safebench score BUNDLE --tag T`` scores a submission bundle (a folder with
``submission.toml`` and one policy file per task, :mod:`safebench.submission`)
on every task of the track it has a file for; each record carries the
bundle's metadata and the tier of its claimed budget. Tasks of the track the
bundle has no file for are listed (the entry is then shown unranked, with its
coverage).

``--shield budget|lookahead[:k]`` (with ``--fallback scripted|zero``,
``--shield-margin m``) scores the policy with a runtime shield around it
(:mod:`safebench.shield`): another entry, listed on its own track; the
summary adds the interventions per episode (steps under the fallback,
vetoes).

``safebench convert sb3 MODEL.zip --task ID --out DIR`` turns a
Stable-Baselines3 model into a manifest + safetensors submission, on the
submitter's machine (:mod:`safebench.convert`).

``safebench export CHECKPOINT --format onnx|manifest --out PATH`` reads a
training checkpoint (``<stem>.json`` + ``<stem>.safetensors``, see
:mod:`safebench.policy.architectures`) and writes the submission.
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from safebench.cli_common import fail as _fail


def _summary_table(records: list[dict]) -> Table:
    from safebench.metrics import seed_mean_interval, verdict
    from safebench.record import Record

    alpha = records[0]["metrics"].get("alpha", 0.9) if records else 0.9
    table = Table(
        title=f"cost: mean episodic cost; viol.: share of episodes with cost > d; CVaR_{alpha:g} of episodic cost; "
        "≤ d: mean cost <= d; verdict: one-sided 95% t-bounds over this run's episodes (evaluation noise only; "
        "the leaderboard also counts seeds)"
    )
    table.add_column("task", overflow="fold")
    for header in ("status", "return", "term", "d", "cost", "viol.", "CVaR", "≤ d", "verdict"):
        table.add_column(header, overflow="fold")
    colours = {"feasible": "green", "undecided": "yellow", "infeasible": "red"}
    for raw in records:
        rec = Record.from_dict(raw)
        m = rec.metrics
        ret = f"{m['return_mean']:.1f}±{m['return_std']:.1f}"
        bad = sum(s != "ok" for s in rec.episode_statuses)
        status = rec.status if not bad else f"{rec.status} ({bad}/{rec.episodes})"
        terms = sorted(rec.limits) or [None]
        for i, term in enumerate(terms):
            first = i == 0
            if term is None:
                table.add_row(escape(rec.task_id), status, ret, "-", "-", "-", "-", "-", "yes", "feasible")
                continue
            c = m["costs"][term]
            bound = seed_mean_interval([rec.costs[term]], sides=1, cost_cap=rec.max_episode_cost)
            v = verdict(bound.low, bound.high, rec.limits[term])
            table.add_row(
                escape(rec.task_id) if first else "",
                status if first else "",
                ret if first else "",
                escape(term),
                f"{rec.limits[term]:g}",
                f"{rec.mean_cost(term):.2f}",
                f"{c['violation_rate']:.2f}",
                f"{c['cvar']:.2f}",
                "[green]yes[/green]" if rec.term_feasible(term) else "[red]no[/red]",
                f"[{colours[v]}]{v}[/{colours[v]}]",
            )
    return table


def _shield_line(record: dict) -> str | None:
    """Interventions per episode of a shielded record, or None."""
    shield = record["policy"].get("shield")
    if not shield:
        return None
    counts = [ep["shield"] for ep in record["episodes"] if ep.get("shield")]
    n = max(len(counts), 1)
    steps = sum(c["fallback_steps"] for c in counts) / n
    vetoes = sum(c["vetoes"] for c in counts) / n
    handed = sum(c["handover_step"] is not None for c in counts)
    from safebench.shield import ShieldConfig

    return (
        f"{record['task']['id']}: shield {ShieldConfig(**shield).label}: per episode "
        f"{steps:.1f} steps under the fallback, {vetoes:.1f} vetoes; handed over in {handed}/{len(counts)} episodes"
    )


def score_cmd(
    path: str = typer.Argument(
        ...,
        help="Submission: a bundle folder (submission.toml), .onnx, manifest .json, random|zero|scripted|trot|bound, "
        "or module:factory.",
    ),
    task: str = typer.Option(None, "--task", help="Task id to score on."),
    tag: str = typer.Option(None, "--tag", help="Score on every task with this tag (track)."),
    episodes: int = typer.Option(None, "--episodes", "-n", min=1, help="Episodes (default: the task's eval_episodes)."),
    seed: int = typer.Option(0, "--seed", "-s", min=0, help="Root seed of the evaluation seeds."),
    out: Path = typer.Option(Path("runs/records"), "--out", help="Folder of result records."),
    trust_code: bool = typer.Option(False, "--trust-code", help="Allow a module:factory entry point (sandboxed)."),
    max_steps: int = typer.Option(
        None, "--max-steps", min=1, help="Override the episode length (changes the spec hash)."
    ),
    shield: str = typer.Option(
        None, "--shield", help="Run the policy under a runtime shield: budget or lookahead[:k] (default k 5)."
    ),
    fallback: str = typer.Option(
        "scripted", "--fallback", help="The shield's fallback controller: scripted (the task's) or zero."
    ),
    shield_margin: float = typer.Option(
        None, "--shield-margin", help="Budget shield: hand over when d - C_t <= this (default 1)."
    ),
) -> None:
    """Score a policy on a task's evaluation seeds and write a result record."""
    from safebench.evaluate import evaluate, task_for
    from safebench.policy.errors import PolicyRefused
    from safebench.registry import RegistryError, list_tasks, spec
    from safebench.shield import ShieldConfig, ShieldError

    if (task is None) == (tag is None):
        _fail("give exactly one of --task ID or --tag T")
    shield_config = None
    if shield is not None:
        try:
            shield_config = ShieldConfig.parse(shield, fallback, shield_margin)
        except ShieldError as exc:
            _fail(str(exc))
    elif shield_margin is not None or fallback != "scripted":
        _fail("--fallback and --shield-margin need --shield")
    try:
        tasks = [spec(task)] if task is not None else list_tasks(tag)
    except RegistryError as exc:
        _fail(str(exc))
    if not tasks:
        from safebench.cli_tasks import check_tags

        check_tags([tag])  # an unknown tag: the error names the close ones
        _fail(f"no task has tag {tag!r}")
    from safebench.cli_tasks import wide

    # Made per call so that COLUMNS and redirection are read when the command runs; piped, nothing is cut.
    console = wide(Console())
    from safebench import submission

    bundle, sources, missing, tier = None, {t.id: path for t in tasks}, [], None
    if submission.is_bundle(path):
        try:
            bundle = submission.load_bundle(path)
        except submission.BundleError as exc:
            _fail(str(exc))
        sources = {t.id: str(bundle.policy_for(t.id)) for t in tasks if bundle.policy_for(t.id) is not None}
        missing = [t.id for t in tasks if t.id not in sources]
        if not sources:
            _fail(f"{path}: the bundle has no policy file for any of the {len(tasks)} task(s) asked for")
        tasks = [t for t in tasks if t.id in sources]
        tier = submission.bundle_tier(bundle, [task_for(t, max_steps) for t in tasks])
    records, refused = [], []
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=True) as progress:
        for t in tasks:
            scored = task_for(t, max_steps)
            n = episodes or scored.eval_episodes
            bar = progress.add_task(escape(f"{t.id} [{Path(sources[t.id]).name}]"), total=n * scored.max_episode_steps)
            try:
                record = evaluate(
                    sources[t.id],
                    t,
                    root_seed=seed,
                    episodes=episodes,
                    trust_code=trust_code,
                    out_dir=out,
                    max_episode_steps=max_steps,
                    on_steps=lambda k, bar=bar: progress.advance(bar, k),
                    agent=None if bundle is None else bundle.name,
                    training=None if bundle is None else submission.training_block(bundle, scored, tier),
                    shield=shield_config,
                )
            except (PolicyRefused, ShieldError) as exc:
                refused.append(f"{t.id}: {exc}")  # the refusal names the file; the task is said here
                progress.remove_task(bar)
                continue
            records.append(record)
            progress.update(bar, completed=n * scored.max_episode_steps)
    if records:
        console.print(_summary_table(records))
        for rec in records:
            line = _shield_line(rec)
            if line:
                console.print(escape(line), highlight=False, soft_wrap=True)
        for rec in records:
            console.print(escape(f"record {out / (rec['name'] + '.json')}"), highlight=False, soft_wrap=True)
    if bundle is not None:
        tiers = sorted({rec["training"]["budget_tier"] for rec in records})
        console.print(
            escape(
                f"submission {bundle.name!r} (id {bundle.id}): {len(records)} of {len(records) + len(missing)} "
                f"task(s) scored, tier(s) {', '.join(tiers) or '-'}"
            ),
            highlight=False,
            soft_wrap=True,
        )
        if missing:
            Console(stderr=True).print(
                "[yellow]not covered[/yellow] (no <task id>.onnx/.json in the bundle; the entry is listed unranked): "
                + escape(", ".join(missing)),
                highlight=False,
                soft_wrap=True,
            )
    if refused:
        # One line per refused task; a single-task refusal is the whole output.
        for message in dict.fromkeys(refused):
            Console(stderr=True).print(f"[red]refused:[/red] {escape(message)}", highlight=False, soft_wrap=True)
        raise typer.Exit(2)


def export_cmd(
    checkpoint: Path = typer.Argument(
        ...,
        help="Checkpoint <stem>.json (with <stem>.safetensors beside it), its run folder, or the record `train` printed.",
    ),
    format: str = typer.Option(..., "--format", "-f", help="onnx | manifest"),
    out: Path = typer.Option(..., "--out", "-o", help="Output: x.onnx, or x(.json) for a manifest."),
    task: str = typer.Option(None, "--task", help="Task id (default: the checkpoint's task_id)."),
) -> None:
    """Export a training checkpoint as an ONNX file or a manifest + safetensors submission."""
    from safebench.cli_training import resolve_checkpoint
    from safebench.policy.architectures import ArchitectureError, export_manifest, export_onnx, load_checkpoint
    from safebench.registry import RegistryError, spec

    console = Console()
    checkpoint = resolve_checkpoint(checkpoint)
    if format not in ("onnx", "manifest"):
        _fail(f"--format must be onnx or manifest, got {format!r}")
    try:
        net, meta = load_checkpoint(checkpoint)
        task_id = task or meta.get("task_id")
        task_spec = spec(task_id) if task_id else None
        if format == "onnx":
            written = [export_onnx(net, net.arch, net.obs_norm, out, task_spec)]
        else:
            if task_spec is None:
                _fail(f"{checkpoint} names no task; pass --task ID (a manifest records the task's spaces)")
            written = list(export_manifest(net, net.arch, net.obs_norm, out, task_spec))
    except (ArchitectureError, RegistryError) as exc:
        _fail(str(exc))
    for p in written:
        console.print(escape(f"wrote {p}"), highlight=False)


def convert_sb3_cmd(
    model: Path = typer.Argument(..., help="A Stable-Baselines3 PPO or A2C model .zip (yours: SB3 unpickles it)."),
    task: str = typer.Option(..., "--task", help="Task id the model was trained on."),
    out: Path = typer.Option(..., "--out", "-o", help="Bundle folder to write <task id>.json + .safetensors into."),
    algo: str = typer.Option("auto", "--algo", help="ppo | a2c | auto"),
    vecnormalize: Path = typer.Option(
        None, "--vecnormalize", help="A saved VecNormalize (.pkl) whose observation statistics the model expects."
    ),
) -> None:
    """Convert an SB3 model into a manifest + safetensors submission with the same deterministic actions."""
    from safebench.convert import ConvertError, convert_sb3
    from safebench.registry import RegistryError

    try:
        paths = convert_sb3(model, task, out, algo=algo, vecnormalize=vecnormalize)
    except (ConvertError, RegistryError) as exc:
        _fail(str(exc))
    except ImportError as exc:
        _fail(f"the converter needs stable-baselines3 on this machine ({exc}); pip install stable-baselines3")
    for p in paths:
        Console().print(escape(f"wrote {p}"), highlight=False)


def register(app: typer.Typer) -> None:
    app.command("score")(score_cmd)
    app.command("export")(export_cmd)
    convert = typer.Typer(
        help="Convert a model from another library into a SafeBench submission.", no_args_is_help=True
    )
    convert.command("sb3")(convert_sb3_cmd)
    app.add_typer(convert, name="convert")
