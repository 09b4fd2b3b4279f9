"""Safe outputs: checked before any work, written atomically, never an input, never NaN.

- :func:`check_output` runs before a command computes anything: an output that resolves to
  the same file as one of the command's inputs is refused (smasense never overwrites its
  inputs), and so is one that cannot be written (its parent is a file, a read-only or
  unreachable place); missing folders are created only when the result is written.
- :func:`atomic_path` writes beside the target and moves the file into place only on
  success: a failed command leaves neither a half-written file nor a temporary one.
- :func:`check_finite_frame` and :func:`dumps_json` keep NaN and infinity out of every
  table and JSON document smasense writes (docs/decisions.md, D20).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError, data_row


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; move it onto ``target`` only on success.

    The temporary file lives in the target's directory so that the final ``os.replace``
    is atomic on POSIX file systems.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp makes the file private (0600): give it the target's mode, or what the
        # user's umask gives a new file
        if target.exists():
            mode = target.stat().st_mode & 0o7777
        else:
            umask = os.umask(0)
            os.umask(umask)
            mode = 0o666 & ~umask
        os.chmod(tmp_path, mode)
        os.replace(tmp_path, target)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_text_atomic(target: str | os.PathLike, text: str) -> None:
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Whether two paths name one file (links included; by their resolved paths where
    one does not exist yet)."""
    a, b = Path(a), Path(b)
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def _writable_dir(folder: Path) -> str | None:
    """Why files cannot be created in an existing folder, or None (tried for real: a
    permission bit says nothing about a read-only mount or a pseudo file system)."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".smasense-probe.", dir=folder)
    except OSError as exc:
        return exc.strerror or str(exc)
    os.close(fd)
    os.unlink(probe)
    return None


def check_output(path: str | os.PathLike, option: str = "out",
                 inputs: Iterable[str | os.PathLike | None] = (), folder: bool = False,
                 suffixes: Iterable[str] = ()) -> Path:
    """Check an output before the work: its suffix, that it is none of ``inputs``, that it
    is (or can become) a file -- or with ``folder`` a directory -- that can be written."""
    out = Path(path)
    allowed = tuple(suffixes)
    if allowed and out.suffix.lower() not in allowed:
        raise InputError(option, str(out), f"must end in {' or '.join(allowed)}")
    for given in inputs:
        if given is None:
            continue
        inp = Path(given)
        if same_file(out, inp):
            raise InputError(option, str(out), f"is the input {inp}: smasense never overwrites "
                             "an input; choose another name")
    if out.exists():
        if folder and not out.is_dir():
            raise InputError(option, str(out), "exists and is not a folder")
        if not folder and out.is_dir():
            raise InputError(option, str(out), "is a folder, not a file")
        if not folder and not os.access(out, os.W_OK):
            raise InputError(option, str(out), "exists and is read-only")
    # the nearest existing ancestor must be a folder in which files can be created
    probe = out if (folder and out.exists()) else out.parent
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise InputError(option, str(out), f"cannot be created: {probe} is a file")
    problem = _writable_dir(probe) if probe.exists() else "no such place"
    if problem:
        raise InputError(option, str(out), f"cannot write in {probe}: {problem}")
    return out


def check_distinct(path: str | os.PathLike | None, option: str,
                   others: dict[str, str | os.PathLike | None]) -> None:
    """Refuse an output that is another output of the same command (``others``: option ->
    path): the second write would replace the first."""
    if path is None:
        return
    for other, given in others.items():
        if given is not None and same_file(path, given):
            raise InputError(option, str(path), f"is also {other}: choose another name")


def check_finite_frame(frame, source: str, what: str = "output") -> None:
    """Refuse a table with NaN or infinity in a numeric column (names column and row)."""
    for col in frame.columns:
        values = frame[col].to_numpy()
        if values.dtype.kind not in "fiu":
            continue
        bad = ~np.isfinite(values.astype(float, copy=False))
        if bad.any():
            row = int(np.argmax(bad))
            raise InputError(source, col, f"the {what} is not finite at {data_row(row)} "
                             f"({float(values[row]):g}); nothing was written")


def finite_or_none(obj: Any) -> Any:
    """The object with every non-finite float replaced by None (JSON has no NaN)."""
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return finite_or_none(obj.tolist())
    if isinstance(obj, dict):
        return {str(k): finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_none(v) for v in obj]
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def dumps_json(obj: Any, **kw) -> str:
    """Strict JSON: non-finite numbers become null, never the invalid ``NaN`` literal."""
    return json.dumps(finite_or_none(obj), allow_nan=False, **kw)
