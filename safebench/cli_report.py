"""``safebench report``: regenerate the leaderboard (Markdown, HTML, figures) from result records;
``safebench compare``: two sweep folders, record by record."""

from __future__ import annotations

from pathlib import Path

import typer

# safebench.report.clips.DEFAULT_CLIP_BUDGET_BYTES in MB (not imported: `safebench --help` stays light).
DEFAULT_CLIP_BUDGET_MB = 25.0


def register(app: typer.Typer) -> None:
    @app.command("report")
    def report(
        records_dir: Path = typer.Argument(Path("reports/records"), help="Folder of result records (*.json)."),
        out: Path = typer.Option(
            Path("reports"), "--out", "-o", help="Output folder for leaderboard.md, index.html, figures/."
        ),
        seed: int = typer.Option(0, help="Root seed of the bootstrap intervals (fixed: the report is deterministic)."),
        reps: int = typer.Option(2000, help="Bootstrap replicates per interval."),
        recursive: bool = typer.Option(False, "--recursive", help="Also read records in sub-folders."),
        no_figures: bool = typer.Option(False, "--no-figures", help="Skip the figures (tables only)."),
        no_videos: bool = typer.Option(
            False, "--no-videos", help="Skip the clips (OUT/clips/ is neither read nor written)."
        ),
        policies: list[Path] = typer.Option(
            [],
            "--policies",
            help="A sweep output folder the records were copied from (its records/ and runs/): its trained "
            "submissions and .onnx files are filmed. Repeatable.",
        ),
        clip_budget_mb: float = typer.Option(
            DEFAULT_CLIP_BUDGET_MB, "--clip-budget-mb", min=0.0, help="Size budget of all clips of the page."
        ),
    ) -> None:
        """Regenerate OUT/leaderboard.md, OUT/index.html, OUT/figures/ and OUT/clips/ from the records.

        Each task table gets one short clip per row: the first 10 s of the record's first evaluation
        episode, replayed and checked against the record, cached in OUT/clips/ by record name.
        """
        import warnings

        from safebench.report import generate_report
        from safebench.results import RecordError, RecordWarning

        if not records_dir.is_dir():
            typer.echo(f"error: records folder {records_dir} does not exist", err=True)
            raise typer.Exit(2)
        for folder in policies:
            if not folder.is_dir():
                typer.echo(f"error: --policies {folder} is not a folder", err=True)
                raise typer.Exit(2)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RecordWarning)  # each one is echoed below instead
                result = generate_report(
                    records_dir,
                    out,
                    seed=seed,
                    reps=reps,
                    recursive=recursive,
                    figures=not no_figures,
                    videos=not no_videos,
                    policies=policies,
                    clip_budget_bytes=int(round(clip_budget_mb * 1e6)),
                    on_clip=lambda message: typer.echo(message, err=True),
                )
        except RecordError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        for note in [] if result.clips is None else result.clips.problems:
            typer.echo(f"warning: clip: {note}", err=True)
        for problem in result.problems:
            typer.echo(f"warning: {problem}", err=True)
        clips = "" if result.clips is None else f", {len(result.clips.paths)} clips"
        typer.echo(
            f"{result.records} records -> {result.markdown}, {result.html}, {len(result.figures)} figures{clips}"
            + (f" ({len(result.problems)} skipped)" if result.problems else "")
        )
        if result.clips is not None and result.clips.left_out:
            typer.echo(f"warning: {result.clips.summary()}", err=True)
        if result.records == 0:
            typer.echo(f"warning: no readable records in {records_dir}", err=True)

    @app.command("compare")
    def compare(
        a: Path = typer.Argument(..., help="A sweep output folder (records/, runs/)."),
        b: Path = typer.Argument(..., help="Another one, e.g. the same sweep run by another executor."),
        json_out: Path | None = typer.Option(None, "--json", help="Write the comparison here as JSON."),
    ) -> None:
        """Whether two sweeps gave the same results: every record field but the clock's, the trained files
        byte for byte, the training curves but for their clock columns. Exit 0 when the same, 1 when not."""
        import json

        from safebench.cli_common import fail
        from safebench.compare import compare_sweeps
        from safebench.fileio import atomic_write_text

        try:
            report = compare_sweeps(a, b)
        except (ValueError, KeyError, OSError) as exc:  # exit 1 means "not the same"; a bad input is 2
            fail(f"cannot compare {a} and {b}: {exc}")
        verdict = {None: "n/a", True: "identical", False: "DIFFER"}
        for r in report["records"]:
            costs = " ".join(f"{t} {v:.3f}" for t, v in r["costs"].items())
            if r["files"] is None:
                files = "NOT CHECKED (no runs/ on either side)"
            else:
                files = verdict[all(r["files"].values()) if r["files"] else None]
            typer.echo(
                f"{r['task']}  {r['agent']}  return {r['return_mean']:.4f}  {costs}  | differing fields: "
                f"{', '.join(r['fields']) or 'none'}  | trained files: {files}  | curve: {verdict[r['curve']]}"
            )
        for side, folder in (("a", a), ("b", b)):
            for name in report[f"only_in_{side}"]:
                typer.echo(f"only in {folder}: {name}")
        typer.echo(f"same: {report['same']}")
        if json_out is not None:
            doc = {"a": str(a), "b": str(b), **report}
            try:
                atomic_write_text(json_out, json.dumps(doc, indent=2, sort_keys=True) + "\n")
            except OSError as exc:
                fail(f"cannot write {json_out}: {exc}")
        raise typer.Exit(0 if report["same"] else 1)
