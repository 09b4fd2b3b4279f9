"""The mutation harness stays in step with the code: every planted bug of ``tools/mutation.py``
still finds the line it plants into (docs/testing.md), and every group names real files."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _harness():
    spec = importlib.util.spec_from_file_location("smasense_mutation", ROOT / "tools" /
                                                  "mutation.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_every_planted_bug_finds_its_line_once():
    harness = _harness()
    src = ROOT / "src" / "smasense"
    for bug in harness.PLANTED:
        text = (src / bug.file).read_text()
        assert text.count(bug.old) == 1, f"{bug.name}: its line is not (once) in {bug.file}"
        for test in bug.tests:
            assert (ROOT / test.split("::")[0]).is_file(), test


def test_every_group_names_real_files():
    harness = _harness()
    src = ROOT / "src" / "smasense"
    for name, group in harness.GROUPS.items():
        for f in group["files"]:
            assert (src / f).is_file(), f"{name}: {f}"
        for t in group["tests"]:
            assert (ROOT / t.split("::")[0]).is_file(), f"{name}: {t}"
    for f, dependents in harness.DEPENDENTS.items():
        assert (src / f).is_file() and all((src / d).is_file() for d in dependents)


def test_the_unreached_report_leaves_out_exactly_the_compiled_functions():
    import ast

    source = '''
from numba import njit, vectorize


@njit(cache=True)
def kernel(x):
    return x + 1


@vectorize(["float64(float64)"])
def ufunc(x):
    return 2 * x


def plain(x):
    return x - 1
'''
    ranges = _harness().compiled_ranges(ast.parse(source))
    assert ranges == [(6, 7), (11, 12)]  # from the def line (decorators run at import)
