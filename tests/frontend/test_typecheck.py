"""The frontend's JSDoc types, checked by TypeScript (`tsc --noEmit`, checkJs, strict)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

FRONTEND = Path(__file__).resolve().parents[2] / "frontend"


def test_frontend_typechecks() -> None:
    if shutil.which("npm") is None:
        pytest.skip("npm is not installed: the JSDoc type check needs TypeScript from npm")
    tsc = FRONTEND / "node_modules" / ".bin" / "tsc"
    if not tsc.exists():  # scripts/setup.sh installs it; a fresh clone without setup too
        subprocess.run(
            ["npm", "ci", "--no-audit", "--no-fund"],
            cwd=FRONTEND,
            check=True,
            capture_output=True,
            timeout=300,
        )
    out = subprocess.run(
        [str(tsc), "--noEmit", "-p", "tsconfig.json"],
        cwd=FRONTEND,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout + out.stderr
