"""Drop-in replacements for functions of other depth codebases.

- ``fusiondepth.compat.plpp``: Pseudo-LiDAR++'s ``GDC()`` (``gdc/gdc.py``).
"""

from . import plpp

__all__ = ["plpp"]
