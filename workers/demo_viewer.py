"""The 3D viewer's folders for the demo, from what the server stored (no second projection).

``spherelabel viewer`` reads projected-scan folders (``spherelabel project`` output), current masks
``<scan>.png`` and prediction folders ``<scan>/pseudo_label.png, mutual_info.npy, …``. The demo's
worker already projected every scan when it ingested it, so each folder here is made of links to
the ingest's stored artefacts (content-addressed blobs) with the manifest pointing at the scan file
in the import folder; masks and predictions are fetched through the API as they are when the demo
starts (the viewer shows that snapshot; restart the demo to refresh it).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from server.db.session import Database
from server.services import artefacts as artefacts_service
from server.settings import Settings
from server.storage import Storage
from spherelabel.render import write_png

from .demo_steps import DemoClient

UNCERTAINTY = ("mutual_info", "entropy", "expected_entropy", "confidence")


def _link(target: Path, link: Path) -> None:
    link.parent.mkdir(parents=True, exist_ok=True)
    if link.is_symlink() or link.exists():
        if link.is_symlink() and Path(os.readlink(link)) == target:
            return
        link.unlink()
    link.symlink_to(target)


def build_viewer_folders(
    client: DemoClient, app_dir: Path, import_dir: Path, out: Path, scans: list[dict]
) -> Path:
    """Write ``out/data``, ``out/masks``, ``out/predictions`` for ``scans``; returns ``out``."""
    settings = Settings(data_dir=app_dir, database_url="", queue_url="")  # the demo's SQLite
    db, storage = Database.from_settings(settings), Storage(settings.data_dir)
    try:
        with db.session_factory() as session:
            for s in scans:
                folder = out / "data" / s["name"]
                arts = artefacts_service.scan_artefacts(session, scan_id=s["id"])
                for name, art in arts.items():
                    if name != "manifest.json":
                        _link(storage.path(art.sha256), folder / name)
                manifest = json.loads(storage.read_bytes(arts["manifest.json"].sha256))
                source = import_dir / s["source_name"]
                manifest.setdefault("source", {})["file"] = str(source.resolve())
                text = json.dumps(manifest, indent=1)
                path = folder / "manifest.json"
                if not path.is_file() or path.read_text() != text:
                    path.write_text(text)
    finally:
        db.dispose()
    for s in scans:
        reply = client.http.get(f"/scans/{s['id']}/labels")
        if reply.status_code == 200:
            (out / "masks").mkdir(parents=True, exist_ok=True)
            (out / "masks" / f"{s['name']}.png").write_bytes(reply.content)
        pred = out / "predictions" / s["name"]
        base = f"/scans/{s['id']}/layers"
        reply = client.http.get(f"{base}/pseudo_label.npy")
        if reply.status_code != 200:
            continue  # no prediction yet
        pred.mkdir(parents=True, exist_ok=True)
        write_png(pred / "pseudo_label.png", client.array(f"{base}/pseudo_label.npy"))
        for name in UNCERTAINTY:
            np.save(pred / f"{name}.npy", client.array(f"{base}/{name}.npy"))
    return out
