"""The packages' dependency directions, checked over the source (imports and import strings).

``config`` imports nothing else from herdsman; ``controller`` only ``config``; ``drivers``
never ``sim_backend``; ``sim_backend`` may use ``drivers`` (the emulated devices reuse the
wire codecs); only ``service`` imports every other package. Strings that name a module
(``"herdsman.drivers.x:Class"``, as passed to ``importlib``) count as imports.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("config", "controller", "drivers", "sim_backend", "service")
ALLOWED: dict[str, set[str]] = {
    "config": {"config"},
    "controller": {"config", "controller"},
    "drivers": {"config", "controller", "drivers"},
    "sim_backend": {"config", "controller", "drivers", "sim_backend"},
    "service": set(PACKAGES),
}
_MODULE_STRING = re.compile(r"^herdsman\.(\w+)(\.\w+)*(:\w+)?$")


def _references(path: Path) -> list[tuple[int, str]]:
    """(line, name) of every module the file imports or names in an import string."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}:{node.lineno}: use absolute imports"
            found.append((node.lineno, node.module or ""))
        elif (
            isinstance(node, ast.Constant)
            and isinstance(node.value, str)
            and _MODULE_STRING.match(node.value)
        ):
            found.append((node.lineno, node.value.partition(":")[0]))
    return found


def _sources(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("package", PACKAGES)
def test_each_package_imports_only_what_its_direction_allows(package: str) -> None:
    wrong = []
    for path in _sources(package):
        for line, name in _references(path):
            top, _, rest = name.partition(".")
            where = f"{path.relative_to(ROOT)}:{line}"
            if top in PACKAGES:
                wrong.append(f"{where}: '{name}' (import herdsman.{name})")
            elif top == "herdsman" and rest:
                target = rest.partition(".")[0]
                if target in PACKAGES and target not in ALLOWED[package]:
                    wrong.append(f"{where}: {package} must not use herdsman.{target}")
    assert not wrong, "\n".join(wrong)


def test_the_rule_finds_imports_and_import_strings(tmp_path: Path) -> None:
    source = tmp_path / "sample.py"
    source.write_text(
        "import herdsman.drivers.bus\n"
        "from herdsman.sim_backend import reduced_order\n"
        "TARGET = 'herdsman.service.cli:main'\n"
        "TEXT = 'not herdsman.drivers at all'\n",
        encoding="utf-8",
    )
    assert [name for _, name in _references(source)] == [
        "herdsman.drivers.bus",
        "herdsman.sim_backend",
        "herdsman.service.cli",
    ]
