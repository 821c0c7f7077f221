"""The annotate view's scan panel (frontend/js/annotate/scaninfo.js) in headless Chromium."""

from __future__ import annotations

from .conftest import run


def test_scan_panel_shows_the_pose_and_warns_when_more_than_1_percent_is_off_the_grid(
    page,
) -> None:
    out = run(
        page,
        """
        const { scanInfo } = await m("annotate/scaninfo");
        const base = { stats: { ingest: { points: 250000, valid_pixels: 41000 } },
                       scanner_position: [512345.012, 6543210.5, 123.25],
                       pose_provenance: "estimated", pose_score: 0.0412 };
        const few = scanInfo({ ...base, off_grid_points: 2000, off_grid_fraction: 0.008 });
        const many = scanInfo({ ...base, off_grid_points: 77500, off_grid_fraction: 0.31 });
        const none = scanInfo({ stats: {}, scanner_position: null, pose_provenance: null,
                                off_grid_points: null });
        const off = (el) => el.querySelector("#off-grid");
        return { text: few.innerText || few.textContent, few: off(few).className,
                 many: off(many).className, manyText: off(many).textContent,
                 none: off(none), noneText: none.textContent };
    """,
    )
    assert "512345.012, 6543210.500, 123.250" in out["text"]
    assert "estimated (score 0.041)" in out["text"] and "250,000" in out["text"]
    assert "warn" not in out["few"] and "warn" in out["many"]
    assert out["manyText"] == "⚠ 77,500 points off the grid (31.0 %)"
    assert out["none"] is None and out["noneText"] == "Scan"
