"""``spherelabel remote …`` against a real server (SQLite and PostgreSQL): a campaign folder
uploaded with a refused file among them, resumed by a second run that sends nothing; bad input
as one line and exit 2; login saving a token the next command uses; jobs follow; export."""

from __future__ import annotations

import io
import json
import shutil
import stat
import threading
import time
import zipfile
from pathlib import Path

import pytest

from app.main import main
from client import Client, upload_file

from .conftest import FAST, Live


def _run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def _name(server: Live, pid: int) -> str:
    with server.client() as api:
        return api.project(pid).name


@pytest.fixture
def env(server: Live, monkeypatch: pytest.MonkeyPatch) -> Live:
    monkeypatch.setenv("SPHERELABEL_SERVER", server.url)
    monkeypatch.setenv("SPHERELABEL_TOKEN", server.token)
    return server


def test_a_campaign_uploads_past_a_refused_file_and_a_second_run_sends_nothing(
    env: Live, scan_files: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    campaign = tmp_path / "campaign"
    (campaign / "day2").mkdir(parents=True)
    shutil.copy(scan_files[0], campaign / "plot0.ply")
    shutil.copy(scan_files[1], campaign / "day2" / "plot1.ply")
    (campaign / "broken.laz").write_bytes(b"not a las file at all" * 10)
    (campaign / "notes.md").write_text("not a scan: not sent")
    project = _name(env, env.project())

    code, out, err = _run(["remote", "upload", str(campaign), "--project", project], capsys)
    assert code == 2, err
    assert err.count("\n") == 1 and "broken.laz" in err, err
    assert "2 uploaded, 0 skipped, 1 refused, 0 failed" in out, out
    assert "notes.md" not in out

    code, out, err = _run(["remote", "upload", str(campaign / "day2"), str(campaign / "plot0.ply"),
                           "--project", project], capsys)  # fmt: skip
    assert code == 0, err
    assert "0 uploaded, 2 skipped" in out and "; 0 bytes sent" in out, out


def test_bad_input_is_one_line_and_exit_2(
    env: Live, scan_files: list[Path], monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    upload = ["remote", "upload", str(scan_files[0]), "--project"]
    code, _, err = _run([*upload, "no-such-project"], capsys)
    assert code == 2 and err.count("\n") == 1 and "no-such-project" in err, err

    code, _, err = _run(["remote", "projects", "--token", "wrong"], capsys)
    assert code == 2 and err.count("\n") == 1 and "HTTP 401" in err, err

    code, _, err = _run(["remote", "projects", "--server", "ftp://nowhere"], capsys)
    assert code == 2 and err.count("\n") == 1 and "http://" in err, err

    monkeypatch.setenv("SPHERELABEL_SERVER", "http://127.0.0.1:9")  # discard port: nothing
    code, _, err = _run([*upload, "any"], capsys)
    assert code == 2 and err.count("\n") == 1 and "no answer from" in err, err

    code, _, err = _run(["remote", "upload", "/no/such/dir", "--project", "x"], capsys)
    assert code == 2 and err.count("\n") == 1


def test_login_saves_a_token_the_next_command_uses(
    server: Live, own_credentials: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    monkeypatch.setattr("sys.stdin", io.StringIO("a long password\n"))
    code, out, err = _run(["remote", "login", "--server", server.url, "--user", server.user,
                           "--password-stdin"], capsys)  # fmt: skip
    assert code == 0, err
    assert server.user in out and stat.S_IMODE(own_credentials.stat().st_mode) == 0o600
    saved = json.loads(own_credentials.read_text())
    assert saved["server"] == server.url and saved["token"]
    pid = server.project()
    code, out, err = _run(["remote", "projects"], capsys)  # no --server, no token: the file's
    assert code == 0 and _name(server, pid) in out, err

    monkeypatch.setattr("sys.stdin", io.StringIO("wrong\n"))
    code, _, err = _run(["remote", "login", "--server", server.url, "--user", server.user,
                         "--password-stdin"], capsys)  # fmt: skip
    assert code == 2 and err.count("\n") == 1 and "HTTP 401" in err, err


def test_jobs_follow_and_export(
    env: Live, scan_files: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pid = env.project()
    with Client(env.url, env.token, policy=FAST) as api:
        (scan,) = upload_file(api, pid, scan_files[0]).scans
    assert scan.ingest_job_id is not None
    env.run_job(scan.ingest_job_id)
    code, out, err = _run(["remote", "jobs", "follow", str(scan.ingest_job_id)], capsys)
    assert code == 0 and "succeeded" in out, err

    code, out, err = _run(["remote", "export", "--project", _name(env, pid), "--out",
                           str(tmp_path / "export")], capsys)  # fmt: skip
    assert code == 0, err
    (archive,) = (tmp_path / "export").glob("*.zip")
    with zipfile.ZipFile(archive) as z:
        assert "scans.json" in z.namelist()

    code, _, err = _run(["remote", "train", "--project", _name(env, pid), "--option", "lr=-1"],
                        capsys)  # fmt: skip
    assert code == 2 and err.count("\n") == 1 and "lr" in err, err


def test_train_queues_the_job_it_was_asked_for_and_a_cancelled_job_exits_1(
    env: Live, capsys: pytest.CaptureFixture[str]
) -> None:
    pid = env.project()
    args = ["remote", "train", "--project", str(pid), "--epochs", "2", "--member-names",
            "unet_tiny,unet_tiny", "--option", "promote=always", "--no-follow"]  # fmt: skip
    code, out, err = _run(args, capsys)
    assert code == 0, err
    job_id = int(out.split("train job ")[1].split()[0])
    with Client(env.url, env.token, policy=FAST) as api:
        job = api.job(job_id)
        assert job.type.value == "train" and job.payload["epochs"] == 2
        assert job.payload["options"]["member_names"] == ["unet_tiny", "unet_tiny"]
        assert job.payload["options"]["promote"] == "always"
        api.cancel(job_id)
    code, out, err = _run(["remote", "jobs", "follow", str(job_id)], capsys)
    assert code == 1 and "cancelled" in err and err.count("\n") == 1, err


def test_upload_wait_follows_the_ingest_jobs(
    env: Live, scan_files: list[Path], capsys: pytest.CaptureFixture[str]
) -> None:
    pid = env.project()
    stop = threading.Event()

    def worker() -> None:  # runs the ingest jobs the upload queues, as a consumer would
        with env.client() as api:
            while not stop.is_set():
                for job in api.jobs(type="ingest", status="queued", project_id=pid):
                    env.run_job(job.id)
                time.sleep(0.05)

    thread = threading.Thread(target=worker)
    thread.start()
    try:
        code, out, err = _run(["remote", "upload", str(scan_files[2]), "--project", str(pid),
                               "--wait"], capsys)  # fmt: skip
    finally:
        stop.set()
        thread.join()
    assert code == 0, err
    assert "1 uploaded" in out and "(ingest) succeeded" in out, out
