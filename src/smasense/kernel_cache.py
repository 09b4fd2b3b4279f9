"""Where numba caches smasense's compiled kernels: a folder named by a digest of their
sources (D51).

numba checks a cached function against the source file that defines it alone. A kernel
inlines the material model, the actuator step and their layout constants from other files,
so an edit of ``material/kernels.py`` left the particle filters' and the actuator's caches
in place, with the old code and the old layout compiled in (a checkout, ``git pull`` or an
editable install sees this; a fresh ``pip install`` writes every file anew). The cache
folder is therefore named by a digest of every file that defines kernels and of the
package's modules those import (``KERNEL_SOURCES``): any edit of any of them gives a new
folder, and the first run after it compiles again.

:func:`configure` runs when ``smasense`` is imported, before any kernel is defined. It sets
``NUMBA_CACHE_DIR`` (numba reads it when a cached function is defined, and re-reads the
environment later): ``<package>/__pycache__/numba-<digest>`` where the package's folder is
writable, else ``$XDG_CACHE_HOME/smasense/numba-<digest>`` (``~/.cache``); under a
``NUMBA_CACHE_DIR`` the user set, ``<that folder>/smasense-<digest>``. Child processes
inherit the folder. Of the folders of other digests beside it, the two most recently used
stay. ``SMASENSE_NUMBA_CACHE=numba`` leaves numba's own locations (``tools/mutation.py``
manages those entries itself).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent
ENV = "NUMBA_CACHE_DIR"
_MARKERS = ("numba-", "smasense-")  # prefixes of the folders this module names
KEEP = 3  # cache folders kept: switching between branches does not compile every time
OPT_OUT = "SMASENSE_NUMBA_CACHE"  # "numba": numba's own locations (tools/mutation.py)


# the files that define compiled kernels, and the package's modules they import (whose
# constants and functions a kernel may compile in); tests/test_kernel_cache.py checks that
# the list covers every such file
KERNEL_SOURCES = (
    "thermal.py",
    "material/__init__.py",
    "material/kernels.py",
    "systems/__init__.py",
    "systems/coupled.py",
    "errors.py",
    "estimators/base.py",
    "estimators/brinson.py",
    "estimators/gaussian.py",
    "estimators/kalman.py",
    "estimators/model.py",
    "estimators/particle.py",
    "estimators/resampling.py",
)


def kernel_sources(package: Path = PACKAGE) -> list[Path]:
    """The source files whose digest names the cache folder, in a fixed order."""
    return [package / name for name in KERNEL_SOURCES]


def digest(files: list[Path] | None = None, package: Path = PACKAGE) -> str:
    """16 hex digits of SHA-256 over the files' paths (relative to the package) and bytes,
    with the Python and numba versions."""
    h = hashlib.sha256()
    h.update(sys.version.encode())
    try:
        from importlib.metadata import version

        h.update(version("numba").encode())
    except Exception:  # numba without metadata: its own cache index still checks it
        pass
    for f in kernel_sources(package) if files is None else files:
        h.update(str(f.relative_to(package) if f.is_relative_to(package) else f.name).encode())
        h.update(b"\0")
        try:
            h.update(f.read_bytes())
        except OSError:  # a file the list names is gone: a digest all the same
            h.update(b"missing")
        h.update(b"\0")
    return h.hexdigest()[:16]


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
        return True
    except OSError:
        return False


def cache_folder(key: str | None = None) -> Path:
    """The folder numba caches smasense's kernels in (see the module's docstring)."""
    key = digest() if key is None else key
    user = os.environ.get(ENV)
    if user:
        base = Path(user)
        if base.name in (f"numba-{key}", f"smasense-{key}"):
            return base  # already this digest's folder (a child process, or configured)
        return base / f"smasense-{key}"
    in_tree = PACKAGE / "__pycache__" / f"numba-{key}"
    if _writable(in_tree):
        return in_tree
    xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(xdg) / "smasense" / f"numba-{key}"


def _prune(folder: Path, keep: int = KEEP) -> None:
    """Remove all but the ``keep`` most recently used cache folders of this naming beside
    ``folder`` (best effort; ``folder`` itself always stays)."""
    prefix = next((m for m in _MARKERS if folder.name.startswith(m)), None)
    if prefix is None:
        return
    try:
        siblings = [p for p in folder.parent.iterdir() if p != folder and p.is_dir()
                    and p.name.startswith(prefix) and len(p.name) == len(folder.name)]
        siblings.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    except OSError:
        return
    for other in siblings[keep - 1:]:
        shutil.rmtree(other, ignore_errors=True)


def configure() -> Path | None:
    """Point numba's cache at this source digest's folder; returns it (None with
    ``SMASENSE_NUMBA_CACHE=numba``: numba's own locations)."""
    if os.environ.get(OPT_OUT) == "numba":
        return None
    folder = cache_folder()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        os.utime(folder)  # last used now: what the pruning keeps
    except OSError:
        return folder  # numba then falls back to its own locations
    _prune(folder)
    os.environ[ENV] = str(folder)
    numba = sys.modules.get("numba")
    if numba is not None:  # numba imported before smasense: it read the environment then
        numba.config.CACHE_DIR = str(folder)
    return folder
