"""Training you can follow: every agent's per-iteration row, to a progress bar, log lines or TensorBoard.

Every baseline agent writes one row per training iteration through its
``TrainLog`` (``train.csv``; TensorBoard when the ``tensorboard`` package is
installed): ``iteration``, ``steps``, ``wall_time_s``, ``steps_per_s``, the
mean episodic ``return``, ``cost`` and ``cost_<term>`` of the episodes that
finished in the iteration, ``ep_len``, the multipliers ``lambda_<term>``
(Lagrangian agents) and the update's statistics (``pg_loss``, ``v_loss``,
``entropy``, ``approx_kl``, ...). ``TrainLog`` hands each row to
:func:`notify`, so anything registered with :func:`observing` sees it as it
is written; the ``safebench train`` command registers a
:class:`TrainingProgress`.

:class:`TrainingProgress` shows, on a terminal, one bar: steps done of the
budget, steps/s, time left, and the last iteration's return, each cost term
and each λ. When the output is not a terminal (a pipe, a CI log) it prints
one line per iteration instead, as Stable-Baselines3 does.

TensorBoard tags follow the usual groups (:func:`tensorboard_tag`):
``rollout/`` for what the episodes did (return, cost, cost per term,
episode length, episodes), ``time/`` for wall time and throughput, and
``train/`` for the rest (losses, entropy, KL, the multipliers λ).
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable, Iterator, Mapping
from typing import Any

logger = logging.getLogger(__name__)

Observer = Callable[[Mapping[str, Any]], None]
_observers: list[Observer] = []

#: Columns that describe the episodes of an iteration (TensorBoard group ``rollout/``).
ROLLOUT_COLUMNS = frozenset({"return", "cost", "ep_len", "episodes"})
#: Columns about time (TensorBoard group ``time/``).
TIME_COLUMNS = frozenset({"wall_time_s", "steps_per_s", "iteration"})


def notify(row: Mapping[str, Any]) -> None:
    """Hand one training row to every observer (called by ``TrainLog.write``).

    An observer that raises is logged and dropped: following a run must never
    stop it.
    """
    for observer in list(_observers):
        try:
            observer(row)
        except Exception:
            logger.exception("training observer %r failed and was removed", observer)
            with contextlib.suppress(ValueError):
                _observers.remove(observer)


@contextlib.contextmanager
def observing(observer: Observer) -> Iterator[Observer]:
    """Register ``observer`` for the rows written while the block runs (in this process)."""
    _observers.append(observer)
    try:
        yield observer
    finally:
        with contextlib.suppress(ValueError):
            _observers.remove(observer)


def tensorboard_tag(column: str) -> str:
    """The TensorBoard tag of a ``train.csv`` column: ``rollout/``, ``time/`` or ``train/`` + the column."""
    if column in ROLLOUT_COLUMNS or column.startswith("cost_"):
        return f"rollout/{column}"
    if column in TIME_COLUMNS:
        return f"time/{column}"
    return f"train/{column}"


def _num(value: Any) -> float | None:
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _fmt(value: Any) -> str:
    x = _num(value)
    if x is None:
        return "-"
    return f"{x:.3g}" if abs(x) < 1000 else f"{x:.0f}"


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds}s"
    minutes, s = divmod(seconds, 60)
    if minutes < 60:
        return f"{minutes}m{s:02d}s"
    hours, m = divmod(minutes, 60)
    return f"{hours}h{m:02d}m"


def summary(row: Mapping[str, Any]) -> str:
    """The last iteration's outcome: return, each cost term, each λ (``-`` where no episode finished)."""
    parts = [f"return {_fmt(row.get('return'))}"]
    parts += [f"{k} {_fmt(v)}" for k, v in row.items() if k.startswith("cost_")]
    parts += [f"λ_{k[len('lambda_') :]} {_fmt(v)}" for k, v in row.items() if k.startswith("lambda_")]
    if not any(k.startswith("lambda_") for k in row) and "lambda" in row:
        parts.append(f"λ {_fmt(row['lambda'])}")
    return "  ".join(parts)


class TrainingProgress:
    """A training run's rows as a rich progress bar (terminal) or one log line per iteration.

    ``total_steps``: the budget's steps (the bar's end). Use as a context
    manager around the training, with the instance registered by
    :func:`observing`.
    """

    def __init__(self, label: str, total_steps: int, console, *, terminal: bool | None = None):
        self.label = label
        self.total = int(total_steps)
        self.console = console
        self.terminal = console.is_terminal if terminal is None else terminal
        self.rows = 0
        self._progress = None
        self._bar = None
        self._start = time.perf_counter()

    def __enter__(self) -> TrainingProgress:
        self._start = time.perf_counter()
        if self.terminal:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
            from rich.text import Text

            class _Bar(Progress):
                stats = ""

                def get_renderables(self):  # the bar, then the last iteration's outcome on its own line
                    yield self.make_tasks_table(self.tasks)
                    if self.stats:
                        yield Text("  " + self.stats, overflow="fold")

            self._progress = _Bar(
                TextColumn("{task.description}"),
                BarColumn(bar_width=30),
                MofNCompleteColumn(),
                TextColumn("steps  {task.fields[sps]} steps/s  ETA"),
                TimeRemainingColumn(),
                console=self.console,
                transient=False,
            )
            self._progress.__enter__()
            self._bar = self._progress.add_task(self.label, total=self.total, sps="-")
        return self

    def __exit__(self, *exc) -> None:
        if self._progress is not None:
            self._progress.__exit__(*exc)
            self._progress = None

    def eta(self, steps: float, wall_time_s: float | None = None) -> float | None:
        """Seconds left at the average rate so far.

        ``wall_time_s``: the run's own clock at ``steps`` (the row's column). A sweep
        reads a job's rows from its ``train.csv`` some time after they are written,
        several at once, so this observer's clock would give every row of a batch the
        same elapsed time; it is used only where the row has no time.
        """
        elapsed = time.perf_counter() - self._start if wall_time_s is None else wall_time_s
        if steps <= 0 or elapsed <= 0:
            return None
        return max(self.total - steps, 0) * elapsed / steps

    def __call__(self, row: Mapping[str, Any]) -> None:
        self.rows += 1
        steps = _num(row.get("steps")) or 0.0
        sps = _num(row.get("steps_per_s"))
        stats = summary(row)
        if self._progress is not None:
            self._progress.stats = stats
            self._progress.update(self._bar, completed=min(steps, self.total), sps=_fmt(sps))
            return
        self.console.print(self.line(row), highlight=False, soft_wrap=True, markup=False)

    def line(self, row: Mapping[str, Any]) -> str:
        """One log line for an iteration (the non-terminal output)."""
        steps = _num(row.get("steps")) or 0.0
        return (
            f"{self.label}  iter {row.get('iteration', self.rows)}  steps {int(steps)}/{self.total}  "
            f"{_fmt(row.get('steps_per_s'))} steps/s  ETA {_duration(self.eta(steps, _num(row.get('wall_time_s'))))}  {summary(row)}"
        )
