"""SphereLabel domain core: scans, spherical projection, features, maps, uncertainty, refinement.

Imports only numpy/scipy/scikit-learn/open3d-level libraries; never torch, fastapi, sqlalchemy
or huey
(enforced by tests/spherelabel/test_import_rules.py).
"""

__version__ = "0.1.0"
