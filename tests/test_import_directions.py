"""The import directions of docs/design.md §2, read from the source (ast), not from what happens
to be imported at run time: imports inside functions and ``TYPE_CHECKING`` blocks count too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = (
    "game",
    "predictors",
    "physio",
    "devices",
    "server",
    "bench",
    "harness",
    "haptinet",
)

#: Which of our packages each package may import (itself always). A package missing from a set
#: is forbidden to it.
ALLOWED: dict[str, frozenset[str]] = {
    "game": frozenset(),
    "predictors": frozenset({"game"}),
    # Arrays in, arrays out (and LSL at the edge): nothing of ours below it.
    "physio": frozenset(),
    "devices": frozenset({"game", "predictors", "physio"}),
    "server": frozenset({"game", "predictors", "physio"}),
    # The bench login is written into a data directory before the server process starts.
    "harness": frozenset({"game", "predictors", "server"}),
    "bench": frozenset({"game", "predictors", "physio", "devices", "harness"}),
    "haptinet": frozenset(PACKAGES),
}


def imported_modules(path: Path, root: Path) -> list[tuple[int, str]]:
    """(line, dotted name) of every import in the file. A relative import cannot leave its
    top-level package (Python refuses one that tries), so it counts as the file's own package."""
    own = path.relative_to(root).parts[0]
    out: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            out.append((node.lineno, own if node.level else node.module or ""))
    return out


def violations(package: str, root: Path = ROOT) -> list[str]:
    bad = []
    for path in sorted((root / package).rglob("*.py")):
        for line, name in sorted(imported_modules(path, root)):
            top = name.partition(".")[0]
            if top in PACKAGES and top != package and top not in ALLOWED[package]:
                bad.append(f"{path.relative_to(root)}:{line} imports {name}")
    return bad


@pytest.mark.parametrize("package", PACKAGES)
def test_each_package_imports_only_what_the_design_allows(package: str) -> None:
    assert (ROOT / package / "__init__.py").is_file()
    assert violations(package) == []


def test_bench_and_harness_never_import_the_cli_and_harness_never_imports_bench() -> None:
    for package in ("bench", "harness"):
        assert not [v for v in violations(package) if " imports haptinet" in v]
    assert not [v for v in violations("harness") if " imports bench" in v]
    assert "haptinet" not in ALLOWED["bench"] | ALLOWED["harness"]
    assert "bench" not in ALLOWED["harness"]


def test_the_check_finds_every_form_of_import(tmp_path: Path) -> None:
    """A checker that saw nothing would pass the tests above: a planted tree shows it sees each
    form (plain, from, inside a function, several on a line) and lets the allowed ones through."""
    pkg = tmp_path / "harness" / "sub"
    pkg.mkdir(parents=True)
    (tmp_path / "harness" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("import os\nfrom .. import launch\n")  # both allowed
    (pkg / "m.py").write_text(
        "import haptinet.cli\n"
        "from bench import common\n"
        "from server import auth\n"  # allowed
        "from . import other\n"  # harness.sub.other: its own package
        "def f() -> None:\n"
        "    from haptinet.progress import ProgressLine\n"
        "import json, bench.relay\n"
    )
    assert violations("harness", tmp_path) == [
        "harness/sub/m.py:1 imports haptinet.cli",
        "harness/sub/m.py:2 imports bench",
        "harness/sub/m.py:6 imports haptinet.progress",
        "harness/sub/m.py:7 imports bench.relay",
    ]
