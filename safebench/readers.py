"""Reading a submitter's files without letting the file decide what is read.

A path in a submission is a claim about a file; the file behind it can be a
FIFO (a read that never returns), a device (``/dev/zero``: a read that never
ends), a symlink out of the submission's folder (a file of the scorer's), or
grow while it is read. :func:`read_regular` opens a path so that none of these
gets further than one readable refusal:

* with ``folder``, the path must resolve (symlinks followed) to a file inside
  ``folder``; the resolved path is then opened with ``O_NOFOLLOW``, so a
  symlink swapped in after the check is not followed either;
* the open is ``O_NONBLOCK`` (opening a FIFO does not wait for a writer) and
  ``fstat`` on the open descriptor must say *regular file* before one byte is
  read;
* a submitter's file (``submission=True``) must also have a single hard link,
  and the submitted file itself (no ``folder``) must not be a symlink;
* the size is checked against ``limit`` before the read, and the read stops at
  ``limit + 1`` bytes (a file that grows past its stated size is refused, not
  read to the end).

:func:`parse_json` parses JSON with a bounded nesting depth (a deep document
is a refusal, not a ``RecursionError``). Submission loaders use the wrappers
in :mod:`safebench.policy.files`, which raise ``PolicyRefused``; task files
and result records use these directly. This module imports nothing of
safebench, so any part can use it.
"""

from __future__ import annotations

import json
import os
import re
import stat
from pathlib import Path
from typing import Any

MAX_JSON_DEPTH = 64


class FileRefused(ValueError):
    """A file that will not be read; the message is one line naming the file and the reason."""


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISLNK, "a symlink"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def _inside(path: str, folder: str) -> bool:
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def open_regular(
    path: str | os.PathLike,
    *,
    folder: str | os.PathLike | None = None,
    what: str = "file",
    submission: bool = False,
) -> int:
    """A read-only descriptor of the regular file at ``path`` (see the module docstring), or :class:`FileRefused`.

    ``submission``: a submitter's file, so also refused when it has more than one hard link (a link made
    to a file of the scorer's looks like any other file in the folder) and, given without a ``folder``
    (the submitted file itself), when it is a symlink (it would be followed anywhere).
    """
    path = Path(path)
    real = os.path.realpath(path)
    if submission and folder is None and os.path.islink(path):
        raise FileRefused(f"{path}: {what} is a symlink (to {real}); pass the file itself; refused")
    if folder is not None:
        real_folder = os.path.realpath(folder)
        if not _inside(real, real_folder) or real == real_folder:
            raise FileRefused(f"{path}: {what} resolves to {real}, outside its folder {real_folder}; refused")
    try:
        fd = os.open(real, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise FileRefused(f"{path}: cannot open {what}: {exc.strerror or exc}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise FileRefused(f"{path}: {what} is {_kind(mode)}, not a regular file; refused")
        links = os.fstat(fd).st_nlink
        if submission and links > 1:
            raise FileRefused(f"{path}: {what} has {links} hard links (a link to another file?); refused")
    except BaseException:
        os.close(fd)
        raise
    return fd


def read_regular(
    path: str | os.PathLike,
    limit: int,
    *,
    folder: str | os.PathLike | None = None,
    what: str = "file",
    submission: bool = False,
) -> bytes:
    """The bytes of the regular file at ``path``, at most ``limit`` of them, or :class:`FileRefused`."""
    fd = open_regular(path, folder=folder, what=what, submission=submission)
    try:
        size = os.fstat(fd).st_size
        if size > limit:
            raise FileRefused(f"{path}: {what} of {size} bytes exceeds the limit of {limit} bytes")
        chunks, got = [], 0
        while got <= limit:
            chunk = os.read(fd, min(1 << 20, limit + 1 - got))
            if not chunk:
                break
            chunks.append(chunk)
            got += len(chunk)
        if got > limit:
            raise FileRefused(f"{path}: {what} grew past the limit of {limit} bytes while it was read")
        return b"".join(chunks)
    except OSError as exc:
        raise FileRefused(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)


def read_head(
    path: str | os.PathLike,
    n: int,
    *,
    folder: str | os.PathLike | None = None,
    what: str = "file",
    submission: bool = False,
) -> bytes:
    """The first ``n`` bytes of the regular file at ``path`` (for sniffing its format), or :class:`FileRefused`."""
    fd = open_regular(path, folder=folder, what=what, submission=submission)
    try:
        return os.read(fd, n)
    except OSError as exc:
        raise FileRefused(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.S)
_JSON_BRACKET = re.compile(r"[\[\]{}]")


def json_depth_exceeds(text: str, max_depth: int) -> bool:
    """True if the JSON text nests arrays/objects deeper than ``max_depth`` (brackets inside strings skipped)."""
    depth = 0
    for bracket in _JSON_BRACKET.findall(_JSON_STRING.sub("", text)):
        if bracket in "[{":
            depth += 1
            if depth > max_depth:
                return True
        else:
            depth -= 1
    return False


def parse_json(data: bytes, what: str, max_depth: int = MAX_JSON_DEPTH) -> Any:
    """Parse UTF-8 JSON nested at most ``max_depth`` deep; a :class:`FileRefused` naming ``what`` otherwise."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FileRefused(f"{what} is not UTF-8 ({exc.reason} at byte {exc.start})") from None
    if json_depth_exceeds(text, max_depth):
        raise FileRefused(f"{what} nests JSON deeper than {max_depth} levels; refused")
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as exc:  # ValueError covers an integer of more digits than Python parses
        raise FileRefused(f"{what} is not valid JSON ({str(exc)[:200]})") from None
