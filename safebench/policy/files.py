"""Reading a submission's files: :mod:`safebench.readers` with refusals as :class:`PolicyRefused`.

Every file a submission loader opens goes through :func:`safe_read` (or
:func:`safe_head`): only regular files with one hard link, inside the submission's
folder where one is given (the submitted file itself not a symlink), size-capped before the read starts (see :mod:`safebench.readers`
for how). :func:`safe_json` parses a manifest with a bounded nesting depth.
"""

from __future__ import annotations

import os
from typing import Any

from safebench.policy.errors import PolicyRefused
from safebench.readers import MAX_JSON_DEPTH, FileRefused, parse_json, read_head, read_regular

__all__ = ["FileRefused", "MAX_JSON_DEPTH", "safe_head", "safe_json", "safe_read"]


def safe_read(path: str | os.PathLike, folder: str | os.PathLike | None, limit: int, what: str = "file") -> bytes:
    """The bytes of a submission file (regular, inside ``folder``, at most ``limit``), or :class:`PolicyRefused`."""
    try:
        return read_regular(path, limit, folder=folder, what=what, submission=True)
    except FileRefused as exc:
        raise PolicyRefused(str(exc)) from None


def safe_head(path: str | os.PathLike, n: int, folder: str | os.PathLike | None = None, what: str = "file") -> bytes:
    """The first ``n`` bytes of a submission file, for sniffing its format, or :class:`PolicyRefused`."""
    try:
        return read_head(path, n, folder=folder, what=what, submission=True)
    except FileRefused as exc:
        raise PolicyRefused(str(exc)) from None


def safe_json(data: bytes, what: str, max_depth: int = MAX_JSON_DEPTH) -> Any:
    """JSON of a submission file, nested at most ``max_depth`` deep, or :class:`PolicyRefused`."""
    try:
        return parse_json(data, what, max_depth)
    except FileRefused as exc:
        raise PolicyRefused(str(exc)) from None
