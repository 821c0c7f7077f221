"""DESIGN.md's first import rule: the domain core pulls in no web, DB, queue or torch module."""

import json
import subprocess
import sys

FORBIDDEN = ["fastapi", "sqlalchemy", "huey", "torch", "models", "server", "workers"]


def _modules_after(statement: str) -> set[str]:
    code = f"import sys, json; {statement}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(json.loads(out.stdout))


def test_core_imports_no_web_db_queue_or_torch() -> None:
    mods = _modules_after(
        "import spherelabel, spherelabel.scan, spherelabel.schemas, spherelabel.io"
    )
    leaked = [m for m in FORBIDDEN if m in mods]
    assert not leaked, f"importing spherelabel pulled in {leaked}"


def test_cli_parser_builds_without_torch_or_fastapi() -> None:
    mods = _modules_after("from app.main import build_parser; build_parser()")
    assert "torch" not in mods and "fastapi" not in mods
