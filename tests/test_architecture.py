"""Imports run one way, and the drawn architecture (docs/architecture.md) is the code's.

The arrows: twin_core.model imports nothing else of twin_core; twin_core.plant and
twin_core.twin import twin_core.model only (the twin never the plant); the core imports
no shell and no I/O library; dashboards import neither services nor api; services never
import api; api never imports the entry package boiler_twin, which may import
everything. Every import statement counts, at any depth (function-level and
``TYPE_CHECKING`` imports too), relative ones resolved (docs/imports.py reads them).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load_imports_tool() -> ModuleType:
    """docs/imports.py, which is a script, not a package module."""
    spec = importlib.util.spec_from_file_location("docs_imports", ROOT / "docs" / "imports.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    # registered before running, as dataclasses look their module up by name
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


imports = _load_imports_tool()

SHELLS = ("services", "api", "dashboards", "boiler_twin")
IO_LIBRARIES = (
    "zenoh",
    "fastapi",
    "uvicorn",
    "rerun",
    "sqlite3",
    "matplotlib",
    "tqdm",
    "os",
    "time",
    "datetime",
    "socket",
    "subprocess",
    "threading",
)
"""What the core never imports: I/O, the clock, the environment, plotting."""

# (package whose modules are checked, what none of them may import, why)
RULES: list[tuple[str, tuple[str, ...], str]] = [
    ("twin_core.model", ("twin_core.plant", "twin_core.twin"), "the model imports only itself"),
    ("twin_core.plant", ("twin_core.twin",), "the plant imports the model only"),
    ("twin_core.twin", ("twin_core.plant",), "the twin imports the model only, never the plant"),
    ("twin_core", (*SHELLS, "bench", "tests", *IO_LIBRARIES), "the core imports no shell, no I/O"),
    ("dashboards", ("services", "api", "boiler_twin"), "dashboards import no services or api"),
    ("services", ("api", "boiler_twin"), "services never import api"),
    ("api", ("boiler_twin",), "api never imports the entry package"),
]


def _under(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def _breaches(package: str, forbidden: tuple[str, ...]) -> list[str]:
    top = package.split(".")[0]
    return [
        f"{imp.module}:{imp.line} imports {imp.target}"
        for imp in imports.imports_of(top, ROOT)
        if _under(imp.module, package) and any(_under(imp.target, f) for f in forbidden)
    ]


@pytest.mark.parametrize(
    ("package", "forbidden"),
    [(p, f) for p, f, _ in RULES],
    ids=[why for _, _, why in RULES],
)
def test_the_arrows_hold(package: str, forbidden: tuple[str, ...]) -> None:
    bad = _breaches(package, forbidden)
    assert not bad, "\n".join(bad)


def test_the_core_parts_import_within_twin_core_only_the_model() -> None:
    """Beyond the rules above: each part of the core reaches into twin_core only through
    twin_core.model (or itself), so a new subpackage of twin_core needs its own rule."""
    allowed = {
        "twin_core.model": ("twin_core.model",),
        "twin_core.plant": ("twin_core.plant", "twin_core.model"),
        "twin_core.twin": ("twin_core.twin", "twin_core.model"),
    }
    bad = []
    for imp in imports.imports_of("twin_core", ROOT):
        part = imports.part_of(imp.module, allowed)
        if not _under(imp.target, "twin_core") or imp.target == "twin_core":
            continue
        assert part is not None, f"{imp.module} lies in no known part of twin_core"
        if not any(_under(imp.target, a) for a in allowed[part]):
            bad.append(f"{imp.module}:{imp.line} imports {imp.target}")
    assert not bad, "\n".join(bad)


def test_imports_are_read_at_any_depth_and_resolved() -> None:
    source = (
        "import numpy as np\n"
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n"
        "    from twin_core.plant.boiler import PlantState\n"
        "def f():\n"
        "    import api.app\n"
        "    class C:\n"
        "        def g(self):\n"
        "            from . import sibling\n"
        "            from ..model import terms\n"
    )
    found = {i.target for i in imports.imports_in(source, "twin_core.twin.x")}
    assert found == {
        "numpy",
        "typing.TYPE_CHECKING",
        "twin_core.plant.boiler.PlantState",
        "api.app",
        "twin_core.twin.sibling",
        "twin_core.model.terms",
    }
    pkg = {i.target for i in imports.imports_in("from .kernels import X", "twin_core.twin", True)}
    assert pkg == {"twin_core.twin.kernels.X"}


def test_every_product_package_is_ruled() -> None:
    """A new top-level package of the product is drawn and has its arrows stated here."""
    tops = {p.parent.name for p in ROOT.glob("*/__init__.py")} - {"tests", "bench"}
    assert tops <= set(imports.PACKAGES), f"not in docs/imports.py PACKAGES: {tops}"
    ruled = {p.split(".")[0] for p, _, _ in RULES} | {"boiler_twin"}
    assert tops <= ruled


def test_the_architecture_page_draws_the_code_as_it_is() -> None:
    """docs/architecture.md's graph and module counts are what docs/imports.py reads off
    the code now; if this fails, run ``.venv/bin/python docs/imports.py`` and commit."""
    page = imports.PAGE.read_text(encoding="utf-8")
    assert imports.mermaid(ROOT) in page
    assert imports.shape(imports.rewritten(page, ROOT)) == imports.shape(page)
