"""The linters are part of the test suite, so CI fails on a ruff or mypy finding."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _run(*command: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", *command],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )


def test_ruff_finds_nothing() -> None:
    done = _run("ruff", "check", ".")
    assert done.returncode == 0, done.stdout + done.stderr


# The folders that make up the herdsman package (pyproject's package-dir).
PACKAGE_FOLDERS = ("config", "controller", "drivers", "sim_backend", "service")


def package_tree(where: Path) -> Path:
    """A ``herdsman`` folder of links to the source folders, as the wheel lays them out.

    mypy resolves modules by folder names and cannot follow the editable install's import
    hook, so it checks this tree (the sources themselves, through links).
    """
    tree = where / "herdsman"
    tree.mkdir()
    for name in ("__init__.py", "__main__.py", "py.typed"):
        (tree / name).symlink_to(ROOT / "herdsman" / name)
    for folder in PACKAGE_FOLDERS:
        (tree / folder).symlink_to(ROOT / folder, target_is_directory=True)
    return tree


@pytest.mark.timeout(600)
def test_mypy_strict_on_the_packages_finds_nothing(tmp_path: Path) -> None:
    package_tree(tmp_path)
    done = subprocess.run(
        [sys.executable, "-m", "mypy", "--cache-dir", str(ROOT / ".mypy_cache")],
        cwd=ROOT,
        env={**os.environ, "MYPYPATH": str(tmp_path)},
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, done.stdout + done.stderr
