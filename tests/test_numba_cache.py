"""The compiled kernels' per-user cache (`config.numba_cache`): every cached kernel of the project
is kept there, under a key that follows what the kernel was compiled from."""

from __future__ import annotations

import importlib
import re
import shutil
from pathlib import Path

import pytest
from numba.core.registry import CPUDispatcher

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
