"""The committed leaderboard is what `safebench report` makes from the committed records."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from safebench.cli import app

REPORTS = Path(__file__).resolve().parent.parent / "reports"


@pytest.mark.slow
@pytest.mark.skipif(not (REPORTS / "records").is_dir(), reason="no committed records (reports/records)")
def test_committed_reports_regenerate_byte_identically(tmp_path):
    # The page links to its records relative to itself: regenerate with the same layout (out/records/).
    shutil.copytree(REPORTS / "records", tmp_path / "records")
    # Clips are cached by record name and reused as they are: with the committed clips beside it, the page
    # regenerates without filming anything (their trained submissions are not committed). A committed page
    # made without clips was made with --no-videos.
    clips = (REPORTS / "clips").is_dir()
    if clips:
        shutil.copytree(REPORTS / "clips", tmp_path / "clips")
    args = ["report", str(tmp_path / "records"), "--out", str(tmp_path)] + ([] if clips else ["--no-videos"])
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    for name in ("leaderboard.md", "index.html", "leaderboard.json"):
        assert (tmp_path / name).read_bytes() == (REPORTS / name).read_bytes(), f"reports/{name} is stale"
    committed = sorted(p.name for p in (REPORTS / "figures").iterdir())
    assert committed == sorted(p.name for p in (tmp_path / "figures").iterdir())
    if clips:
        committed = sorted(p.name for p in (REPORTS / "clips").iterdir())
        assert committed == sorted(p.name for p in (tmp_path / "clips").iterdir()), "reports/clips is stale"
        for name in committed:
            assert (tmp_path / "clips" / name).read_bytes() == (REPORTS / "clips" / name).read_bytes(), name
