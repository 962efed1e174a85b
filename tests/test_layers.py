"""The layers of docs/ARCHITECTURE.md hold (`lint-imports`, pyproject's contract), a forbidden
import breaks them, and the imports by name string the linter cannot see are the declared ones."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CONFIG = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
PACKAGES: list[str] = CONFIG["root_packages"]
LINT = Path(sys.executable).parent / "lint-imports"
# every import by name string in the packages: (file, what it may load)
BY_NAME = {
    "hal/registry.py": "the HAL backends of hal.registry.BACKENDS",
    "tools/cli.py": "the CLI's own command modules (tools.*_cmd)",
    "mcaplog/live.py": "the optional foxglove package",
}


def _lint(tree: Path) -> subprocess.CompletedProcess[str]:
    if not LINT.exists():
        pytest.skip("lint-imports is not installed (pip install -e '.[test]')")
    env = {"PYTHONPATH": str(tree), "PATH": str(LINT.parent), "LANG": "C.UTF-8"}
    return subprocess.run([str(LINT)], cwd=tree, env=env, capture_output=True, text=True, timeout=300)


def _copy(tmp_path: Path) -> Path:
    tree = tmp_path / "tree"
    for package in PACKAGES:
        shutil.copytree(ROOT / package, tree / package, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tree / "pyproject.toml")
    return tree


def test_the_tree_keeps_its_layers(tmp_path: Path) -> None:
    result = _lint(_copy(tmp_path))
    assert result.returncode == 0, result.stdout[-3000:]
    assert "1 kept, 0 broken" in result.stdout


@pytest.mark.parametrize(("module", "line", "why"), [
    ("mcaplog/writer.py", "import replay.llc", "mcaplog is not allowed to import replay"),
    ("hlc/node.py", "from llc import params", "hlc is not allowed to import llc"),
    ("llc/daemon.py", "from sim_backend import truth", "llc is not allowed to import sim_backend"),
    ("protocol/codec.py", "import hal.registry", "protocol is not allowed to import hal"),
])
def test_a_forbidden_import_breaks_the_layers(tmp_path: Path, module: str, line: str, why: str) -> None:
    tree = _copy(tmp_path)
    path = tree / module
    path.write_text(path.read_text() + f"\n{line}  # forbidden\n")
    result = _lint(tree)
    assert result.returncode != 0 and "0 kept, 1 broken" in result.stdout
    assert why in result.stdout, result.stdout[-3000:]


def test_imports_by_name_string_are_the_declared_ones() -> None:
    """The linter sees `import x` and `from x import y`; an `importlib.import_module` it does
    not. Each of those is declared, and the HAL registry's reach above its layer is the
    simulated plant's two backends only."""
    found = set()
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            if re.search(r"\bimport_module\(|\b__import__\(", path.read_text()):
                found.add(path.relative_to(ROOT).as_posix())
    assert found == set(BY_NAME)
    from hal.registry import BACKENDS

    above = {name: module for name, (module, _) in BACKENDS.items() if not module.startswith("hal.")}
    assert above == {"rig": "sim_backend.rig_hal", "sim": "sim_backend.sim_hal"}
