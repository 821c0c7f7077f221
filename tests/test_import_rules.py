"""The import rules of the layout, checked statically over every module of every package (lazy
imports inside functions included), and the core's first rule also in a fresh interpreter.

    spherelabel  the domain core: nothing above it; no web, DB, queue or torch
    contracts    job types, payloads, plans, the queue: pydantic (+ Huey), the core's errors
    models       the ensemble: the core and the contracts; no HTTP, DB or queue
    server       the API: never torch, models or workers
    workers      models, the core, contracts, the server's db/storage/services — never its routes
    client       the API for scripts: the core, contracts, the server's schemas; no web framework,
                 DB session or torch
    experiments  the lab bench: may import the product, not the shell
    app          the console script's shell: may import everything
The product (spherelabel, contracts, models, server, workers, client) never imports experiments
or app.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PRODUCT = ("spherelabel", "contracts", "models", "server", "workers", "client")
PACKAGES = (*PRODUCT, "experiments", "app")
TORCH = ("torch", "torchvision", "segmentation_models_pytorch", "timm")
WEB_DB_QUEUE = ("fastapi", "starlette", "uvicorn", "sqlalchemy", "alembic", "huey")
SHELL = ("experiments", "app")

FORBIDDEN: dict[str, tuple[str, ...]] = {
    "spherelabel": (
        *("contracts", "models", "server", "workers"), *SHELL, *TORCH, *WEB_DB_QUEUE
    ),
    "contracts": ("models", "server", "workers", *SHELL, *TORCH, "fastapi", "sqlalchemy"),
    "models": ("server", "workers", *SHELL, *WEB_DB_QUEUE),
    "server": ("models", "workers", *SHELL, *TORCH),
    "workers": ("server.routes", "server.app", *SHELL),
    "client": (
        "models", "workers", "server.routes", "server.app", "server.services", *SHELL, *TORCH,
        "fastapi", "starlette", "uvicorn", "huey",
    ),
    "experiments": ("app",),
    "app": (),
}  # fmt: skip


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``path``, relative ones resolved, plus
    ``importlib.import_module("name")`` calls with a literal absolute name."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = _module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                name = ".".join([*base, node.module] if node.module else base)
            else:
                name = node.module or ""
            found.append((node.lineno, name))
            found += [(node.lineno, f"{name}.{alias.name}") for alias in node.names]
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
            and not node.args[0].value.startswith(".")
        ):
            found.append((node.lineno, node.args[0].value))
    return found


def _hits(name: str, forbidden: tuple[str, ...]) -> bool:
    return any(name == f or name.startswith(f + ".") for f in forbidden)


@pytest.mark.parametrize("package", PACKAGES)
def test_package_imports_follow_the_rules(package: str) -> None:
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no modules in {package}/"
    broken = [
        f"{path.relative_to(ROOT)}:{line} imports {name}"
        for path in files
        for line, name in _imports(path)
        if _hits(name, FORBIDDEN[package])
    ]
    assert not broken, "\n".join(broken)


def test_the_checker_sees_lazy_and_relative_imports(tmp_path: Path) -> None:
    """A rule checker that misses imports inside functions or relative ones proves nothing."""
    pkg = ROOT / "server" / "services"
    names = {name for _, name in _imports(pkg / "jobs.py")}
    assert "server.db" in names and "contracts.queue" in names  # `from ..db import`, absolute
    names = {name for _, name in _imports(ROOT / "workers" / "training.py")}
    assert "models.registry" in names  # imported inside a function


def test_every_package_is_checked() -> None:
    top = {p.parent.name for p in ROOT.glob("*/__init__.py")} - {"tests"}
    assert top == set(PACKAGES), f"packages without rules: {sorted(top - set(PACKAGES))}"


def _modules_after(statement: str) -> set[str]:
    code = f"import sys, json; {statement}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    return set(json.loads(out.stdout))


def test_core_imports_no_web_db_queue_or_torch() -> None:
    mods = _modules_after(
        "import spherelabel, spherelabel.scan, spherelabel.schemas, spherelabel.io, "
        "spherelabel.projection, spherelabel.projected, spherelabel.features, spherelabel.cli"
    )
    leaked = sorted(m for m in mods if _hits(m, FORBIDDEN["spherelabel"]))
    assert not leaked, f"importing spherelabel pulled in {leaked}"


def test_contracts_import_no_torch_db_or_workers() -> None:
    mods = _modules_after("import contracts.jobs, contracts.train, contracts.queue")
    leaked = sorted(m for m in mods if _hits(m, FORBIDDEN["contracts"]))
    assert not leaked, f"importing contracts pulled in {leaked}"


def test_cli_parser_builds_without_torch_or_fastapi() -> None:
    mods = _modules_after("from app.main import build_parser; build_parser()")
    assert "torch" not in mods and "fastapi" not in mods
