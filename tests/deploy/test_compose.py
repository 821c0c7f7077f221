"""docker-compose.yml, its smoke override, .env.example and the Dockerfiles use real CLI commands
and real settings; scripts/compose-smoke.sh runs them for real (make compose-smoke)."""

import re
from pathlib import Path

import pytest
import yaml

from app.main import build_parser
from server.settings import Settings
from workers.config import WorkerConfig

REPO = Path(__file__).resolve().parents[2]
PREFIXES = {"SPHERELABEL_WORKER_": WorkerConfig, "SPHERELABEL_": Settings}
COMPOSE_FILES = ["docker-compose.yml", "docker/compose.smoke.yml"]


def _services(name: str = "docker-compose.yml") -> dict[str, dict]:
    return yaml.safe_load((REPO / name).read_text())["services"]


def _is_setting(name: str) -> bool:
    for prefix, model in PREFIXES.items():
        if name.startswith(prefix):
            # nested fields: SPHERELABEL_WORKER_REVIEW__MIN_AREA is review.min_area
            field, _, sub = name.removeprefix(prefix).lower().partition("__")
            if field not in model.model_fields:
                return False
            nested = model.model_fields[field].annotation
            return not sub or sub in getattr(nested, "model_fields", {})
    return False


def _commands() -> list[list[str]]:
    commands = []
    for name in COMPOSE_FILES:
        commands += [s["command"] for s in _services(name).values() if "command" in s]
    return [c for c in commands if c[0] == "spherelabel"]


@pytest.mark.parametrize("command", _commands(), ids=lambda c: " ".join(c[:2]))
def test_service_command_parses_with_the_cli(command: list[str]) -> None:
    args = build_parser().parse_args(command[1:])  # exits 2 on an unknown command or option
    assert callable(args.func)


def test_every_app_service_runs_a_spherelabel_command() -> None:
    services = _services()
    app = [n for n, s in services.items() if s.get("image", "").startswith("${SPHERELABEL_IMAGE")]
    assert set(app) == {"server", "worker", "worker-gpu", "viewer-folders", "viewer"}
    assert all(services[n]["command"][0] == "spherelabel" for n in app)


def test_every_variable_is_a_real_setting() -> None:
    names = set()
    for name in COMPOSE_FILES:
        for spec in _services(name).values():
            names |= {k for k in spec.get("environment", {}) if k.startswith("SPHERELABEL_")}
    for line in (REPO / ".env.example").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            names.add(line.split("=", 1)[0])
    for line in (REPO / "Dockerfile").read_text().splitlines():
        names |= {w.split("=")[0] for w in line.split() if w.startswith("SPHERELABEL_")}
    assert names, "no SPHERELABEL_ variable found"
    assert "SPHERELABEL_WORKER_REVIEW__MIN_AREA" in names  # the nested form is checked too
    unknown = sorted(n for n in names if not _is_setting(n))
    assert not unknown, f"not settings: {unknown}"
    assert not _is_setting("SPHERELABEL_WORKER_REVIEW__NO_SUCH_FIELD")


def test_services_with_a_port_have_health_checks() -> None:
    services = _services()
    for name in ("postgres", "redis", "server", "viewer"):
        assert "healthcheck" in services[name], name


def test_the_base_image_is_a_build_argument_defaulting_to_the_public_one() -> None:
    dockerfile = (REPO / "Dockerfile").read_text()
    assert "ARG BASE_IMAGE=python:3.11-slim-bookworm" in dockerfile
    assert re.findall(r"^FROM (\S+)", dockerfile, re.M) == ["${BASE_IMAGE}"] * 2
    for name in ("postgres.Dockerfile", "redis.Dockerfile"):
        assert "FROM ${BASE_IMAGE}" in (REPO / "docker" / name).read_text()


def test_the_services_run_as_an_unprivileged_user() -> None:
    dockerfile = (REPO / "Dockerfile").read_text()
    (user,) = re.findall(r"^USER (\S+)", dockerfile, re.M)
    assert user != "root" and f"--uid 10001 --gid 10001 --home-dir /home/{user}" in dockerfile
    final = dockerfile.rsplit("\nFROM ", 1)[1]  # the runtime stage fetches nothing
    assert "apt-get" not in final
    (install,) = re.findall(r"pip install[^\n]*", final)  # the packages, offline
    assert "--no-deps --no-build-isolation" in install and "/tmp/src" in install


def test_nothing_the_image_leaves_out_is_needed_by_it() -> None:
    ignored = (REPO / ".dockerignore").read_text().split()
    dockerfile = (REPO / "Dockerfile").read_text()
    copied = re.findall(r"^COPY (?!--from)(?:--\S+ )*(\S+)", dockerfile, re.M)
    assert copied and not [c for c in copied if c.rstrip("/") in ignored]
    assert "frontend/node_modules" in ignored and ".git" in ignored
