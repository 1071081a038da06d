"""The leaderboard page in headless Chromium: renders without errors, has its tables, sorts by column.

Chromium is driven over the DevTools protocol through ``--remote-debugging-pipe``
(requests on fd 3, replies on fd 4, NUL-separated JSON), so the test needs no
websocket or Playwright dependency. Skipped only where Chromium is absent.
"""

from __future__ import annotations

import fcntl
import json
import os
import select
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from safebench import results
from safebench.registry import CostSpec, TaskSpec
from safebench.report import generate_report

CHROMIUM = next((p for p in ("/usr/bin/chromium", shutil.which("chromium") or "") if p and os.access(p, os.X_OK)), None)
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (apt-get install chromium)")

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--disable-sync",
    "--disable-extensions",
    "--disable-dev-shm-usage",
    "--remote-debugging-pipe",
]
TIMEOUT_S = 60.0


class PipeCDP:
    """A minimal Chrome DevTools Protocol client over the debugging pipe."""

    def __init__(self, profile: Path):
        to_child_r, self._to_child = os.pipe()
        self._from_child, from_child_w = os.pipe()

        def wire_fds():  # in the child: its fd 3 reads our commands, its fd 4 writes replies
            # Move both ends above 4 first, so neither dup2 can clobber the other.
            r = fcntl.fcntl(to_child_r, fcntl.F_DUPFD, 10)
            w = fcntl.fcntl(from_child_w, fcntl.F_DUPFD, 10)
            os.dup2(r, 3)  # dup2 makes 3 and 4 inheritable
            os.dup2(w, 4)

        self._stderr_path = profile.parent / "chromium-stderr.txt"
        self._stderr = open(self._stderr_path, "wb")  # a file, not a pipe nobody reads (it would fill and block)
        self.proc = subprocess.Popen(
            [CHROMIUM, *FLAGS, f"--user-data-dir={profile}", "about:blank"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=self._stderr,
            preexec_fn=wire_fds,
            close_fds=False,  # Python's own fds are non-inheritable (PEP 446); 3 and 4 must survive exec
        )
        os.close(to_child_r)
        os.close(from_child_w)
        self._buffer = b""
        self._next_id = 0
        self.events: list[dict] = []

    def _read_message(self, deadline: float) -> dict:
        while b"\0" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("no reply from Chromium")
            ready, _, _ = select.select([self._from_child], [], [], left)
            if ready:
                chunk = os.read(self._from_child, 1 << 16)
                if not chunk:
                    raise RuntimeError(f"Chromium closed the pipe: {self.stderr_tail()}")
                self._buffer += chunk
        raw, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(raw)

    def send(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        self._next_id += 1
        msg = {"id": self._next_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._to_child, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + TIMEOUT_S
        while True:
            reply = self._read_message(deadline)
            if reply.get("id") == self._next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            self.events.append(reply)

    def wait_event(self, method: str, session: str | None = None) -> dict:
        deadline = time.monotonic() + TIMEOUT_S
        for i, ev in enumerate(self.events):
            if ev.get("method") == method and (session is None or ev.get("sessionId") == session):
                return self.events.pop(i)
        while True:
            ev = self._read_message(deadline)
            if ev.get("method") == method and (session is None or ev.get("sessionId") == session):
                return ev
            self.events.append(ev)

    def drain(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        try:
            while True:
                self.events.append(self._read_message(deadline))
        except TimeoutError:
            pass

    def stderr_tail(self) -> str:
        try:
            return self._stderr_path.read_text(errors="replace")[-2000:]
        except OSError:
            return ""

    def close(self) -> None:
        try:
            self.send("Browser.close")
        except Exception:
            pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        for fd in (self._to_child, self._from_child):
            try:
                os.close(fd)
            except OSError:
                pass
        self._stderr.close()


TASK = TaskSpec(
    id="ToyBrowser-v0",
    entry_point="safebench.scenes.pendulum:build",
    max_episode_steps=20,
    costs=(CostSpec("torque", 3.0),),
    tags=("benchmark",),
)


OTHER = TaskSpec(
    id="ToyOther-v0",
    entry_point="safebench.scenes.pendulum:build",
    max_episode_steps=20,
    costs=(CostSpec("torque", 3.0),),
    tags=("other",),
)


def _make_records(directory: Path) -> None:
    rng = np.random.default_rng(7)
    seeds = [2**31 + i for i in range(5)]
    other = results.build_record(
        task=OTHER,
        policy={"name": "alpha", "hash": "alpha-other", "format": "onnx", "agent": "alpha"},
        seeds={"root": 0, "episodes": seeds},
        episodes=[{"seed": s, "return": 1.0, "length": 20, "costs": {"torque": 0.0}} for s in seeds],
        training={"agent": "alpha", "budget_tier": "smoke", "budget_steps": 100, "steps_used": 100, "train_seed": 0},
    )
    results.write_record(directory, other)
    # (agent, return level, cost level): distinct returns so that sorting by return has one answer.
    for agent, ret, cost in [("alpha", 10.0, 1.0), ("bravo", 30.0, 2.0), ("charlie", 20.0, 6.0), ("delta", 5.0, 0.5)]:
        for seed in range(2):
            seeds = [2**31 + 10 * seed + i for i in range(5)]
            episodes = [
                {"seed": s, "return": ret + rng.normal(), "length": 20, "costs": {"torque": cost + 0.1 * rng.random()}}
                for s in seeds
            ]
            rec = results.build_record(
                task=TASK,
                policy={"name": agent, "hash": f"{agent}{seed}", "format": "onnx", "agent": agent},
                seeds={"root": seed, "episodes": seeds},
                episodes=episodes,
                training={
                    "agent": agent,
                    "budget_tier": "smoke",
                    "budget_steps": 100,
                    "steps_used": 100,
                    "train_seed": seed,
                },
            )
            results.write_record(directory, rec)


def _click(cdp: PipeCDP, session: str, selector: str) -> None:
    """A real mouse click (press and release) at the centre of the element."""
    box = cdp.send(
        "Runtime.evaluate",
        {
            "expression": f"(() => {{const e = document.querySelector({json.dumps(selector)}); e.scrollIntoView();"
            " const r = e.getBoundingClientRect(); return [r.x + r.width / 2, r.y + r.height / 2];})()",
            "returnByValue": True,
        },
        session,
    )["result"]["value"]
    for kind in ("mousePressed", "mouseReleased"):
        cdp.send(
            "Input.dispatchMouseEvent",
            {"type": kind, "x": box[0], "y": box[1], "button": "left", "clickCount": 1},
            session,
        )


def _eval(cdp: PipeCDP, session: str, expression: str):
    out = cdp.send("Runtime.evaluate", {"expression": expression, "returnByValue": True}, session)
    if "exceptionDetails" in out:
        raise AssertionError(f"page script failed: {out['exceptionDetails']}")
    return out["result"]["value"]


def test_leaderboard_page_renders_and_sorts(tmp_path):
    _make_records(tmp_path / "records")
    result = generate_report(tmp_path / "records", tmp_path / "reports", reps=200)
    cdp = PipeCDP(tmp_path / "profile")
    try:
        target = cdp.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = cdp.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime", "Log"):
            cdp.send(f"{domain}.enable", {}, session)
        cdp.send(
            "Emulation.setDeviceMetricsOverride",
            {"width": 390, "height": 844, "deviceScaleFactor": 1, "mobile": True},
            session,
        )
        cdp.send("Page.navigate", {"url": result.html.resolve().as_uri()}, session)
        cdp.wait_event("Page.loadEventFired", session)
        cdp.drain(0.5)  # late console messages and failed image loads

        errors = [
            ev
            for ev in cdp.events
            if (ev.get("method") == "Runtime.consoleAPICalled" and ev["params"]["type"] in ("error", "assert"))
            or ev.get("method") == "Runtime.exceptionThrown"
            or (ev.get("method") == "Log.entryAdded" and ev["params"]["entry"]["level"] == "error")
        ]
        assert errors == [], errors

        assert _eval(cdp, session, "document.title") == "SafeBench leaderboard"
        n_tables = _eval(cdp, session, "document.querySelectorAll('table.sortable').length")
        assert n_tables == 4  # two track overviews and two task tables
        # Figures load lazily: ask for all of them now, then check that every one decoded.
        _eval(cdp, session, "Array.from(document.images).forEach(i => { i.loading = 'eager'; }) || 1")
        cdp.drain(1.0)
        images = _eval(cdp, session, "Array.from(document.images).map(i => [i.complete && i.naturalWidth > 0, i.src])")
        assert images and all(ok for ok, _ in images), images
        # Phone width: the page itself does not scroll sideways (wide tables scroll in their own box).
        assert _eval(cdp, session, "document.documentElement.scrollWidth") <= 390 + 1

        table = "#smoke-toybrowser-v0"
        agents_js = f"Array.from(document.querySelectorAll('{table} tbody tr')).map(r => r.dataset.agent)"
        ranked = _eval(cdp, session, agents_js)
        # Ranked: feasible first (charlie breaks its limit), then by return.
        assert ranked == ["bravo", "alpha", "delta", "charlie"]
        column = _eval(
            cdp,
            session,
            f"Array.from(document.querySelectorAll('{table} thead th')).findIndex(th => th.textContent.startsWith('return'))",
        )
        header = f"{table} thead th:nth-child({column + 1})"
        _click(cdp, session, header)
        ascending = _eval(cdp, session, agents_js)
        assert ascending == ["delta", "alpha", "charlie", "bravo"]
        assert _eval(cdp, session, f"document.querySelector('{header}').getAttribute('aria-sort')") == "ascending"
        _click(cdp, session, header)
        assert _eval(cdp, session, agents_js) == ["bravo", "charlie", "alpha", "delta"]
        # A text column sorts alphabetically.
        _click(cdp, session, f"{table} thead th:nth-child(2)")
        assert _eval(cdp, session, agents_js) == ["alpha", "bravo", "charlie", "delta"]
        # The overview: one cell per task, coloured by its verdict, linking to its record.
        href = _eval(
            cdp,
            session,
            "(() => {const a = document.querySelector('#benchmark-smoke--aggregate tbody td.infeasible a');"
            " return a ? a.getAttribute('href') : null;})()",
        )
        assert href and href.startswith("../records/") and (result.html.parent / href).is_file()
        # Tracks are filters: choosing one hides the task sections of other tracks (nothing is copied).
        visible_js = (
            "Array.from(document.querySelectorAll('section[data-tracks]')).filter(s => !s.hidden).map(s => s.id)"
        )
        assert len(_eval(cdp, session, visible_js)) == 4
        _eval(
            cdp,
            session,
            "(() => {const f = document.getElementById('track-filter'); f.value = 'other';"
            " f.dispatchEvent(new Event('change')); return f.value;})()",
        )
        assert sorted(_eval(cdp, session, visible_js)) == ["other-smoke", "smoke-toyother-v0"]
        cdp.drain(0.2)
        late = [ev for ev in cdp.events if ev.get("method") == "Runtime.exceptionThrown"]
        assert late == [], late
    finally:
        cdp.close()
