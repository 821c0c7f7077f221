"""The 3D viewer (viser): ``app.ViewerApp`` on a ``source.ViewerSource``.

Nothing is imported here, so ``import spherelabel.viewer`` stays light; viser is imported by
``spherelabel.viewer.app`` only.
"""
