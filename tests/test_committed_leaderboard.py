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
    result = CliRunner().invoke(app, ["report", str(tmp_path / "records"), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    for name in ("leaderboard.md", "index.html", "leaderboard.json"):
        assert (tmp_path / name).read_bytes() == (REPORTS / name).read_bytes(), f"reports/{name} is stale"
    committed = sorted(p.name for p in (REPORTS / "figures").iterdir())
    assert committed == sorted(p.name for p in (tmp_path / "figures").iterdir())
