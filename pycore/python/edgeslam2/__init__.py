"""edgeslam2: edge-assisted monocular visual SLAM.

The heavy lifting is in Rust (``edgeslam2._native``); this package gives it Python names.
"""

from ._native import __version__

__all__ = ["__version__"]
