"""graspfield inference package: hand model, geometry, networks, pipeline, metrics.

Units are metres in every public API; see ``docs/`` and DESIGN conventions.
"""

__all__ = ["__version__"]
__version__ = "0.1.0"
