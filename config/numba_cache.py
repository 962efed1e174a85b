"""Where the compiled kernels' machine code is kept: one cache per user, keyed by the sources.

numba compiles an `@njit(cache=True)` kernel the first time a process calls it and keeps the
machine code for later processes. Its default place is the `__pycache__` beside the module, so
every fresh checkout or install compiles everything again — about 30 s of both CPUs here for
the IK, the plant and the posture control, before a run or a test session can start. Its key is
the SHA-256 of the kernel's own file, which misses a change in what the kernel compiled in from
another file (a callee in another module, a constant imported from one): numba freezes both
into the machine code.

`install()` (every module that defines cached kernels calls it first) puts this project's
kernels in a per-user cache, `$ROBOT3_KERNEL_CACHE` or `$XDG_CACHE_HOME/robot3/kernels` (else
`~/.cache/robot3/kernels`), under each module's path inside the project, and keys each on the
contents of its file and of every project module it imports, transitively, in a directory of
that key's own (the newest few versions of a module are kept side by side). So any checkout or
install of the same sources on this machine loads what another compiled, a change in any file
a kernel depends on recompiles it, and switching back to sources compiled before does not.
numba's own rules stay in force: `NUMBA_CACHE_DIR`, if set, wins; an unwritable cache falls
back to `__pycache__`; machine code is kept per CPU model and numba version.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
from functools import cache
from pathlib import Path
from typing import Any, cast

from numba.core import caching

PROJECT_ROOT = Path(__file__).resolve().parent.parent
# robot3's top-level packages (pyproject's [tool.setuptools] packages): installed, the root is
# site-packages, where numpy and the rest sit beside them and are not the project's
PACKAGES = frozenset({"config", "deploy", "hal", "hlc", "kinematics", "llc", "mcaplog", "protocol",
                      "replay", "sim_backend", "timeline", "tools"})


def cache_root() -> Path:
    given = os.environ.get("ROBOT3_KERNEL_CACHE")
    if given:
        return Path(given)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "robot3" / "kernels"


def _module_file(name: str, root: Path, packages: frozenset[str] = PACKAGES) -> Path | None:
    """The file of module `name` if it is in one of the project's `packages` under `root`."""
    parts = name.split(".")
    if parts[0] not in packages or not (root / parts[0] / "__init__.py").is_file():
        return None
    path = root.joinpath(*parts)
    for candidate in (path.with_suffix(".py"), path / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


# An import statement at any indentation: `import a.b as c, d` or `from a.b import (c, d)`,
# a parenthesised list over several lines or a backslash continuation included. A scan of the
# text, not an AST: parsing every file a kernel depends on cost 4 ms a file, 0.4 s of every
# process's start-up here. A docstring line that reads like an import can only add a file to
# the key (a needless recompile, never a stale kernel); `tests/test_numba_cache.py` holds the
# scan to the AST on every module of the project.
_IMPORT = re.compile(r"^[ \t]*import[ \t]+((?:[^\n#\\]|\\\n)+)", re.MULTILINE)
_FROM_IMPORT = re.compile(
    r"^[ \t]*from[ \t]+([\w.]+)[ \t]+import[ \t]*(\([^)]*\)|(?:[^\n#\\]|\\\n)+)", re.MULTILINE)


def _names(listed: str) -> list[str]:
    """The imported names of `a as b, c` (parentheses, continuations and comments gone)."""
    listed = re.sub(r"#[^\n]*", "", listed).replace("\\\n", " ").strip("() \t\n")
    return [item.split()[0] for item in listed.split(",") if item.split()]


def _imports(path: Path, root: Path, packages: frozenset[str]) -> set[Path]:
    """The project modules whose names `path` binds: `import a.b` gives a.b, `from a.b import
    c` gives the module a.b.c if there is one, else a.b (where c is defined). What a kernel
    compiles in comes from these; a package's __init__ counts only when a name comes from it."""
    text = path.read_bytes().decode("utf-8")
    found: set[Path] = set()
    for m in _IMPORT.finditer(text):
        found.update(f for name in _names(m.group(1)) if (f := _module_file(name, root, packages)))
    for m in _FROM_IMPORT.finditer(text):
        module = m.group(1)
        if module.startswith("."):
            continue
        for name in _names(m.group(2)):
            f = _module_file(f"{module}.{name}", root, packages) or _module_file(module, root, packages)
            if f is not None:
                found.add(f)
    return found


@cache
def source_stamp(path: str, root: Path = PROJECT_ROOT, packages: frozenset[str] = PACKAGES) -> bytes:
    """SHA-256 over the file and every module of the project (`root`) it imports, transitively
    (by path inside the project, so two checkouts of the same sources agree). Once a process."""
    start = Path(path).resolve()
    seen, todo = {start}, [start]
    while todo:
        for dep in _imports(todo.pop(), root, packages):
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    digest = hashlib.sha256()
    for dep in sorted(seen, key=lambda p: p.relative_to(root).as_posix()):
        digest.update(dep.relative_to(root).as_posix().encode() + b"\0")
        digest.update(hashlib.sha256(dep.read_bytes()).digest())
    return digest.digest()


KEEP_VERSIONS = 4  # of a module's kernels: the newest, the older ones pruned when one more is made


class ProjectKernelLocator(caching._SourceFileBackedLocatorMixin, caching._CacheLocator):
    """A project module's kernels in the per-user cache (`cache_root`), keyed by `source_stamp`.

    Each version of the sources gets its own directory (the module's, then the stamp's first
    16 hex digits): two checkouts of different sources on one machine (a branch switched, a
    worktree beside main) each load their own machine code instead of overwriting the other's,
    which made every process compile again (seen: daemons compiling 20 s after their start
    while four trees shared the machine). The newest `KEEP_VERSIONS` of a module are kept."""

    def __init__(self, py_func: Any, py_file: str) -> None:
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        path = Path(py_file).resolve().relative_to(PROJECT_ROOT)
        self._module_dir = cache_root() / "_".join(path.parent.parts) / path.stem
        self._cache_path = str(self._module_dir / source_stamp(py_file).hex()[:16])

    def get_cache_path(self) -> str:
        return self._cache_path

    def ensure_cache_path(self) -> None:
        """numba's (make the directory, check it is writable), and a new version prunes the
        module's oldest beyond `KEEP_VERSIONS`. numba calls it before every save, so a process
        whose version was pruned meanwhile makes its directory again."""
        new = not os.path.isdir(self._cache_path)
        super().ensure_cache_path()  # type: ignore[no-untyped-call]
        if new:
            prune_versions(self._module_dir, KEEP_VERSIONS)

    def get_source_stamp(self) -> bytes:
        return source_stamp(self._py_file)

    @classmethod
    def from_function(cls, py_func: Any, py_file: str) -> ProjectKernelLocator | None:
        try:
            Path(py_file).resolve().relative_to(PROJECT_ROOT)
        except ValueError:  # not this project's: numba's own locators
            return None
        found = super().from_function(py_func, py_file)  # type: ignore[no-untyped-call]
        return cast("ProjectKernelLocator | None", found)


def prune_versions(module_dir: Path, keep: int) -> list[Path]:
    """Remove all but the `keep` most recently written version directories of `module_dir`;
    returns what it removed. Another process may be pruning too: what is gone is gone."""
    try:
        versions = [p for p in module_dir.iterdir() if p.is_dir()]
    except OSError:
        return []
    old = sorted(versions, key=_written, reverse=True)[keep:]
    for path in old:
        shutil.rmtree(path, ignore_errors=True)
    return old


def _written(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError:  # pruned by another process meanwhile: the oldest
        return 0.0


def install() -> None:
    """Put the project's cached kernels where the module docstring says, from the next
    `@njit(cache=True)` on. Idempotent; call it before the decorators run."""
    classes = caching.CacheImpl._locator_classes
    if ProjectKernelLocator in classes:
        return
    # after numba's NUMBA_CACHE_DIR locator (a user's explicit choice), before the in-tree one
    classes.insert(1 if classes and classes[0] is caching.UserProvidedCacheLocator else 0,
                   ProjectKernelLocator)
