"""graspfield inference package: hand model, geometry, networks, pipeline, metrics.

Units are metres in every public API. Heavy submodules are imported lazily.
"""

from __future__ import annotations

from typing import Any

__all__ = ["__version__", "load_checkpoint"]
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    if name == "load_checkpoint":
        from model.checkpoint import load_checkpoint

        return load_checkpoint
    raise AttributeError(f"module 'model' has no attribute {name!r}")
