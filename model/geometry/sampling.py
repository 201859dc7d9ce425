"""Point sampling: mesh surfaces, DeepSDF-style SDF queries, subsampling.

Every function takes a ``seed`` and is bit-exact deterministic on CPU
(``np.random.default_rng(seed)``). Units: metres.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from model.geometry.sdf import as_mesh, as_points

__all__ = [
    "farthest_point_sample",
    "random_subsample",
    "sample_near_surface_queries",
    "sample_surface",
]


def _check_count(n: int, name: str = "n") -> int:
    if isinstance(n, bool) or int(n) != n or n < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {n!r}")
    return int(n)


def sample_surface(
    vertices: np.ndarray, faces: np.ndarray, n: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample points uniformly (area-weighted) on a triangle mesh surface.

    Parameters
    ----------
    vertices : (v, 3) float, metres
    faces : (f, 3) int, counter-clockwise seen from outside
    n : int
        Number of samples.
    seed : int

    Returns
    -------
    points : (n, 3) float64, metres
    normals : (n, 3) float64, unit outward normals of the sampled faces
    face_ids : (n,) int64, face each point lies on
    """
    n = _check_count(n)
    v, f = as_mesh(vertices, faces)
    corners = v[f]
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    double_area = np.linalg.norm(cross, axis=1)
    total = double_area.sum()
    if not total > 0.0:
        raise ValueError("mesh has zero surface area")
    rng = np.random.default_rng(seed)
    cumulative = np.cumsum(double_area)
    face_ids = np.searchsorted(cumulative, rng.random(n) * total, side="right")
    face_ids = np.minimum(face_ids, len(f) - 1).astype(np.int64)
    # Uniform barycentric coordinates via the square-root trick.
    r = rng.random((n, 2))
    s = np.sqrt(r[:, 0])
    w0, w1, w2 = 1.0 - s, s * (1.0 - r[:, 1]), s * r[:, 1]
    tri = corners[face_ids]
    points = w0[:, None] * tri[:, 0] + w1[:, None] * tri[:, 1] + w2[:, None] * tri[:, 2]
    normals = cross[face_ids] / double_area[face_ids, None]
    return points, normals, face_ids


def sample_near_surface_queries(
    surface_points: np.ndarray,
    n: int,
    seed: int,
    sigmas: Sequence[float] = (0.015, 0.005),
    uniform_fraction: float = 0.05,
    bounds: np.ndarray | None = None,
) -> np.ndarray:
    """DeepSDF-style SDF training queries around a surface.

    ``n - round(n * uniform_fraction)`` points are surface points drawn with
    replacement plus isotropic Gaussian noise, split evenly between the
    ``sigmas`` (the first sigmas get one extra point when it does not divide);
    the rest are uniform in ``bounds``.

    Parameters
    ----------
    surface_points : (m, 3) float, metres
    n : int
        Number of queries.
    seed : int
    sigmas : sequence of float, metres
        Noise standard deviations (paper: about 1.5 cm and 0.5 cm).
    uniform_fraction : float in [0, 1]
    bounds : (2, 3) float, metres, optional
        Box ``[lower, upper]`` for the uniform points. Default: the bounding
        box of ``surface_points`` padded by ``3 * max(sigmas)``.

    Returns
    -------
    (n, 3) float64, metres. Ordered: the near-surface points for each sigma
    in turn, then the uniform points.
    """
    n = _check_count(n)
    surface = as_points(surface_points, "surface_points")
    if len(surface) == 0:
        raise ValueError("surface_points is empty")
    sigma_values = np.asarray(sigmas, dtype=np.float64).reshape(-1)
    if len(sigma_values) == 0 or not np.all(np.isfinite(sigma_values)) or np.any(
        sigma_values < 0
    ):
        raise ValueError(f"sigmas must be a non-empty sequence of >= 0 metres, got {sigmas!r}")
    if not 0.0 <= uniform_fraction <= 1.0:
        raise ValueError(f"uniform_fraction must lie in [0, 1], got {uniform_fraction}")
    if bounds is None:
        pad = 3.0 * float(sigma_values.max())
        box = np.stack([surface.min(axis=0) - pad, surface.max(axis=0) + pad])
    else:
        box = np.asarray(bounds, dtype=np.float64)
        if box.shape != (2, 3) or not np.all(np.isfinite(box)) or np.any(box[1] < box[0]):
            raise ValueError(f"bounds must be a finite (2, 3) [lower, upper] box, got {box}")

    rng = np.random.default_rng(seed)
    n_uniform = int(round(n * uniform_fraction))
    n_near = n - n_uniform
    counts = np.full(len(sigma_values), n_near // len(sigma_values))
    counts[: n_near % len(sigma_values)] += 1
    per_point_sigma = np.repeat(sigma_values, counts)
    picks = rng.integers(0, len(surface), size=n_near)
    near = surface[picks] + rng.standard_normal((n_near, 3)) * per_point_sigma[:, None]
    uniform = rng.uniform(box[0], box[1], size=(n_uniform, 3))
    return np.concatenate([near, uniform], axis=0)


def random_subsample(
    points: np.ndarray, n: int, seed: int, replace: bool | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Random subset of a point set.

    Parameters
    ----------
    points : (m, d) array
    n : int
        Number of points wanted.
    seed : int
    replace : bool, optional
        Draw with replacement. Default: only when ``n > m``, so a fixed-size
        encoder input can be made from any non-empty cloud.

    Returns
    -------
    samples : (n, d) array, ``points[indices]``
    indices : (n,) int64
    """
    n = _check_count(n)
    array = np.asarray(points)
    if array.ndim < 1:
        raise ValueError("points must be an array of points")
    m = len(array)
    if replace is None:
        replace = n > m
    if m == 0 and n > 0:
        raise ValueError("cannot sample from an empty point set")
    if not replace and n > m:
        raise ValueError(f"cannot draw {n} points without replacement from {m}")
    rng = np.random.default_rng(seed)
    if replace:
        indices = rng.integers(0, m, size=n).astype(np.int64)
    else:
        indices = rng.permutation(m)[:n].astype(np.int64)
    return array[indices], indices


def farthest_point_sample(
    points: np.ndarray, n: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Greedy farthest-point sampling (O(n m) time, O(m) memory).

    Parameters
    ----------
    points : (m, 3) float, metres
    n : int
        Number of points to keep, ``n <= m``.
    seed : int
        Chooses the first point.

    Returns
    -------
    samples : (n, 3) float64, metres
    indices : (n,) int64, distinct indices into ``points``
    """
    n = _check_count(n)
    p = as_points(points)
    m = len(p)
    if n > m:
        raise ValueError(f"cannot pick {n} farthest points from {m}")
    indices = np.empty(n, dtype=np.int64)
    if n == 0:
        return p[indices], indices
    rng = np.random.default_rng(seed)
    indices[0] = rng.integers(0, m)
    nearest_sq = np.sum((p - p[indices[0]]) ** 2, axis=1)
    for k in range(1, n):
        indices[k] = int(np.argmax(nearest_sq))
        np.minimum(nearest_sq, np.sum((p - p[indices[k]]) ** 2, axis=1), out=nearest_sq)
    return p[indices], indices
