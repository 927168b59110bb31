"""The tree's rules, read from the source with ast: imports go one way (toolkit <- retrieval <-
diagnosis), no module grows past 400 non-blank lines, and no test module imports another
(shared helpers live in tests/fixtures/, tests/synthetic.py, tests/diagnosis/fakes.py or a
conftest.py)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("toolkit", "retrieval", "diagnosis")
MAX_LINES = 400

#: KNOWN EXCEPTIONS, being split now (issue 16): remove each entry when its module is under
#: MAX_LINES; the list must end empty. A module not listed here may not grow past it.
OVER_LIMIT: set[str] = set()

#: package -> the packages it must never import.
NEVER: dict[str, tuple[str, ...]] = {
    "toolkit": ("retrieval", "diagnosis"),
    "retrieval": ("diagnosis",),
    "diagnosis": (),
}


def sources(*folders: str) -> list[Path]:
    return sorted(p for f in folders for p in (ROOT / f).rglob("*.py"))


def imported(path: Path) -> list[str]:
    """Every absolute module path ``path`` imports, at any depth (function bodies too)."""
    names = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
            names += [f"{node.module}.{alias.name}" for alias in node.names]
    return names


def non_blank_lines(path: Path) -> int:
    return sum(1 for line in path.read_text().splitlines() if line.strip())


@pytest.mark.parametrize("package", PACKAGES)
def test_imports_go_one_way(package: str) -> None:
    wrong = [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in sources(package)
        for name in imported(path)
        if name.split(".")[0] in NEVER[package]
    ]
    assert wrong == []


def test_no_module_over_the_limit() -> None:
    sizes = {str(p.relative_to(ROOT)): non_blank_lines(p) for p in sources(*PACKAGES)}
    over = {path: n for path, n in sizes.items() if n > MAX_LINES and path not in OVER_LIMIT}
    assert over == {}, f"modules over {MAX_LINES} non-blank lines (split them by concept)"
    for path in OVER_LIMIT:  # an entry whose module is gone is stale
        assert path in sizes, f"{path}: listed in OVER_LIMIT but missing"


def test_no_test_module_imports_another() -> None:
    wrong = [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in sources("tests")
        for name in imported(path)
        if name.startswith("tests.") and any(p.startswith("test_") for p in name.split("."))
    ]
    assert wrong == []


def test_the_scan_sees_imports_inside_functions(tmp_path: Path) -> None:
    source = tmp_path / "m.py"
    source.write_text("def f():\n    from tests.x.test_y import h\n    import diagnosis.demo\n")
    assert imported(source) == ["tests.x.test_y", "tests.x.test_y.h", "diagnosis.demo"]
