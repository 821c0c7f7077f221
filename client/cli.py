"""``spherelabel remote …``: the API from the command line, through ``client.Client``.

Every subcommand takes ``--server URL`` / ``--token T`` (default ``SPHERELABEL_SERVER`` /
``SPHERELABEL_TOKEN``, then what ``remote login`` saved). A wrong URL, a bad token or an unknown
project is one line on stderr and exit 2 (the client's errors are ``SphereLabelError``s, printed
by the composition root). The client (httpx, the server's schemas) is imported in the handlers,
so ``spherelabel --help`` stays fast.
"""

from __future__ import annotations

import argparse
import getpass
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from spherelabel.errors import ConfigError
from spherelabel.progress import cli_bar

if TYPE_CHECKING:
    from .api import Client


def register(sub: argparse._SubParsersAction[Any]) -> None:
    remote = sub.add_parser("remote", help="drive a SphereLabel server (upload, train, export)")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--server", help="server URL (default SPHERELABEL_SERVER, then login's)")
    common.add_argument("--token", help="API token (default SPHERELABEL_TOKEN, then login's)")
    rsub = remote.add_subparsers(dest="remote_command", required=True)

    login = rsub.add_parser("login", parents=[common], help="log in; save an API token")
    login.add_argument("--user", required=True, help="user name")
    login.add_argument(
        "--password-stdin", action="store_true", help="read the password from stdin's first line"
    )
    login.add_argument("--days", type=int, default=90, help="token lifetime (default 90 days)")
    login.set_defaults(func=_login)

    projects = rsub.add_parser("projects", parents=[common], help="the projects you can see")
    projects.set_defaults(func=_projects)

    upload = rsub.add_parser(
        "upload",
        parents=[common],
        help="upload scan files and campaign folders; files the project holds are skipped; "
        "exit 2 if the server refused a file, 1 if one failed otherwise",
    )
    upload.add_argument("paths", nargs="+", type=Path, help="files, or folders (searched deeply)")
    upload.add_argument("--project", required=True, help="project name (or id)")
    upload.add_argument(
        "--no-labels", action="store_true", help="keep the files' labels as ground truth only"
    )
    upload.add_argument("--force", action="store_true", help="send files the project holds too")
    upload.add_argument("--wait", action="store_true", help="then follow the ingest jobs")
    upload.set_defaults(func=_upload)

    jobs = rsub.add_parser("jobs", help="jobs of the server")
    jsub = jobs.add_subparsers(dest="jobs_command", required=True)
    follow = jsub.add_parser("follow", parents=[common], help="follow a job until it ends")
    follow.add_argument("job_id", type=int)
    follow.set_defaults(func=_follow)

    train = rsub.add_parser("train", parents=[common], help="queue a train job and follow it")
    train.add_argument("--project", required=True, help="project name (or id)")
    train.add_argument("--members", type=int, default=3, help="ensemble size (default 3)")
    train.add_argument("--member-names", help="comma-separated registry names (sets the count)")
    train.add_argument("--epochs", type=int, default=50, help="epochs (default 50)")
    train.add_argument("--scan-ids", help="comma-separated scan ids (default: all labelled)")
    train.add_argument("--base-model", type=int, help="fine-tune this model version")
    train.add_argument(
        "--option", action="append", default=[], metavar="KEY=VALUE",
        help="a train option (TrainOptions: promote=always, time_budget_s=600, …); repeatable",
    )  # fmt: skip
    train.add_argument("--no-follow", action="store_true", help="queue it and print its id")
    train.set_defaults(func=_train)

    export = rsub.add_parser(
        "export", parents=[common], help="download a project's masks (and labelled clouds)"
    )
    export.add_argument("--project", required=True, help="project name (or id)")
    export.add_argument("--out", required=True, type=Path, help="folder for the files")
    export.add_argument(
        "--clouds", choices=["ply", "las", "laz"], help="also labelled point clouds (export job)"
    )
    export.set_defaults(func=_export)


def _bar_enabled() -> bool:
    return sys.stderr.isatty()


def _client(args: argparse.Namespace) -> Client:
    from .api import Client

    return Client(args.server, args.token)


def _login(args: argparse.Namespace) -> int:
    from .settings import ClientSettings, Credentials

    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\n")
    elif sys.stdin.isatty():
        password = getpass.getpass(f"password for {args.user}: ")
    else:
        raise ConfigError("no password", hint="type it on a terminal or pass --password-stdin")
    settings = ClientSettings()
    with _client(argparse.Namespace(server=args.server, token="")) as api:
        api.login(args.user, password)
        made = api.create_api_token("spherelabel remote", expires_days=args.days)
        me = api.me()
        path = settings.save(Credentials(server=api.server, token=made.token))
    print(f"logged in to {api.server} as {me.name} ({me.role.value}); token saved to {path}")
    return 0


def _projects(args: argparse.Namespace) -> int:
    with _client(args) as api:
        rows = [[p.id, p.name, p.scan_count, p.schema_name] for p in api.projects()]
    print(table(["id", "name", "scans", "schema"], rows) if rows else "no projects")
    return 0


def _upload(args: argparse.Namespace) -> int:
    from .upload_command import run_upload

    with _client(args) as api:
        return run_upload(api, args, bar=_bar_enabled())


def _follow(args: argparse.Namespace) -> int:
    with _client(args) as api:
        return follow_and_report(api, args.job_id)


def follow_and_report(api: Client, job_id: int, desc: str = "") -> int:
    """Follow a job with a bar; one line at the end; 0 if it succeeded, 1 otherwise."""
    with cli_bar(desc or f"job {job_id}", enabled=_bar_enabled()) as bar:
        job = api.follow(job_id, bar, check=False)
    line = f"job {job.id} ({job.type.value}) {job.status.value}: {job.error or job.message}"
    print(line, file=sys.stdout if job.status.value == "succeeded" else sys.stderr)
    return 0 if job.status.value == "succeeded" else 1


def _ids(text: str | None, what: str) -> list[int]:
    if not text:
        return []
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"{what} must be comma-separated integers, got {text!r}") from None


def _train(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from contracts.jobs import TrainOptions

    options: dict[str, Any] = {}
    for item in args.option:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--option {item!r} is not KEY=VALUE")
        options[key.strip()] = value.strip()
    if args.member_names:
        options["member_names"] = [n.strip() for n in args.member_names.split(",")]
    try:
        checked = TrainOptions.model_validate(options)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise ConfigError(f"train option {first['loc'][0]}: {first['msg']}") from None
    with _client(args) as api:
        project = api.project(args.project)
        job = api.train(
            project.id, members=args.members, epochs=args.epochs,
            scan_ids=_ids(args.scan_ids, "--scan-ids"), base_model_version_id=args.base_model,
            options=checked,
        )  # fmt: skip
        print(f"queued train job {job.id} for project {project.name}")
        if args.no_follow:
            return 0
        return follow_and_report(api, job.id, f"train {project.name}")


def _export(args: argparse.Namespace) -> int:
    with _client(args) as api:
        project = api.project(args.project)
        files = [api.download_dataset(project.id, args.out)]
        if args.clouds:
            labelled = [s.id for s in api.scans(project.id) if s.head_version > 0]
            if not labelled:
                raise ConfigError(f"project {project.name!r} has no labelled scan to export")
            with cli_bar(f"export {len(labelled)} scan(s)", enabled=_bar_enabled()) as bar:
                files += api.export_clouds(labelled, args.out, fmt=args.clouds, progress=bar)
    rows = [[f.name, f.stat().st_size] for f in files]
    print(table(["file", "bytes"], rows))
    return 0


def table(headers: list[str], rows: list[list[Any]]) -> str:
    """Plain aligned columns for a terminal (numbers right-aligned)."""
    cells = [[str(h) for h in headers]] + [[f"{v:,}" if isinstance(v, int) else str(v)
                                            for v in row] for row in rows]  # fmt: skip
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    numeric = [all(isinstance(row[i], int) for row in rows) for i in range(len(headers))]
    lines = []
    for r in cells:
        parts = [c.rjust(w) if num else c.ljust(w) for c, w, num in zip(r, widths, numeric,
                                                                       strict=True)]  # fmt: skip
        lines.append("  ".join(parts).rstrip())
    return "\n".join(lines)
