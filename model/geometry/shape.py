"""Rotation-invariant shape descriptors and principal axes of object point clouds.

The grasp bank (``training/expost.py``, :meth:`model.pipeline.generator.Generator.draw_latent`)
finds training objects like the caller's by :func:`shape_descriptor` and carries their
grasps over with the rotation between the two clouds' principal axes
(:func:`principal_axes`, :data:`AXIS_FLIPS`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["AXIS_FLIPS", "DESCRIPTOR_DIM", "principal_axes", "shape_descriptor"]

#: Radial quantiles of the descriptor (besides the three principal extents).
RADIAL_QUANTILES = (0.1, 0.25, 0.5, 0.75, 0.9, 1.0)
DESCRIPTOR_DIM = 3 + len(RADIAL_QUANTILES)

#: The four proper sign flips of a right-handed principal frame; principal axes are only
#: defined up to these, so an alignment tries all of them.
AXIS_FLIPS: NDArray[np.float64] = np.array([np.diag(d) for d in
                                            ((1, 1, 1), (-1, -1, 1), (-1, 1, -1), (1, -1, -1))],
                                           dtype=np.float64)


def principal_axes(points: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Principal axes of a cloud about its centroid.

    Parameters
    ----------
    points : (N, 3) any length unit

    Returns
    -------
    axes : (3, 3) columns = unit axes, largest spread first, right-handed (det +1)
    spreads : (3,) standard deviations along them, descending (input units)
    """
    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 4:
        raise ValueError(f"points must be (N >= 4, 3), got {pts.shape}")
    centred = pts - pts.mean(0)
    values, vectors = np.linalg.eigh(centred.T @ centred / len(pts))
    order = np.argsort(values)[::-1]
    axes = vectors[:, order]
    if np.linalg.det(axes) < 0:
        axes[:, 2] = -axes[:, 2]
    return axes, np.sqrt(np.maximum(values[order], 0.0))


def shape_descriptor(points: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A rotation- and translation-invariant descriptor of an object cloud, and its axes.

    Parameters
    ----------
    points : (N, 3) metres, surface samples

    Returns
    -------
    descriptor : (DESCRIPTOR_DIM,) metres: the three principal standard deviations, then
        quantiles :data:`RADIAL_QUANTILES` of the points' distances to the centroid
    axes : (3, 3) :func:`principal_axes`
    """
    pts = np.asarray(points, np.float64)
    axes, spreads = principal_axes(pts)
    radial = np.linalg.norm(pts - pts.mean(0), axis=1)
    return np.concatenate([spreads, np.quantile(radial, RADIAL_QUANTILES)]), axes
