"""Inside tests and solid voxelisation on a world-aligned lattice.

All grids produced here are sub-grids of one world lattice whose voxel
centres sit at ``(k + 1/2) * pitch`` for integer ``k`` on each axis, so two
meshes voxelised separately at the same pitch share voxels exactly, and the
number of centres inside an interval of length ``L`` is ``floor(L / pitch)``
or ``ceil(L / pitch)`` (unbiased, unlike a grid fitted to each box).

Units: metres (volumes in m³; see :mod:`model.geometry.units` for cm³).
"""

from __future__ import annotations

from dataclasses import dataclass

import igl
import numpy as np

from model.geometry.sdf import as_mesh, as_points

__all__ = [
    "VoxelGrid",
    "contains",
    "grid_for_bounds",
    "intersection_volume",
    "voxelize_solid",
]

_CHUNK = 1 << 16


def contains(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Whether points lie inside a closed triangle mesh.

    Uses libigl's fast winding number (inside where it exceeds 1/2), which is
    robust to small holes and self-intersections.

    Parameters
    ----------
    points : (n, 3) float, metres
    vertices : (v, 3) float, metres
    faces : (f, 3) int, outward-oriented

    Returns
    -------
    (n,) bool
    """
    p = as_points(points)
    v, f = as_mesh(vertices, faces)
    inside = np.zeros(len(p), dtype=bool)
    for start in range(0, len(p), _CHUNK):
        chunk = p[start : start + _CHUNK]
        inside[start : start + len(chunk)] = igl.fast_winding_number(v, f, chunk) > 0.5
    return inside


@dataclass
class VoxelGrid:
    """A solid occupancy grid.

    Attributes
    ----------
    occupancy : (X, Y, Z) bool
        True where the voxel centre is inside the solid.
    origin : (3,) float, metres
        Centre of voxel ``[0, 0, 0]``.
    pitch : float, metres
        Voxel edge length.
    """

    occupancy: np.ndarray
    origin: np.ndarray
    pitch: float

    def __post_init__(self) -> None:
        self.occupancy = np.asarray(self.occupancy, dtype=bool)
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(-1)
        self.pitch = float(self.pitch)
        if self.occupancy.ndim != 3:
            raise ValueError(f"occupancy must be (X, Y, Z), got {self.occupancy.shape}")
        if self.origin.shape != (3,) or not np.all(np.isfinite(self.origin)):
            raise ValueError(f"origin must be a finite (3,) vector, got {self.origin}")
        if not (self.pitch > 0.0 and np.isfinite(self.pitch)):
            raise ValueError(f"pitch must be a positive number of metres, got {self.pitch}")

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.occupancy.shape)  # type: ignore[return-value]

    @property
    def count(self) -> int:
        """Number of occupied voxels."""
        return int(self.occupancy.sum())

    @property
    def volume(self) -> float:
        """Occupied volume, m³."""
        return self.count * self.pitch**3

    def centres(self, occupied_only: bool = True) -> np.ndarray:
        """Voxel centres, metres.

        Parameters
        ----------
        occupied_only : bool
            True: (k, 3) centres of the occupied voxels. False: (X*Y*Z, 3)
            centres of all voxels in C order (x slowest).
        """
        if occupied_only:
            index = np.argwhere(self.occupancy)
        else:
            index = np.indices(self.shape).reshape(3, -1).T
        return self.origin + index * self.pitch


def grid_for_bounds(bounds: np.ndarray, pitch: float) -> tuple[np.ndarray, tuple[int, int, int]]:
    """The world-lattice grid whose voxel centres cover a box.

    Parameters
    ----------
    bounds : (2, 3) float, metres, ``[lower, upper]``
    pitch : float, metres

    Returns
    -------
    origin : (3,) float64, metres, centre of voxel ``[0, 0, 0]``
    shape : tuple of 3 int
        Voxels along x, y, z: every lattice centre inside ``bounds`` (a
        dimension is 0 when the box falls between two centres).
    """
    box = np.asarray(bounds, dtype=np.float64)
    if box.shape != (2, 3) or not np.all(np.isfinite(box)) or np.any(box[1] < box[0]):
        raise ValueError(f"bounds must be a finite (2, 3) [lower, upper] box, got {box}")
    pitch = float(pitch)
    if not (pitch > 0.0 and np.isfinite(pitch)):
        raise ValueError(f"pitch must be a positive number of metres, got {pitch}")
    first = np.ceil(box[0] / pitch - 0.5)
    last = np.floor(box[1] / pitch - 0.5)
    shape = np.maximum(last - first + 1, 0).astype(np.int64)
    origin = (first + 0.5) * pitch
    return origin, (int(shape[0]), int(shape[1]), int(shape[2]))


def voxelize_solid(
    vertices: np.ndarray,
    faces: np.ndarray,
    pitch: float,
    origin: np.ndarray | None = None,
    shape: tuple[int, int, int] | None = None,
) -> VoxelGrid:
    """Solid voxelisation: a voxel is occupied when its centre is inside.

    Parameters
    ----------
    vertices : (v, 3) float, metres
    faces : (f, 3) int
    pitch : float, metres
    origin : (3,) float, metres, optional
        Centre of voxel ``[0, 0, 0]``; give it with ``shape`` to voxelise on
        a shared grid (see :func:`grid_for_bounds`). Default: the world
        lattice over the mesh's bounding box.
    shape : tuple of 3 int, optional

    Returns
    -------
    VoxelGrid
    """
    v, f = as_mesh(vertices, faces)
    if (origin is None) != (shape is None):
        raise ValueError("give both origin and shape, or neither")
    if origin is None:
        origin, shape = grid_for_bounds(np.stack([v.min(axis=0), v.max(axis=0)]), pitch)
    grid = VoxelGrid(np.zeros(tuple(int(s) for s in shape), dtype=bool), origin, pitch)
    if grid.occupancy.size:
        centres = grid.centres(occupied_only=False)
        grid.occupancy = contains(centres, v, f).reshape(grid.shape)
    return grid


def intersection_volume(
    vertices_a: np.ndarray,
    faces_a: np.ndarray,
    vertices_b: np.ndarray,
    faces_b: np.ndarray,
    pitch: float,
) -> float:
    """Volume inside both meshes, by solid voxelisation, in m³.

    Only the overlap of the two bounding boxes is voxelised, and the second
    mesh is only tested at centres inside the first.

    Parameters
    ----------
    vertices_a, vertices_b : (v, 3) float, metres
    faces_a, faces_b : (f, 3) int
    pitch : float, metres (paper: 0.005; also report 0.001)

    Returns
    -------
    float, m³
    """
    va, fa = as_mesh(vertices_a, faces_a)
    vb, fb = as_mesh(vertices_b, faces_b)
    lower = np.maximum(va.min(axis=0), vb.min(axis=0))
    upper = np.minimum(va.max(axis=0), vb.max(axis=0))
    if np.any(upper <= lower):
        return 0.0
    grid_origin, grid_shape = grid_for_bounds(np.stack([lower, upper]), pitch)
    if 0 in grid_shape:
        return 0.0
    grid = VoxelGrid(np.zeros(grid_shape, dtype=bool), grid_origin, pitch)
    centres = grid.centres(occupied_only=False)
    in_a = centres[contains(centres, va, fa)]
    if len(in_a) == 0:
        return 0.0
    return int(contains(in_a, vb, fb).sum()) * float(pitch) ** 3
