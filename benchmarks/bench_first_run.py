"""The first and the second `smasense demo` on a machine: compiling the kernels, then not.

Run:  python benchmarks/bench_first_run.py [--json]

Each demo runs in its own process with a numba cache folder that starts empty
(``NUMBA_CACHE_DIR``), which is what a fresh install sees: the first run compiles every
kernel it uses and writes the cache, the second loads it. Reported: the wall time of each
run and the size of the cache the first one wrote. On a fresh virtual environment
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
import time
from pathlib import Path


def timed_demo(cache: Path, out: Path) -> float:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "smasense.cli", "demo", "--out", str(out)], env=env,
                   check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="one JSON object instead of text")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "numba-cache"
        first = timed_demo(cache, Path(tmp) / "demo1")
        size = sum(f.stat().st_size for f in cache.rglob("*") if f.is_file())
        second = timed_demo(cache, Path(tmp) / "demo2")
    if args.json:
        print(json.dumps({"first_demo_s": first, "second_demo_s": second,
                          "cache_bytes": size}))
        return
    print(f"first smasense demo (compiles, empty cache): {first:.1f} s; cache written "
          f"{size / 1e6:.1f} MB")
    print(f"second smasense demo (cache loaded): {second:.1f} s")


if __name__ == "__main__":
    main()
