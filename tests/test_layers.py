"""The layering the README states: each package imports only from the packages above it."""

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "mirrorfdi"
ORDER = [
    "_core",
    "systems",
    "simulation",
    "geometry",
    "adaptation",
    "observers",
    "learning",
    "decisions",
    "metrics",
    "plots",
    "campaign",
    "diagnosis",
    "casestudies",
    "cli",
]


def _imported_packages(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level >= 2 and node.module:  # from ..pkg import x
                found.add(node.module.split(".")[0])
            elif node.level == 0 and node.module and node.module.startswith("mirrorfdi."):
                found.add(node.module.split(".")[1])
    return found


@pytest.mark.parametrize("package", ORDER)
def test_packages_import_only_from_layers_above(package):
    allowed = set(ORDER[: ORDER.index(package)])
    for path in (SRC / package).rglob("*.py"):
        bad = _imported_packages(path) - allowed - {package}
        assert not bad, f"{path.relative_to(SRC)} imports {sorted(bad)}"


def test_no_generic_layer_knows_the_case_study():
    for package in ORDER[: ORDER.index("casestudies")]:
        for path in (SRC / package).rglob("*.py"):
            assert "casestudies" not in path.read_text(), path
