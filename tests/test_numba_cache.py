"""The compiled kernels' per-user cache (`config.numba_cache`): every cached kernel of the project
is kept there, under a key that follows what the kernel was compiled from."""

from __future__ import annotations

import ast
import importlib
import re
import shutil
from pathlib import Path

import pytest
from numba.core.registry import CPUDispatcher

from config import numba_cache
from config.numba_cache import PACKAGES, PROJECT_ROOT, ProjectKernelLocator, cache_root, source_stamp


def _kernel_modules() -> list[str]:
    """Every project module that defines a cached kernel (an `@njit(cache=True ...)` line)."""
    names = []
    for path in sorted(PROJECT_ROOT.glob("*/**/*.py")):
        top = path.relative_to(PROJECT_ROOT).parts[0]
        if top in ("tests", "build") or not (PROJECT_ROOT / top / "__init__.py").is_file():
            continue
        if re.search(r"^@njit\(.*cache=True", path.read_text(), re.MULTILINE):
            names.append(".".join(path.relative_to(PROJECT_ROOT).with_suffix("").parts))
    return names


def test_every_cached_kernel_of_the_project_is_kept_in_the_per_user_cache() -> None:
    modules = _kernel_modules()
    assert len(modules) >= 6  # the IK, the posture control's two, the chain, the linkage, the air ...
    for name in modules:  # each installs the locator itself: it may be the first one imported
        text = (PROJECT_ROOT / Path(*name.split("."))).with_suffix(".py").read_text()
        first = re.search(r"^@njit\(", text, re.MULTILINE)
        assert first is not None and "\nnumba_cache.install()" in text[:first.start()], name
    kernels = 0
    for name in modules:
        module = importlib.import_module(name)
        for value in vars(module).values():
            if isinstance(value, CPUDispatcher) and value.__module__ == name and value._cache is not None:
                locator = value._cache._impl._locator
                assert isinstance(locator, ProjectKernelLocator), (name, value.__name__, locator)
                assert Path(locator.get_cache_path()).is_relative_to(cache_root())
                kernels += 1
    assert kernels >= 20


def _imports_by_ast(path: Path) -> set[Path]:
    """What `_imports` finds, from the parsed module: the reference its text scan is held to."""
    found: set[Path] = set()
    for node in ast.walk(ast.parse(path.read_bytes(), str(path))):
        if isinstance(node, ast.Import):
            modules = [numba_cache._module_file(alias.name, PROJECT_ROOT) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            modules = [numba_cache._module_file(f"{node.module}.{alias.name}", PROJECT_ROOT)
                       or numba_cache._module_file(node.module, PROJECT_ROOT) for alias in node.names]
        else:
            continue
        found.update(m for m in modules if m is not None)
    return found


def test_the_text_scan_of_imports_finds_what_the_parsed_module_imports_in_every_project_file() -> None:
    """The key's dependencies come from a scan of the text (start-up cost); on every module of
    the project it finds every import the AST has, and extra ones only from docstring lines
    that read like imports (which can only make a needless recompile)."""
    files = [p for p in sorted(PROJECT_ROOT.glob("*/**/*.py"))
             if p.relative_to(PROJECT_ROOT).parts[0] in PACKAGES]
    assert len(files) > 100
    extra = {}
    for path in files:
        scanned, parsed = numba_cache._imports(path, PROJECT_ROOT, PACKAGES), _imports_by_ast(path)
        assert parsed <= scanned, (path, parsed - scanned)
        if scanned != parsed:
            extra[path] = scanned - parsed
    assert len(extra) <= len(files) // 20, extra  # the rare docstring line, not a misreading


def test_the_text_scan_reads_every_form_of_an_import(tmp_path: Path) -> None:
    root = tmp_path
    for mod in ("a/__init__.py", "a/b.py", "a/c.py", "a/d.py", "a/e.py", "a/f.py", "a/g.py", "a/h.py"):
        (root / mod).parent.mkdir(exist_ok=True)
        (root / mod).write_text("")
    source = root / "a" / "src.py"
    source.write_text(
        "import a.b as bee, a.c  # two\n"
        "def f():\n"
        "    from a import (d,  # a comment\n"
        "                   e as ee)\n"
        "from a.f import \\\n    thing\n"
        "from a import g\n"
        "from . import h\n"  # relative: not the project's style, not followed
    )
    names = {p.name for p in numba_cache._imports(source, root, frozenset({"a"}))}
    assert names == {"b.py", "c.py", "d.py", "e.py", "f.py", "g.py"}


KERNELS = "import numpy\nfrom beta.consts import X\nfrom beta import helper\n"


def _tree(root: Path, callee: str = "X = 1.0\n") -> None:
    for pkg in ("alpha", "beta"):
        (root / pkg).mkdir(parents=True)
        (root / pkg / "__init__.py").write_text("")
    (root / "alpha" / "kernels.py").write_text(KERNELS)
    (root / "beta" / "consts.py").write_text(callee)
    (root / "beta" / "helper.py").write_text("from beta.deep import Y\n")
    (root / "beta" / "deep.py").write_text("Y = 2\n")
    (root / "beta" / "unrelated.py").write_text("Z = 3\n")


def test_the_key_follows_the_kernels_imports_transitively_and_not_the_checkouts_path(tmp_path: Path) -> None:
    one, two = tmp_path / "one", tmp_path / "two"
    _tree(one)
    _tree(two)

    def stamp(root: Path) -> bytes:
        source_stamp.cache_clear()  # read once a process: here the files change between reads
        return source_stamp(str(root / "alpha" / "kernels.py"), root, frozenset({"alpha", "beta"}))

    first = stamp(one)
    assert stamp(two) == first  # the same sources elsewhere: the same key
    (two / "beta" / "unrelated.py").write_text("Z = 4\n")
    assert stamp(two) == first  # a module the kernel does not import: no recompile
    (two / "beta" / "deep.py").write_text("Y = 3\n")  # two imports deep
    assert stamp(two) != first
    shutil.rmtree(two)
    _tree(two, callee="X = 2.0\n")  # a constant the kernel compiles in
    assert stamp(two) != first
    (one / "alpha" / "kernels.py").write_text(KERNELS + "\n")
    assert stamp(one) != first  # the kernel's own file


def test_the_cache_is_where_the_user_says(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("ROBOT3_KERNEL_CACHE", str(tmp_path / "k"))
    assert cache_root() == tmp_path / "k"
    monkeypatch.delenv("ROBOT3_KERNEL_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_root() == tmp_path / "xdg" / "robot3" / "kernels"


def test_the_project_packages_are_the_ones_pyproject_ships() -> None:
    import tomllib

    shipped = tomllib.loads((PROJECT_ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    assert {name.split(".")[0] for name in shipped} == PACKAGES


def test_two_versions_of_the_sources_keep_their_kernels_side_by_side(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A branch switched and switched back loads what it compiled before: each version of a
    module's sources has its own directory, and only the oldest beyond KEEP_VERSIONS go."""
    import os

    monkeypatch.setenv("ROBOT3_KERNEL_CACHE", str(tmp_path / "cache"))
    module = PROJECT_ROOT / "hlc" / "scale_kernels.py"

    def locator_for(stamp: bytes) -> ProjectKernelLocator:
        monkeypatch.setattr(numba_cache, "source_stamp", lambda path: stamp)
        found = ProjectKernelLocator.from_function(lambda: None, str(module))
        assert found is not None
        return found

    one, two = locator_for(b"\x01" * 32), locator_for(b"\x02" * 32)
    assert one.get_cache_path() != two.get_cache_path()
    assert Path(one.get_cache_path()).parent == Path(two.get_cache_path()).parent
    assert Path(one.get_cache_path()).is_dir() and Path(two.get_cache_path()).is_dir()
    (Path(one.get_cache_path()) / "kernel.nbi").write_bytes(b"one's")
    os.utime(one.get_cache_path(), (1.0, 1.0))  # the oldest written
    for n in range(3, 3 + numba_cache.KEEP_VERSIONS - 1):  # as many newer versions as are kept
        locator_for(bytes([n]) * 32)
    kept = sorted(p.name for p in Path(two.get_cache_path()).parent.iterdir())
    assert len(kept) == numba_cache.KEEP_VERSIONS and Path(one.get_cache_path()).name not in kept
    again = locator_for(b"\x01" * 32)  # back to the first sources: its directory again
    assert again.get_cache_path() == one.get_cache_path() and Path(again.get_cache_path()).is_dir()


def test_pruning_keeps_the_newest_and_ignores_what_another_process_removed(tmp_path: Path) -> None:
    import os

    from config.numba_cache import prune_versions

    for i in range(6):
        (tmp_path / f"v{i}").mkdir()
        os.utime(tmp_path / f"v{i}", (float(i), float(i)))
    removed = prune_versions(tmp_path, 4)
    assert sorted(p.name for p in removed) == ["v0", "v1"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v2", "v3", "v4", "v5"]
    assert prune_versions(tmp_path / "gone", 4) == []
