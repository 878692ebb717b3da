"""Imports run one way: shells → core. The core never imports a shell or an I/O library."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN_IN_CORE = {
    "zenoh",
    "fastapi",
    "uvicorn",
    "rerun",
    "sqlite3",
    "matplotlib",
    "services",
    "api",
    "dashboards",
    "tqdm",
    "os",
    "time",
    "datetime",
    "socket",
    "subprocess",
    "threading",
}


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_the_core_imports_no_shell_and_no_io_library() -> None:
    files = sorted((ROOT / "twin_core").rglob("*.py"))
    assert files
    for path in files:
        bad = imported_modules(path) & FORBIDDEN_IN_CORE
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_dashboards_do_not_import_services_or_api() -> None:
    for path in sorted((ROOT / "dashboards").rglob("*.py")):
        bad = imported_modules(path) & {"services", "api"}
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"
