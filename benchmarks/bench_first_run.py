"""The first and the second `smasense demo` on a machine: compiling the kernels, then not.

Run:  python benchmarks/bench_first_run.py [--pipe] [--json]

Each demo runs in its own process with a numba cache folder that starts empty
(``NUMBA_CACHE_DIR``), which is what a fresh install sees: the first run compiles the
kernels and writes the cache, the second loads it. By default the demo's stderr is a
terminal (a pseudo-terminal), as for a user who types the command: the first run then
compiles every group of kernels under its progress bar (D31), the ones later commands need
too. ``--pipe`` also times a first run whose stderr is a pipe, which compiles only what the
demo itself runs. Reported: the wall time of each run and the size of the cache the first
one wrote. On a fresh virtual environment
(``python3.11 -m venv fresh && fresh/bin/pip install . && fresh/bin/smasense demo``) the
figures are the same plus Python's own first imports.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path


def _drain(fd: int) -> None:
    """Read a pseudo-terminal until its writer closes, so the progress bar never blocks."""
    while True:
        try:
            if not os.read(fd, 4096):
                return
        except OSError:
            return


def timed_demo(cache: Path, out: Path, terminal: bool = True) -> float:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    cmd = [sys.executable, "-m", "smasense.cli", "demo", "--out", str(out)]
    t0 = time.perf_counter()
    if not terminal:
        subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
        return time.perf_counter() - t0
    master, slave = os.openpty()
    reader = threading.Thread(target=_drain, args=(master,), daemon=True)
    reader.start()
    try:
        subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=slave)
    finally:
        os.close(slave)
        reader.join(timeout=5)
        os.close(master)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pipe", action="store_true",
                    help="also time a first run with stderr a pipe (no progress bar)")
    ap.add_argument("--json", action="store_true", help="one JSON object instead of text")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "numba-cache"
        first = timed_demo(cache, Path(tmp) / "demo1")
        size = sum(f.stat().st_size for f in cache.rglob("*") if f.is_file())
        second = timed_demo(cache, Path(tmp) / "demo2")
        piped = None
        if args.pipe:
            piped = timed_demo(Path(tmp) / "numba-cache-pipe", Path(tmp) / "demo3",
                               terminal=False)
    if args.json:
        print(json.dumps({"first_demo_s": first, "second_demo_s": second,
                          "first_demo_pipe_s": piped, "cache_bytes": size}))
        return
    print(f"first smasense demo at a terminal (compiles every group, empty cache): "
          f"{first:.1f} s; cache written {size / 1e6:.1f} MB")
    print(f"second smasense demo (cache loaded): {second:.1f} s")
    if piped is not None:
        print(f"first smasense demo into a pipe (compiles what the demo runs): {piped:.1f} s")


if __name__ == "__main__":
    main()
