"""docker-compose.yml and .env.example only use real CLI commands and real settings."""

from pathlib import Path

import pytest
import yaml

from app.main import build_parser
from server.settings import Settings
from workers.config import WorkerConfig

REPO = Path(__file__).resolve().parents[2]
PREFIXES = {"SPHERELABEL_WORKER_": WorkerConfig, "SPHERELABEL_": Settings}


def _services() -> dict[str, dict]:
    return yaml.safe_load((REPO / "docker-compose.yml").read_text())["services"]


def _is_setting(name: str) -> bool:
    for prefix, model in PREFIXES.items():
        if name.startswith(prefix):
            return name.removeprefix(prefix).lower() in model.model_fields
    return False


@pytest.mark.parametrize("service", ["server", "worker", "worker-gpu", "viewer-folders", "viewer"])
def test_service_command_parses_with_the_cli(service: str) -> None:
    command = _services()[service]["command"]
    assert command[0] == "spherelabel"
    args = build_parser().parse_args(command[1:])  # exits 2 on an unknown command or option
    assert callable(args.func)


def test_every_variable_is_a_real_setting() -> None:
    names = set()
    for spec in _services().values():
        names |= {k for k in spec.get("environment", {}) if k.startswith("SPHERELABEL_")}
    for line in (REPO / ".env.example").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            names.add(line.split("=", 1)[0])
    for line in (REPO / "Dockerfile").read_text().splitlines():
        names |= {w.split("=")[0] for w in line.split() if w.startswith("SPHERELABEL_")}
    assert names, "no SPHERELABEL_ variable found"
    unknown = sorted(n for n in names if not _is_setting(n))
    assert not unknown, f"not settings: {unknown}"


def test_backing_services_have_health_checks() -> None:
    services = _services()
    for name in ("postgres", "redis", "server"):
        assert "healthcheck" in services[name], name
