"""The wheel: one import package, ``herdsman``, with every module, data file and py.typed."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = ("config", "controller", "drivers", "sim_backend", "service")
_SKIP = shutil.ignore_patterns(
    ".venv", ".git", "__pycache__", "*.egg-info", "build", "runs", ".*_cache", ".hypothesis"
)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A wheel built from a copy of the source tree (nothing is written into the tree)."""
    where = tmp_path_factory.mktemp("wheel")
    source = where / "source"
    shutil.copytree(ROOT, source, ignore=_SKIP)
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "--quiet",
            "--wheel-dir",
            str(where),
            str(source),
        ],
        check=True,
        capture_output=True,
        timeout=300,
    )
    (built,) = where.glob("herdsman-*.whl")
    return built


def test_the_wheel_installs_only_the_herdsman_package(wheel: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    tops = {name.split("/")[0] for name in names}
    assert {top for top in tops if not top.endswith(".dist-info")} == {"herdsman"}


def test_the_wheel_holds_every_module_data_file_and_type_marker(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder in FOLDERS:
        for path in (ROOT / folder).rglob("*"):
            if path.suffix in {".py", ".toml", ".eds"} and "__pycache__" not in path.parts:
                relative = path.relative_to(ROOT).as_posix()
                assert f"herdsman/{relative}" in names, f"{relative} is not in the wheel"
        assert f"herdsman/{folder}/py.typed" in names
    assert "herdsman/py.typed" in names
    entry_points = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert "[herdsman.backends]" in text
    assert "herdsman = herdsman.service.cli:main" in text


def test_installed_only_herdsman_is_importable_and_data_is_found(
    wheel: Path, tmp_path: Path
) -> None:
    target = tmp_path / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "--no-index",
            "--quiet",
            "--target",
            str(target),
            str(wheel),
        ],
        check=True,
        capture_output=True,
        timeout=300,
    )
    probe = (
        "import importlib, sys\n"
        f"sys.path.insert(0, {str(target)!r})\n"
        "for name in ('config', 'controller', 'drivers', 'sim_backend', 'service'):\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except ImportError:\n"
        "        continue\n"
        "    raise SystemExit(f'{name} is importable at top level')\n"
        "import herdsman.config as config\n"
        f"assert config.__file__.startswith({str(target)!r}), config.__file__\n"
        "teams = config.shipped_teams()\n"
        "assert 'default' in teams and teams['default'].is_file(), teams\n"
        "print('ok')\n"
    )
    # run from an empty folder, so the source tree is not on the path
    empty = tmp_path / "elsewhere"
    empty.mkdir()
    done = subprocess.run(
        [sys.executable, "-c", probe], cwd=empty, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.strip() == "ok"
