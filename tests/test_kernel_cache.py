"""numba's cache folder is named by a digest of the kernels' sources (D51): an edit of any
file a kernel compiles in gives a new folder, so no kernel runs stale code."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numba

from smasense import kernel_cache

PACKAGE = kernel_cache.PACKAGE


def _module_file(name: str) -> Path | None:
    rel = Path(*name.split(".")[1:])
    for candidate in (PACKAGE / rel.with_suffix(".py"), PACKAGE / rel / "__init__.py"):
        if candidate.exists():
            return candidate
    return None


def _module_level(tree: ast.Module):
    """The module's statements outside functions and classes: a kernel sees only the
    module's globals, which only these imports make."""
    todo = list(tree.body)
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            continue
        yield node
        for field in ("body", "orelse", "finalbody", "handlers"):
            todo.extend(getattr(node, field, []) or [])


def _imports(path: Path) -> set[Path]:
    """The package's modules that ``path`` imports at module level (absolute or relative)."""
    pkg = "smasense." + ".".join(path.relative_to(PACKAGE).with_suffix("").parts)
    if path.name == "__init__.py":
        pkg = pkg.rsplit(".", 1)[0] + "._"
    found: set[Path] = set()
    for node in _module_level(ast.parse(path.read_text(encoding="utf-8"))):
        names: list[str] = []
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: -node.level]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names = [mod] + [f"{mod}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for name in names:
            if name.startswith("smasense."):
                f = _module_file(name)
                if f is not None:
                    found.add(f)
    return found


def _defines_kernels(path: Path) -> bool:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef):
            for d in node.decorator_list:
                target = d.func if isinstance(d, ast.Call) else d
                name = target.attr if isinstance(target, ast.Attribute) else getattr(
                    target, "id", "")
                if name in ("njit", "jit", "vectorize", "guvectorize", "cfunc"):
                    return True
    return False


def test_the_digest_covers_every_kernel_file_and_what_it_imports():
    kernels = [p for p in PACKAGE.rglob("*.py")
               if "__pycache__" not in p.parts and _defines_kernels(p)]
    assert len(kernels) >= 5
    needed = set(kernels)
    for k in kernels:
        needed |= _imports(k)
    listed = set(kernel_cache.kernel_sources())
    missing = sorted(str(p.relative_to(PACKAGE)) for p in needed - listed)
    assert not missing, f"add to kernel_cache.KERNEL_SOURCES: {missing}"
    assert all(p.exists() for p in listed)


def _copy_sources(tmp_path: Path) -> Path:
    root = tmp_path / "smasense"
    for f in kernel_cache.kernel_sources():
        dest = root / f.relative_to(PACKAGE)
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(f, dest)
    (root / "cli.py").write_text("# not a kernel source\n")
    return root


def test_an_edit_of_any_kernel_source_names_a_new_folder(tmp_path):
    root = _copy_sources(tmp_path)
    files = [root / n for n in kernel_cache.KERNEL_SOURCES]
    key = kernel_cache.digest(files, root)
    assert key == kernel_cache.digest(files, root)
    (root / "cli.py").write_text("# edited: not compiled into any kernel\n")
    assert kernel_cache.digest(files, root) == key
    for name in ("material/kernels.py", "systems/coupled.py", "estimators/gaussian.py"):
        f = root / name
        text = f.read_text()
        f.write_text(text.replace("NS = 11", "NS = 12") if "NS = 11" in text else text + "\n")
        assert kernel_cache.digest(files, root) != key, name
        f.write_text(text)
        assert kernel_cache.digest(files, root) == key


def test_numba_caches_in_the_digests_folder():
    folder = kernel_cache.cache_folder()
    assert folder.name.endswith(kernel_cache.digest())
    assert os.environ["NUMBA_CACHE_DIR"] == str(folder)
    assert numba.config.CACHE_DIR == str(folder)
    from smasense import thermal

    thermal.h_natural(20.0, 1.0e-4, 300.0, 273.15)
    assert any(folder.rglob("thermal.h_natural-*.nbi"))


def test_a_users_cache_dir_holds_the_digests_folder_and_children_keep_it(tmp_path):
    """Under a NUMBA_CACHE_DIR the user set: <it>/smasense-<digest>, the same in a child
    process that inherits it (not nested again), and folders of other digests removed."""
    olds = []
    for k, stamp in enumerate((1000, 2000, 3000)):  # three other digests, the oldest first
        old = tmp_path / f"smasense-{k:016x}"
        old.mkdir()
        os.utime(old, (stamp, stamp))
        olds.append(old)
    other = tmp_path / "smasense-notes"
    other.mkdir()
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    code = ("import os, subprocess, sys, smasense; print(os.environ['NUMBA_CACHE_DIR']); "
            "sys.stdout.flush(); subprocess.run([sys.executable, '-c', 'import os, smasense; "
            "print(os.environ[\"NUMBA_CACHE_DIR\"])'], check=True)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    want = str(tmp_path / f"smasense-{kernel_cache.digest()}")
    assert out == [want, want]
    # this digest's and the two most recently used others stay
    assert [p.exists() for p in olds] == [False, True, True] and other.exists()


def test_the_mutation_harness_keeps_numbas_own_locations():
    env = dict(os.environ, SMASENSE_NUMBA_CACHE="numba")
    env.pop("NUMBA_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", "import os, smasense; "
                          "print(os.environ.get('NUMBA_CACHE_DIR', '-'))"], env=env,
                         capture_output=True, text=True, check=True).stdout.strip()
    assert out == "-"


def test_a_read_only_package_caches_in_the_users_cache_folder(tmp_path, monkeypatch):
    """Where the package's folder cannot be written (a system-wide install), the folder is
    $XDG_CACHE_HOME/smasense/numba-<digest>."""
    package = tmp_path / "site-packages" / "smasense"
    package.mkdir(parents=True)
    monkeypatch.setattr(kernel_cache, "PACKAGE", package)
    monkeypatch.setattr(kernel_cache, "_writable", lambda folder: False)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert kernel_cache.cache_folder("0123456789abcdef") == (
        tmp_path / "xdg" / "smasense" / "numba-0123456789abcdef")
    monkeypatch.setattr(kernel_cache, "_writable", lambda folder: True)
    assert kernel_cache.cache_folder("0123456789abcdef") == (
        package / "__pycache__" / "numba-0123456789abcdef")
