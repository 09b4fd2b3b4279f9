"""Instructions per sample of a filter at small N, counted by valgrind: the cost of a sample
in a unit that does not depend on how fast the machine runs that hour.

Run:  python benchmarks/bench_instructions.py [--estimator pf-h] [--particles 20]
      [--samples 800] [--against REV]

The filter (one thread) runs PC-L-III-high's first 1200 samples once, then 400 samples of a
second pass, and then ``--samples`` samples more under ``valgrind --tool=callgrind``, which
counts instructions only while those run (``callgrind_control -i on/off``; the imports, the
kernels' loading and the first samples are not counted). The same inputs give the same
count, whatever else the machine does; the time a sample takes follows it roughly (the
interpreter's instructions are cheaper than the model's), so a change that cuts the count
cuts the time, and ``bench_particle.py --against`` measures by how much.

``--against REV``: the same count for the package of git revision REV (``git archive``),
with its own numba cache, compiled outside valgrind first. Each count takes about three
minutes (valgrind runs Python some 50 times slower).
"""

from __future__ import annotations

import argparse
import io
import os
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WARM_SAMPLES = 400
FILTERS = ("pf-h", "pf", "pf-h-wire", "ekf", "ekf-h", "ukf", "ukf-h")  # (built from the run)


def child(estimator: str, particles: int, samples: int, count: bool) -> None:
    """The workload (in the process valgrind runs): warm up, then the counted samples."""
    from smasense.estimators import FilterModel, make_estimator
    from smasense.experiments import RunData, case_scenario, run_scenario

    full = run_scenario(case_scenario("PC-L-III-high"))
    run = RunData(full.frame.iloc[:WARM_SAMPLES + samples].reset_index(drop=True), full.meta)
    est = make_estimator(estimator, FilterModel.from_rig(run.rig), seed=1, threads=1,
                         **({"particles": particles} if estimator.startswith("pf") else {}))
    for _ in est.filter(run):  # (compiles or loads every kernel the filter calls)
        pass
    steps = est.filter(run)
    for _ in range(WARM_SAMPLES):
        next(steps)
    with counting(count):
        for _ in range(samples):
            next(steps)


@contextmanager
def counting(count: bool = True, dump: str | None = None):
    """valgrind counts the instructions of the block alone (``callgrind_control -i on``,
    then ``off``); ``dump``: then writes the count so far as a part of that name and
    starts again from zero (the parts of one run, :func:`collected_parts`)."""
    pid = str(os.getpid())
    if count:
        subprocess.run(["callgrind_control", "-i", "on", pid], capture_output=True, check=True)
    try:
        yield
    finally:
        if count:
            subprocess.run(["callgrind_control", "-i", "off", pid], capture_output=True,
                           check=True)
            if dump:
                subprocess.run(["callgrind_control", f"--dump={dump}", pid],
                               capture_output=True, check=True)


def collected_parts(cmd: list[str], env: dict, who: str) -> dict[str, int]:
    """Run ``cmd`` under valgrind's callgrind, counting only inside its :func:`counting`
    blocks: {part: instructions} of the parts it dumped, and under "" all it counted.
    ``who``: the benchmark that asks, for the one-line error."""
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "callgrind.out")
        proc = subprocess.run(["valgrind", "--tool=callgrind", "--instr-atstart=no",
                               f"--callgrind-out-file={out}", *cmd], env=env,
                              capture_output=True, text=True)
        if proc.returncode != 0:
            sys.exit(f"{who}: valgrind failed: {proc.stderr[-500:]}")
        parts = {}
        for f in Path(tmp).glob("callgrind.out.*"):  # a part per dump: "Trigger: dump NAME"
            text = f.read_text(errors="replace")
            label = re.search(r"^desc: Trigger: dump (.*)$", text, re.M)
            total = re.search(r"^totals: (\d+)", text, re.M)
            if label and total:
                parts[label.group(1).strip()] = int(total.group(1))
        match = re.search(r"Collected\s*:\s*(\d+)", proc.stderr)
        if match:
            parts[""] = int(match.group(1))
    return parts


def counted(args, pythonpath: str | None = None) -> float:
    """Instructions per sample of the workload, in a valgrind process: of this tree's
    package (its own numba cache), or of the one in ``pythonpath`` (a cache apart)."""
    # (a fixed hash seed: the dictionaries' probing, and so the count, the same every run)
    env = dict(os.environ, NUMBA_NUM_THREADS="1", PYTHONHASHSEED="0")
    if pythonpath:
        env.update(PYTHONPATH=pythonpath, NUMBA_CACHE_DIR=tempfile.mkdtemp(
            prefix="smasense-count-"))
    workload = [sys.executable, __file__, "--child", "--estimator", args.estimator,
                "--particles", str(args.particles), "--samples", str(args.samples)]
    # the kernels compiled (or loaded) outside valgrind, where compiling takes seconds
    subprocess.run(workload + ["--no-count"], env=env, check=True)
    return collected_parts(workload, env, "bench_instructions")[""] / args.samples


def package_source(rev: str) -> str:
    """A folder holding git revision ``rev``'s ``smasense`` package, for PYTHONPATH."""
    folder = tempfile.mkdtemp(prefix=f"smasense-{rev}-")
    blob = subprocess.run(["git", "archive", rev, "src/smasense"], cwd=ROOT,
                          capture_output=True, check=False)
    if blob.returncode != 0:
        sys.exit(f"bench_instructions: --against {rev}: git has no src/smasense there")
    with tarfile.open(fileobj=io.BytesIO(blob.stdout)) as tar:
        tar.extractall(folder, filter="data")
    return os.path.join(folder, "src")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estimator", default="pf-h", choices=FILTERS)
    ap.add_argument("--particles", type=int, default=20)
    ap.add_argument("--samples", type=int, default=800)
    ap.add_argument("--against", metavar="REV")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--no-count", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if not 1 <= args.samples <= 3200 or args.particles < 2:
        ap.error("--samples must be 1 to 3200 and --particles >= 2")
    if args.child:
        child(args.estimator, args.particles, args.samples, not args.no_count)
        return
    for tool in ("valgrind", "callgrind_control"):
        if shutil.which(tool) is None:
            ap.error(f"{tool} is not installed (Debian: apt install valgrind)")
    if args.against and subprocess.run(
            ["git", "rev-parse", "--verify", "--quiet", f"{args.against}^{{commit}}"], cwd=ROOT,
            capture_output=True).returncode != 0:
        ap.error(f"--against {args.against}: not a commit of this repository")
    here = counted(args)
    what = f"{args.estimator}" + (f", N = {args.particles}" if args.estimator.startswith("pf")
                                  else "")
    print(f"{what}, one thread, PC-L-III-high: {here / 1e3:.1f} k instructions per sample "
          f"(over {args.samples} samples)")
    if args.against:
        there = counted(args, package_source(args.against))
        print(f"  {args.against}: {there / 1e3:.1f} k per sample; this tree / {args.against} "
              f"= {here / there:.3f}")


if __name__ == "__main__":
    main()
