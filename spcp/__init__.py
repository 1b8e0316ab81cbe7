"""SPCP: spray-painting color prediction and trajectory optimization (Wang et al.)."""
import os as _os

__version__ = "0.1.0"

from spcp._plumbing.errors import InputError  # noqa: E402  (what callers catch)

__all__ = ["InputError", "__version__"]

# Open3D (imported lazily by spcp.ingest.clouds and the booth) prints "Jupyter environment
# detected. Enabling Open3D WebVisualizer." and starts WebRTC logging ("[Open3D INFO] WebRTC ...")
# when imported in a notebook kernel. Nothing here uses its web visualizer (3D views are meshcat).
_os.environ.setdefault("OPEN3D_DISABLE_WEB_VISUALIZER", "true")
