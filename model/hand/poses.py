"""Named hand poses as anatomical joint components, and their conversion to MANO axis-angle.

A pose is written as ``comps`` (15, 3): for each finger joint (MANO order
1..15: index, middle, little, ring, thumb; three joints each, base to tip) its
rotation in radians about the joint's *flexion*, *abduction* and *twist* axes
(the rows of the hand model's ``joint_axes``, rest frame). Positive flexion
curls a segment towards the palm (the thumb: across the palm). The MANO
``hand_pose`` (45,) is then ``sum_k comps[j, k] * joint_axes[j, k]`` per joint.

The named poses below are data tuned on the bundled open hand (``pinch`` and
``tripod`` were optimised so the fingertip keypoints are 1.1 cm and
1.3 / 1.6 cm apart without self-intersection); on MANO, whose file has no
``joint_axes``, pass the open hand's axes explicitly.
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Any

import numpy as np

FLEXION, ABDUCTION, TWIST = 0, 1, 2
# First joint (0-based row of ``comps``) of each chain in MANO order.
CHAIN_ROWS = {"index": 0, "middle": 3, "little": 6, "ring": 9, "thumb": 12}


def _comps(rows: dict[str, list[tuple[float, float, float]]]) -> np.ndarray:
    out = np.zeros((15, 3))
    for chain, joints in rows.items():
        out[CHAIN_ROWS[chain] : CHAIN_ROWS[chain] + 3] = joints
    out.setflags(write=False)
    return out


_FLAT = _comps({})
# Fingers curled into the palm, thumb over them (no self-intersection on the open hand).
_FIST = _comps({
    "index": [(1.30, 0.0, 0.0), (1.60, 0.0, 0.0), (0.80, 0.0, 0.0)],
    "middle": [(1.30, 0.0, 0.0), (1.60, 0.0, 0.0), (0.80, 0.0, 0.0)],
    "ring": [(1.30, 0.0, 0.0), (1.60, 0.0, 0.0), (0.80, 0.0, 0.0)],
    "little": [(1.30, 0.0, 0.0), (1.60, 0.0, 0.0), (0.80, 0.0, 0.0)],
    "thumb": [(0.50, 0.30, 0.30), (0.40, 0.0, 0.0), (0.50, 0.0, 0.0)],
})
# Optimised (Adam on the thumb and index components, clipped to the limits) for a
# 1.1 cm thumb-tip to index-tip distance; the other fingers slightly curled.
_PINCH = _comps({
    "index": [(0.723, -0.180, 0.0), (0.922, 0.0, 0.0), (0.646, 0.0, 0.0)],
    "middle": [(0.30, 0.0, 0.0), (0.30, 0.0, 0.0), (0.20, 0.0, 0.0)],
    "ring": [(0.30, 0.0, 0.0), (0.30, 0.0, 0.0), (0.20, 0.0, 0.0)],
    "little": [(0.30, 0.0, 0.0), (0.30, 0.0, 0.0), (0.20, 0.0, 0.0)],
    "thumb": [(0.544, -0.011, 0.257), (0.203, 0.115, -0.097), (0.184, -0.080, -0.120)],
})
# Optimised for thumb-index 1.3 cm, thumb-middle 1.6 cm, index-middle 2.2 cm.
_TRIPOD = _comps({
    "index": [(0.735, -0.041, 0.0), (0.939, 0.0, 0.0), (0.662, 0.0, 0.0)],
    "middle": [(0.701, 0.0, 0.0), (0.899, 0.0, 0.0), (0.629, 0.0, 0.0)],
    "ring": [(0.30, 0.0, 0.0), (0.30, 0.0, 0.0), (0.20, 0.0, 0.0)],
    "little": [(0.30, 0.0, 0.0), (0.30, 0.0, 0.0), (0.20, 0.0, 0.0)],
    "thumb": [(0.594, -0.064, 0.264), (0.235, 0.044, -0.065), (0.213, -0.080, -0.120)],
})
# A resting hand: curl grows from the index to the little finger.
_RELAXED = _comps({
    "index": [(0.20, 0.0, 0.0), (0.35, 0.0, 0.0), (0.20, 0.0, 0.0)],
    "middle": [(0.25, 0.0, 0.0), (0.40, 0.0, 0.0), (0.22, 0.0, 0.0)],
    "ring": [(0.30, 0.0, 0.0), (0.45, 0.0, 0.0), (0.25, 0.0, 0.0)],
    "little": [(0.35, 0.0, 0.0), (0.50, 0.0, 0.0), (0.28, 0.0, 0.0)],
    "thumb": [(0.25, 0.0, 0.10), (0.15, 0.0, 0.0), (0.15, 0.0, 0.0)],
})

NAMED_POSES: MappingProxyType[str, np.ndarray] = MappingProxyType({
    "flat": _FLAT,
    "fist": _FIST,
    "pinch": _PINCH,
    "tripod": _TRIPOD,
    "relaxed": _RELAXED,
})


def _axes_of(hand_or_axes: Any) -> np.ndarray:
    axes = getattr(hand_or_axes, "joint_axes", hand_or_axes)
    if axes is None:
        raise ValueError("this hand model has no joint_axes (e.g. MANO); pass the open hand's "
                         "joint_axes (15, 3, 3) explicitly")
    axes = np.asarray(axes, dtype=np.float64)
    if axes.shape != (15, 3, 3):
        raise ValueError(f"joint_axes must be (15, 3, 3), got {axes.shape}")
    return axes


def pose_from_components(hand_or_axes: Any, comps: np.ndarray) -> np.ndarray:
    """MANO ``hand_pose`` axis-angle from anatomical joint components.

    Parameters
    ----------
    hand_or_axes : HandModel or (15, 3, 3) float
        A hand model with ``joint_axes`` or the axes themselves (rows: flexion,
        abduction, twist unit axes per joint, rest frame).
    comps : (..., 15, 3) float, radians

    Returns
    -------
    (..., 45) float64 axis-angle, joint-major (MANO ``hand_pose`` layout)
    """
    axes = _axes_of(hand_or_axes)
    comps = np.asarray(comps, dtype=np.float64)
    if comps.shape[-2:] != (15, 3):
        raise ValueError(f"comps must be (..., 15, 3), got {comps.shape}")
    pose = np.einsum("jki,...jk->...ji", axes, comps)
    return pose.reshape(*comps.shape[:-2], 45)


def clip_to_limits(comps: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """Clip components (..., 15, 3) to ``limits`` (15, 3, 2) ``[min, max]`` radians."""
    comps = np.asarray(comps, dtype=np.float64)
    limits = np.asarray(limits, dtype=np.float64)
    if limits.shape != (15, 3, 2):
        raise ValueError(f"limits must be (15, 3, 2), got {limits.shape}")
    return np.clip(comps, limits[..., 0], limits[..., 1])


def named_pose(name: str, hand_or_axes: Any) -> np.ndarray:
    """The (45,) axis-angle ``hand_pose`` of one of :data:`NAMED_POSES`."""
    if name not in NAMED_POSES:
        raise KeyError(f"unknown pose '{name}'; known: {sorted(NAMED_POSES)}")
    return pose_from_components(hand_or_axes, NAMED_POSES[name])
