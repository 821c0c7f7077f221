"""Progress on a terminal is a bar; in a log it is lines with percent and ETA."""

from __future__ import annotations

import io

from spherelabel.progress import LineReporter, cli_bar, scaled


def test_a_log_gets_a_line_per_tenth_with_percent_and_eta() -> None:
    now = [0.0]
    out = io.StringIO()
    report = LineReporter("ingest", out, clock=lambda: now[0])
    for i in range(1, 101):
        now[0] = i * 0.5
        report(i / 100, f"step {i}")
    report.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 11  # 10 %, 20 % … 100 %, then "done"
    assert lines[0] == "ingest: 10 %, ETA 45 s step 10"
    assert lines[-2] == "ingest: 100 % step 100"
    assert lines[-1] == "ingest: done in 50.0 s"


def test_a_slow_step_still_reports_after_the_interval() -> None:
    now = [0.0]
    out = io.StringIO()
    report = LineReporter("train", out, interval_s=10.0, clock=lambda: now[0])
    report(0.01, "epoch 1")  # under a tenth, too soon: silent
    now[0] = 12.0
    report(0.02, "epoch 1")  # under a tenth, but 12 s since the start
    assert out.getvalue().splitlines() == ["train: 2 %, ETA 588 s epoch 1"]


def test_cli_bar_writes_lines_to_a_stream_that_is_not_a_terminal() -> None:
    out = io.StringIO()
    with cli_bar("export", stream=out) as bar:
        half = scaled(bar, 0.0, 0.5)
        half(1.0, "refine")
        bar(1.0, "write")
    text = out.getvalue()
    assert "export: 50 %" in text and "export: 100 % write" in text and "export: done in" in text
    quiet = io.StringIO()
    with cli_bar("export", enabled=False, stream=quiet) as bar:
        bar(1.0, "write")
    assert quiet.getvalue() == ""
