"""The client is for scripts: importing it pulls in neither the web framework nor torch."""

import json
import subprocess
import sys


def test_the_client_imports_no_web_framework_or_torch() -> None:
    code = "import sys, json, client, client.cli; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    mods = set(json.loads(out.stdout))
    leaked = [
        m for m in ("fastapi", "starlette", "uvicorn", "torch", "models", "workers") if m in mods
    ]
    assert not leaked, f"importing client pulled in {leaked}"
