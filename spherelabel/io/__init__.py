"""Scan readers and writers: PLY, LAS/LAZ, E57, PTX, Semantic3D, SemanticKITTI, text, NPZ.

``read_scans``/``read_scan`` return ``Scan`` objects whose float32 coordinates are relative to a
float64 offset (the scanner origin when known); ``write_scan`` writes PLY, LAS/LAZ or NPZ
atomically. Bad input raises the typed errors of ``spherelabel.errors``.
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
