"""The docs stand alone: the tutorial's example scripts run and give submissions the scorer accepts; links resolve."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from safebench.evaluate import evaluate

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"


def _run(script: str, *args: str, cwd: Path) -> None:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run(
        [sys.executable, str(DOCS / "examples" / script), *args], cwd=cwd, capture_output=True, text=True, env=env,
        timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("script", "args"),
    [
        ("train_sb3.py", ["--steps", "256"]),
        ("train_torch.py", ["--iterations", "2", "--episodes", "2"]),
    ],
)
def test_example_scripts_make_scorable_submissions(tmp_path, script, args):
    pytest.importorskip("stable_baselines3") if "sb3" in script else None
    _run(script, *args, "--out", "policy.onnx", cwd=tmp_path)
    record = evaluate(str(tmp_path / "policy.onnx"), "SafePendulum-v1", episodes=2)
    assert record["status"] == "ok" and all(ep["status"] == "ok" for ep in record["episodes"])


def test_doc_links_resolve():
    pages = [ROOT / "README.md", *DOCS.glob("*.md")]
    assert {p.name for p in DOCS.glob("*.md")} >= {"tutorial.md", "theory.md", "architecture.md", "tasks.md"}
    for page in pages:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if "://" in target:
                continue
            assert (page.parent / target).exists(), f"{page.name} links to {target}, which does not exist"
