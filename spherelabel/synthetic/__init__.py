"""Procedural TLS scans with per-point ground truth (tests, demo, benchmarks).

``generate_scan(preset, seed, params)`` ray-casts a scene of analytic primitives (terrain height
field, capsules, ellipsoids, boxes) from a scanner at the origin: first hit per beam, range noise,
intensity from reflectance, range and incidence, and lost weak or random returns. Presets:
``mangrove`` (Mangrove3D classes), ``forest`` (ForestSemantic) and ``urban`` (Semantic3D).
``generate_plot`` scans one scene from several stations (a registered multi-scan plot).
"""

from .scanner import SynthParams, beam_count, generate_plot, generate_scan, generate_scans
from .scenes import PRESETS, build_scene

__all__ = [
    "PRESETS",
    "SynthParams",
    "beam_count",
    "build_scene",
    "generate_plot",
    "generate_scan",
    "generate_scans",
]
