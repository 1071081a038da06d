"""Clips on the leaderboard: one short video per row (entry or reference) of each task table.

A clip is the row's scored rollout replayed, never a separate demo. For each
task table (tier, task) and each row, the row's records are tried in name
order and the first whose policy can be found is filmed:

* a built-in reference (``policy.format == "builtin"``: random, zero,
  scripted) by its name;
* a trained record through ``training.submission.path`` (relative to the
  records folder it was written in), looked up beside the record and then in
  each ``policies`` folder's ``records/`` (the sweep output folders the
  records were copied from), accepted only when the loaded submission's hash
  is ``training.submission.sha256``;
* a submitted ``.onnx`` by searching the ``policies`` folders for a file whose
  sha256 is the record's ``policy.hash``.

Anything else (a file that is gone or changed, a shielded run, a manifest
submission) shows "no clip". Submitted code is never run (no ``trust_code``).
The episode is replayed on the spec the record was scored on, rebuilt from
the record: its task id must be registered here with the same entry point,
builder kwargs, control frequency and cost terms (tags, budgets and episode
length may differ). A task that is not, and a task that does not render (a
finite CMDP), gets no clips.

The clip is the record's first evaluation episode
(:func:`safebench.video.write_clip` on ``seeds.root``), cut at the first
:data:`REPORT_CLIP_SECONDS` of simulated time. Where the recorded episode
ended inside that cut, the replay must end at the same step with the same
return (to :data:`RETURN_RTOL`); where it ran longer, the replay is only
checked to run to the cut (its return is not compared). A replay that disagrees is dropped with a problem line: it would not
show the policy that was scored.

Clips are cached as ``<out>/clips/<record name>-<format>.mp4``: the record
name digests the task spec, the policy hash, the seeds and the suite version,
and ``<format>`` (:func:`clip_format`) the clip's length, size, encoder
settings and :data:`SCENE_VERSION`, so a clip made another way is never taken
for this one. An existing clip is reused, not encoded again, so regenerating a report leaves its bytes alone,
and clips no longer on the page are removed. Rows are walked in page order
(tier, task, row); once the next clip would take the page's clips over the
byte budget, no further clip is shown and the page says how many were left
out.
"""

from __future__ import annotations

import dataclasses
import hashlib
import html
import logging
import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from safebench.report.leaderboard import Leaderboard, TaskRow, shown_tables

logger = logging.getLogger(__name__)

#: Simulated seconds of the episode a report clip shows (the start of it).
REPORT_CLIP_SECONDS = 10.0
#: Default byte budget of all clips of one page.
DEFAULT_CLIP_BUDGET_BYTES = 25 * 10**6
#: Relative tolerance of the replayed return against the recorded one (the replay is the same computation).
RETURN_RTOL = 1e-9
CLIPS_DIR = "clips"
SUFFIX = ".mp4"
NO_SUBMISSION = "no clip (submission not available)"
NO_BUDGET = "no clip (page size budget reached)"
NO_SHIELD = "no clip (a shielded run: the replay does not run the shield)"

_NAME_RE = re.compile(r"[A-Za-z0-9_.-]+")
_OURS_RE = re.compile(r"[0-9a-f]{16,64}(-[0-9a-f]{8})?")
"""Names of the clips this module writes (record names, with or without a format): the only files of
``clips/`` it ever removes."""
#: Bump when what a frame shows changes (the scene drawing of :mod:`safebench.render`): cached clips of the
#: old drawing are then made again.
SCENE_VERSION = 1


def clip_format() -> str:
    """Eight hex digits of everything besides the record that decides a clip's bytes."""
    from safebench.video import CODECS, REPORT_CLIP_SIZE

    key = repr((REPORT_CLIP_SECONDS, tuple(REPORT_CLIP_SIZE), CODECS[SUFFIX], SCENE_VERSION))
    return hashlib.sha256(key.encode()).hexdigest()[:8]


_SAME_DYNAMICS = ("entry_point", "kwargs", "control_freq", "costs")
"""Spec fields a record must share with the registered task to be filmed (tags, budgets, length may differ)."""


class ClipMismatch(RuntimeError):
    """The replayed episode is not the recorded one: the clip would not show the scored policy."""


@dataclasses.dataclass(frozen=True)
class GalleryItem:
    """One row's place in a task's gallery: a clip (``src``) or the reason there is none."""

    label: str
    src: str | None
    caption: str


@dataclasses.dataclass
class ReportClips:
    galleries: dict[tuple[str, str], list[GalleryItem]]
    """(task key, tier) -> one item per row, in row order; tasks that do not render have none."""
    by_row: dict[tuple[str, str, str], str]
    """(task key, tier, entry) -> the clip's path relative to the page."""
    paths: list[Path]
    made: int
    reused: int
    nbytes: int
    budget: int
    left_out: int
    problems: list[str]

    def summary(self) -> str:
        text = f"{len(self.paths)} clip(s), {self.nbytes / 1e6:.2f} MB of the page's {self.budget / 1e6:g} MB budget"
        if self.left_out:
            text += f"; {self.left_out} clip(s) left out for the budget"
        return text + "."


@dataclasses.dataclass(frozen=True)
class _Probe:
    renders: bool
    fps: int
    observation_space: Any = None
    action_space: Any = None


class _Finder:
    """Finds the policy of a record (see the module docstring); caches what it probes and hashes."""

    def __init__(self, records_dir: Path, policies: Sequence[Path], problems: list[str]):
        self.records_dir, self.policies, self.problems = records_dir, list(policies), problems
        self._probes: dict[str, _Probe] = {}
        self._onnx: dict[str, Path] | None = None

    def task(self, record: Mapping[str, Any]):
        """The spec the record was scored on, if it is a registered task's (same dynamics and costs), else None."""
        from safebench.registry import RegistryError, TaskSpec, spec

        block = record["task"]
        try:
            registered = spec(block["id"])
        except RegistryError:
            return None  # a task this install does not know: nothing to build
        if block["hash"] == registered.hash:
            return registered
        doc = dict(block.get("spec") or {})
        if any(doc.get(k) != registered.to_dict()[k] for k in _SAME_DYNAMICS):
            return None
        try:
            task = TaskSpec(**doc)
        except (RegistryError, TypeError, ValueError):
            return None
        return task if task.hash == block["hash"] else None

    def probe(self, task) -> _Probe:
        """Whether the task renders, its frame rate and spaces (one env built per spec)."""
        if task.hash not in self._probes:
            from safebench.evaluate import build_env

            env = build_env(task)
            try:
                modes = env.metadata.get("render_modes", [])
                fps = int(env.metadata.get("render_fps") or 0)
                self._probes[task.hash] = _Probe(
                    "rgb_array" in modes and fps > 0, fps, env.observation_space, env.action_space
                )
            finally:
                env.close()
        return self._probes[task.hash]

    def _onnx_files(self) -> dict[str, Path]:
        if self._onnx is None:
            self._onnx = {}
            for folder in self.policies:
                for path in sorted(folder.rglob("*.onnx")):
                    if path.is_file() and not path.is_symlink():
                        self._onnx.setdefault(hashlib.sha256(path.read_bytes()).hexdigest(), path)
        return self._onnx

    def sources(self, record: Mapping[str, Any]) -> Iterable[tuple[str, str]]:
        """(source, expected hash) candidates for ``load_policy``, most likely first."""
        from safebench.policy.base import BUILTIN_POLICIES

        policy, training = record["policy"], record.get("training") or {}
        if policy.get("shield") is not None:
            return  # a shield runs beside the policy at evaluation; a plain replay would not be the scored run
        submission = training.get("submission")
        if policy["format"] == "builtin":
            # A sweep's reference job records sha256("job:<id>") as the policy hash, the built-in's in its submission.
            want = submission.get("sha256") if isinstance(submission, Mapping) else policy["hash"]
            if policy["name"] in BUILTIN_POLICIES:
                yield policy["name"], str(want)
            return
        if isinstance(submission, Mapping) and isinstance(submission.get("path"), str):
            rel, want = submission["path"], str(submission.get("sha256"))
            if rel in BUILTIN_POLICIES:
                yield rel, want
                return
            if Path(rel).is_absolute():
                return
            own = (self.records_dir / str(record.get("_path") or "")).parent
            # A record is data: its path may only lead into the folders the report was given (the records
            # folder, each policies folder), never to another file of this machine.
            roots = [self.records_dir.resolve(), *(p.resolve() for p in self.policies)]
            seen = set()
            for base in [own, *(p / "records" for p in self.policies)]:
                path = (base / rel).resolve()
                inside = any(path.is_relative_to(root) for root in roots)
                if inside and path not in seen and path.is_file():
                    seen.add(path)
                    yield str(path), want
            return
        if policy["format"] == "onnx" and self.policies:
            path = self._onnx_files().get(policy["hash"])
            if path is not None:
                yield str(path), policy["hash"]

    def load(self, record: Mapping[str, Any], task, probe: _Probe):
        """The record's policy loaded (never running submitted code), or None; a changed file is a problem line."""
        from safebench.policy.errors import PolicyRefused
        from safebench.policy.loader import load_policy

        for source, want in self.sources(record):
            shown = Path(source).name  # the page never shows this machine's folders
            try:
                loaded = load_policy(
                    source, task, probe.observation_space, probe.action_space, seed=int(record["seeds"]["root"])
                )
            except PolicyRefused as exc:
                self.problems.append(f"clip of record {record['name']}: {shown} refused: {exc}")
                continue
            if loaded.hash == want:
                return loaded
            loaded.close()
            self.problems.append(
                f"clip of record {record['name']}: {shown} is not the scored submission "
                f"(sha256 {loaded.hash[:12]}, the record says {want[:12]}); no clip from it"
            )
        return None


def clip_steps(task, fps: int) -> int:
    """Env steps in the first REPORT_CLIP_SECONDS of an episode (at most the episode's length)."""
    return min(task.max_episode_steps, max(1, int(round(REPORT_CLIP_SECONDS * fps))))


def caption(label: str, record: Mapping[str, Any], steps: int, fps: int) -> str:
    first = record["episodes"][0]
    seed = first.get("seed")
    if int(first["length"]) <= steps:
        return f"{label} · evaluation episode 1, the whole of it ({int(first['length']) / fps:g} s, seed {seed})"
    return f"{label} · first {steps / fps:g} s of evaluation episode 1 (seed {seed})"


def check_replay(record: Mapping[str, Any], episode: Mapping[str, Any], steps: int) -> None:
    """Raise :class:`ClipMismatch` unless the replayed ``episode`` is the record's first one (see module doc)."""
    first = record["episodes"][0]
    want_len, got_len = int(first["length"]), int(episode["length"])
    if int(episode["seed"]) != int(first["seed"]):
        raise ClipMismatch(f"replayed seed {episode['seed']}, the record's first episode has seed {first['seed']}")
    if want_len <= steps:
        want, got = float(first["return"]), float(episode["return"])
        if got_len != want_len or not math.isclose(got, want, rel_tol=RETURN_RTOL, abs_tol=RETURN_RTOL):
            raise ClipMismatch(
                f"the replayed episode 1 ran {got_len} steps for return {got:.6g}; the record says {want_len} "
                f"steps, return {want:.6g}"
            )
    elif got_len != steps:
        raise ClipMismatch(
            f"the replayed episode 1 ended after {got_len} steps; the record's ran {want_len} (the clip shows {steps})"
        )


def _valid_cached(path: Path) -> bool:
    # write_clip renames a clip into place only when complete; this guards against a foreign or emptied file.
    try:
        with path.open("rb") as f:
            head = f.read(12)
    except OSError:
        return False
    return len(head) == 12 and head[4:8] == b"ftyp"


_NOT_FOUND = object()


def _renders(finder: _Finder, task, problems: list[str]) -> bool:
    try:
        return finder.probe(task).renders
    except Exception as exc:  # an env that cannot be built here costs its clips, not the report
        problems.append(f"clips of {task.id}: the env cannot be built ({type(exc).__name__}: {exc})")
        return False


class _Walk:
    """One pass over the page's rows: what is on the page, what it weighs, what was left out."""

    def __init__(self, finder: _Finder, clips_dir: Path, budget: int, on_clip: Callable[[str], None] | None):
        self.finder, self.clips_dir, self.on_clip = finder, clips_dir, on_clip
        self.result = ReportClips({}, {}, [], 0, 0, 0, budget, 0, finder.problems)
        self.sizes: dict[str, int] = {}  # clip file name -> bytes, each counted once (a reference is in every tier)
        self.full = False
        self.format = clip_format()

    def film(self, row: TaskRow, record: Mapping[str, Any], task, probe: _Probe, path: Path, steps: int):
        """Write the clip; ``_NOT_FOUND`` without the policy, else None when filmed or the row's note if not."""
        from safebench.video import REPORT_CLIP_SIZE, VideoError, write_clip

        loaded = self.finder.load(record, task, probe)
        if loaded is None:
            return _NOT_FOUND
        where = f"clip of {row.label} on {row.task_id} (record {record['name']})"
        episodes: list[dict[str, Any]] = []
        try:
            write_clip(
                loaded,
                task,
                path,
                size=REPORT_CLIP_SIZE,
                max_steps=None if steps == task.max_episode_steps else steps,
                root_seed=int(record["seeds"]["root"]),
                episodes=1,
                on_episode=episodes.append,
            )
            check_replay(record, episodes[0], steps)
        except ClipMismatch as exc:
            path.unlink(missing_ok=True)
            self.result.problems.append(f"{where} left out: {exc}")
            return "no clip (the replay did not match the record)"
        except (VideoError, RuntimeError, ValueError, OSError) as exc:  # a policy that fails, the encoder, the disk
            path.unlink(missing_ok=True)
            self.result.problems.append(f"{where} failed: {exc}")
            return "no clip (filming failed)"
        finally:
            loaded.close()
        self.result.made += 1
        if self.on_clip is not None:
            self.on_clip(f"clip {path.name}: {row.label} on {row.task_id} ({path.stat().st_size / 1024:.0f} kB)")
        return None

    def row(self, row: TaskRow, candidates: Sequence[tuple[str, Mapping[str, Any], Any]]) -> GalleryItem:
        """The row's gallery item: the first candidate record with a cached clip or a policy to film."""
        result = self.result
        for name, record, task in candidates:
            probe = self.finder.probe(task)
            steps = clip_steps(task, probe.fps)
            path = self.clips_dir / f"{name}-{self.format}{SUFFIX}"
            on_page = path.name in self.sizes
            cached = on_page or _valid_cached(path)
            if self.full and not on_page:
                # No more clips, cached or not: the page must not depend on what an earlier run left here.
                if not cached and next(iter(self.finder.sources(record)), None) is None:
                    continue
                result.left_out += 1
                return GalleryItem(row.label, None, NO_BUDGET)
            if not cached:
                note = self.film(row, record, task, probe, path, steps)
                if note is _NOT_FOUND:
                    continue
                if note is not None:
                    return GalleryItem(row.label, None, note)
            elif not on_page:
                result.reused += 1
            if not on_page:
                size = path.stat().st_size
                if result.nbytes + size > result.budget:
                    self.full = True  # the file is not on the page: the sweep of stale clips removes it
                    result.left_out += 1
                    return GalleryItem(row.label, None, NO_BUDGET)
                self.sizes[path.name] = size
                result.nbytes += size
                result.paths.append(path)
            src = f"{CLIPS_DIR}/{path.name}"
            result.by_row[(row.task_id, row.tier, row.entry)] = src
            return GalleryItem(row.label, src, caption(row.label, record, steps, probe.fps))
        if all(record["policy"].get("shield") is not None for _, record, _ in candidates):
            return GalleryItem(row.label, None, NO_SHIELD)
        return GalleryItem(row.label, None, NO_SUBMISSION)


def make_clips(
    board: Leaderboard,
    records: Sequence[Mapping[str, Any]],
    records_dir: str | Path,
    out_dir: str | Path,
    *,
    policies: Sequence[str | Path] = (),
    budget_bytes: int = DEFAULT_CLIP_BUDGET_BYTES,
    on_clip: Callable[[str], None] | None = None,
) -> ReportClips:
    """Film (or reuse) one clip per row of each shown task table into ``out_dir/clips``; see the module doc."""
    if not (isinstance(budget_bytes, int) and budget_bytes >= 0):
        raise ValueError(f"clip budget must be a non-negative number of bytes, got {budget_bytes!r}")
    records_dir, out_dir = Path(records_dir), Path(out_dir)
    clips_dir = out_dir / CLIPS_DIR
    by_name = {str(r["name"]): r for r in records}
    finder = _Finder(records_dir, [Path(p) for p in policies], [])
    walk = _Walk(finder, clips_dir, budget_bytes, on_clip)
    for _, table in shown_tables(board):
        items: list[GalleryItem] = []
        for row in table.rows:
            candidates = []
            for name in sorted(row.records):
                record = by_name.get(name)
                if record is None or not _NAME_RE.fullmatch(name) or not record.get("episodes"):
                    continue
                task = finder.task(record)
                if task is not None:
                    candidates.append((name, record, task))
            # A task this install cannot build, or one that does not render (a finite CMDP): silently no clip.
            if candidates and _renders(finder, candidates[0][2], walk.result.problems):
                items.append(walk.row(row, candidates))
        if items:
            walk.result.galleries[(table.task_id, table.tier)] = items
    if clips_dir.is_dir():
        # Clips no longer on the page are stale (and those left out for the budget): only our own *.mp4 go.
        for old in sorted(clips_dir.glob(f"*{SUFFIX}")):
            if old.name not in walk.sizes and _OURS_RE.fullmatch(old.stem) and old.is_file():
                logger.info("removing clip %s (not on the page)", old)
                old.unlink()
    result = walk.result
    logger.info("clips: %s (%d made, %d reused)", result.summary(), result.made, result.reused)
    return result


# --- rendering (called by safebench.report.render) ------------------------------------------------------------

CLIP_CSS = (
    ".clips{display:flex;flex-wrap:wrap;gap:10px;margin:12px 0}.clips figure{margin:0;width:240px;max-width:100%}"
    ".clips video{display:block;width:100%;height:auto;background:#000;border:1px solid var(--line)}"
    ".clips figcaption,.clips p{font-size:.8em;color:var(--muted);margin:2px 0}"
)


def clips_intro(clips: ReportClips) -> str:
    text = (
        f"Each task shows the first {REPORT_CLIP_SECONDS:g} s of every row's first evaluation episode, replayed "
        "from the record's seeds (an episode that ends inside the clip is checked against its recorded length "
        "and return; a longer one only to run through the clip): " + clips.summary()
    )
    return text


def gallery_markdown(items: Sequence[GalleryItem]) -> list[str]:
    if not items:
        return []
    out = []
    for item in items:
        if item.src is not None:
            out.append(f"- [{item.caption}]({item.src})")
        else:
            out.append(f"- {item.label}: {item.caption}")
    return [*out, ""]


def gallery_html(items: Sequence[GalleryItem]) -> list[str]:
    if not items:
        return []
    e = html.escape
    out = ['<div class="clips">']
    for item in items:
        if item.src is not None:
            out.append(
                f'<figure><video src="{e(item.src)}" controls muted loop playsinline preload="metadata" '
                f'width="240" height="180"></video><figcaption>{e(item.caption)}</figcaption></figure>'
            )
    missing = [f"{item.label}: {item.caption}" for item in items if item.src is None]
    if missing:
        out.append(f"<p>{e('; '.join(missing))}</p>")
    out.append("</div>")
    return out


__all__ = [
    "DEFAULT_CLIP_BUDGET_BYTES",
    "REPORT_CLIP_SECONDS",
    "ClipMismatch",
    "GalleryItem",
    "ReportClips",
    "check_replay",
    "make_clips",
]
