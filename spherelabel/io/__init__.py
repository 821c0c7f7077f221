"""Scan readers and writers: PLY, LAS/LAZ, E57, PTX, Semantic3D, SemanticKITTI, text, NPZ.

``read_scans``/``read_scan`` return ``Scan`` objects whose float32 coordinates are relative to a
float64 offset (the scanner origin when known); ``write_scan`` writes PLY, LAS/LAZ or NPZ
atomically. Bad input raises the typed errors of ``spherelabel.errors``.

Label ids. Labels are class ids of a class schema (``spherelabel.schemas``), one uint8 per point:
``0`` is Void (a pixel or point with no class: no return, sky, the unlabelled rest of a mask)
and ``255`` means "not labelled yet" (ignored in training, never a class). Files that number
their classes otherwise (LAS classification codes, a lab's own ids such as 1000/2000/3000,
Semantic3D or SemanticKITTI ids) are remapped on read: ``label_map=`` (``--label-map FILE``, a
TOML ``source = target`` table or a ``source,target`` CSV) or the schema's ``source_map``; an id
that neither the map nor the schema knows is an error naming it and how many points hold it
(map it to 255 to keep those points unlabelled). ``labels=`` names the property holding the
labels (e.g. ``"classification"`` for LAS, ``"none"`` to read none).

Scanner pose. ``Scan.pose_provenance`` is "file" when the file holds the pose (E57, PTX, a pose
SphereLabel wrote, KITTI's sensor frame), "given" for ``pose=``, else None until
``spherelabel.scanner_pose.resolve_scanner_pose`` settles it.
"""

from ..scan import ReadReport
from .probe import ScanHead
from .registry import FORMATS, detect_format, probe, read_scan, read_scans, write_scan

__all__ = [
    "FORMATS",
    "ReadReport",
    "ScanHead",
    "detect_format",
    "probe",
    "read_scan",
    "read_scans",
    "write_scan",
]
