"""Shared scene helpers of the pipeline tests (a module of its own, not ``conftest``: test
modules of other folders have a ``conftest`` too, and ``from conftest import`` would pick
whichever was imported first)."""

from __future__ import annotations

import numpy as np
import trimesh

SPHERE_RADIUS = 0.04


def sphere_mesh() -> tuple[np.ndarray, np.ndarray]:
    """Icosphere of radius :data:`SPHERE_RADIUS` (metres) at the origin: vertices, faces."""
    s = trimesh.creation.icosphere(subdivisions=3, radius=SPHERE_RADIUS)
    return np.asarray(s.vertices), np.asarray(s.faces)
