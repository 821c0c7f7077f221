"""How much of a scan people have labelled: its newest human label version and their coverage.

"Human" label versions are every source but ``refined`` (3D refinement is machine-made): seeds,
painting, accepted pseudo-labels, imported ground truth. Training learns from the newest one;
the retrain policy counts newly verified scans by it; a promotion refreshes the predictions of
the scans it does not fully cover.
"""

from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..db import LabelSource, LabelVersion, Scan


def human_version(session: Session, scan_id: int) -> LabelVersion | None:
    """The scan's newest label version made by a person (any source but ``refined``)."""
    return session.scalar(
        sa.select(LabelVersion)
        .where(LabelVersion.scan_id == scan_id, LabelVersion.source != LabelSource.refined)
        .order_by(LabelVersion.version.desc())
        .limit(1)
    )


def valid_pixels(scan: Scan) -> int:
    """Pixels with a point, as the ingest counted them (at least 1)."""
    return max(int(scan.stats.get("ingest", {}).get("valid_pixels", 0)), 1)


def human_coverage(scan: Scan, version: LabelVersion | None) -> float:
    """Share of the scan's pixels with a point that ``version`` labels (0 without a version)."""
    return 0.0 if version is None else min(version.labelled_pixels / valid_pixels(scan), 1.0)
