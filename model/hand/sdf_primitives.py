"""Analytic signed-distance primitives used to *build* the open hand asset.

These are exact (or near-exact) SDFs in metres, evaluated with numpy on
``(n, 3)`` point arrays; negative inside. They are only used at asset build
time (``model.hand.build_open_hand``), never at inference.
"""

from __future__ import annotations

import numpy as np

Array = np.ndarray


def round_cone(p: Array, a: Array, b: Array, ra: float, rb: float) -> Array:
    """Exact SDF of a round cone (capsule with end radii ``ra`` at ``a`` and ``rb`` at ``b``).

    Parameters
    ----------
    p : (n, 3) float, metres
    a, b : (3,) float, end centres, metres
    ra, rb : float, end radii, metres
    """
    ba = b - a
    l2 = float(ba @ ba)
    rr = ra - rb
    a2 = l2 - rr * rr
    il2 = 1.0 / l2
    pa = p - a
    y = pa @ ba
    z = y - l2
    xv = pa * l2 - y[:, None] * ba
    x2 = np.einsum("ij,ij->i", xv, xv)
    y2 = y * y * l2
    z2 = z * z * l2
    k = np.sign(rr) * rr * rr * x2
    out = np.empty(len(p))
    m1 = np.sign(z) * a2 * z2 > k
    m2 = np.sign(y) * a2 * y2 < k
    out[m1] = np.sqrt(x2[m1] + z2[m1]) * il2 - rb
    out[m2 & ~m1] = np.sqrt(x2[m2 & ~m1] + y2[m2 & ~m1]) * il2 - ra
    rest = ~(m1 | m2)
    out[rest] = (np.sqrt(x2[rest] * a2 * il2) + y[rest] * rr) * il2 - ra
    return out


def round_box(p: Array, centre: Array, half_extents: Array, radius: float) -> Array:
    """Exact SDF of an axis-aligned box with rounded edges (``radius``, metres)."""
    q = np.abs(p - centre) - (np.asarray(half_extents) - radius)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return outside + inside - radius


def sphere(p: Array, centre: Array, radius: float) -> Array:
    """Exact SDF of a sphere."""
    return np.linalg.norm(p - centre, axis=1) - radius


def smooth_min(a: Array, b: Array, k: float) -> Array:
    """Polynomial smooth minimum (smooth union) with blend radius ``k`` (metres)."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25
