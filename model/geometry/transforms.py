"""Rotations and rigid transforms.

The rotation functions are written in torch, batched over any leading
dimensions, differentiable, and work in float32 or float64. Each also accepts
a numpy array and then returns a numpy array (computed in float64 unless the
input is float32).

Conventions
-----------
- Rotation matrices act on column vectors: ``x_new = R @ x``.
- Axis-angle: ``(..., 3)`` vector ``angle * unit_axis``, angle in radians.
- Quaternions: ``(..., 4)`` scalar first, ``(w, x, y, z)``.
- 6D rotation (Zhou et al., CVPR 2019): the first two *columns* of R,
  concatenated: ``(R[:, 0], R[:, 1])``.
- Cameras (:func:`look_at`): OpenCV, x right, y down, z forward.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
import torch

__all__ = [
    "axis_angle_to_matrix",
    "axis_angle_to_quaternion",
    "look_at",
    "matrix_to_axis_angle",
    "matrix_to_quaternion",
    "matrix_to_rot6d",
    "quaternion_to_axis_angle",
    "quaternion_to_matrix",
    "random_rotations",
    "rigid_transform",
    "rot6d_to_matrix",
]

Array = TypeVar("Array", torch.Tensor, np.ndarray)

# Below this angle (radians) the Rodrigues coefficients use their Taylor
# series: the closed forms divide by the angle, whose gradient is infinite
# at 0. The truncation error at 1e-2 is < 1e-16 relative.
_SMALL_ANGLE = 1e-2


def _numpy_in_numpy_out(fn: Callable[..., torch.Tensor]) -> Callable[..., Any]:
    """Let a torch function take and return numpy arrays too."""

    @functools.wraps(fn)
    def wrapper(x: Any, *args: Any, **kwargs: Any) -> Any:
        if isinstance(x, torch.Tensor):
            return fn(x, *args, **kwargs)
        array = np.asarray(x)
        dtype = torch.float32 if array.dtype == np.float32 else torch.float64
        return fn(torch.as_tensor(array, dtype=dtype), *args, **kwargs).numpy()

    return wrapper


def _check_last(x: torch.Tensor, size: int, name: str) -> None:
    if x.shape[-1:] != (size,):
        raise ValueError(f"{name} must have shape (..., {size}), got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got {x.dtype}")


def _check_matrix(x: torch.Tensor) -> None:
    if x.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices must have shape (..., 3, 3), got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"rotation matrices must be floating point, got {x.dtype}")


def _skew(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) cross-product matrix ``[v]_x``."""
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack(
        [zero, -z, y, z, zero, -x, -y, x, zero], dim=-1
    ).reshape(*v.shape[:-1], 3, 3)


def _angle_and_safe(axis_angle: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Angle squared, a boolean small-angle mask and an angle safe to divide by."""
    theta_sq = (axis_angle * axis_angle).sum(-1)
    small = theta_sq < _SMALL_ANGLE**2
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta_sq), theta_sq))
    return theta_sq, small, theta


@_numpy_in_numpy_out
def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula, stable and differentiable at angle 0.

    Parameters
    ----------
    axis_angle : (..., 3) float, radians

    Returns
    -------
    (..., 3, 3) rotation matrices
    """
    _check_last(axis_angle, 3, "axis_angle")
    theta_sq, small, theta = _angle_and_safe(axis_angle)
    # R = I + A [v]x + B [v]x^2 with A = sin(t)/t, B = (1 - cos t)/t^2
    # (B written as 2 sin^2(t/2)/t^2 to avoid cancellation).
    a = torch.where(small, 1.0 - theta_sq / 6.0 + theta_sq**2 / 120.0, torch.sin(theta) / theta)
    half_sin = torch.sin(theta / 2.0)
    b = torch.where(
        small, 0.5 - theta_sq / 24.0 + theta_sq**2 / 720.0, 2.0 * half_sin**2 / theta**2
    )
    k = _skew(axis_angle)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


@_numpy_in_numpy_out
def axis_angle_to_quaternion(axis_angle: torch.Tensor) -> torch.Tensor:
    """Axis-angle (..., 3) radians -> unit quaternion (..., 4) ``(w, x, y, z)``."""
    _check_last(axis_angle, 3, "axis_angle")
    theta_sq, small, theta = _angle_and_safe(axis_angle)
    # sin(t/2)/t, Taylor: 1/2 - t^2/48 + t^4/3840
    ratio = torch.where(
        small, 0.5 - theta_sq / 48.0 + theta_sq**2 / 3840.0, torch.sin(theta / 2.0) / theta
    )
    w = torch.where(small, 1.0 - theta_sq / 8.0 + theta_sq**2 / 384.0, torch.cos(theta / 2.0))
    return torch.cat([w[..., None], axis_angle * ratio[..., None]], dim=-1)


@_numpy_in_numpy_out
def quaternion_to_matrix(quaternion: torch.Tensor) -> torch.Tensor:
    """Quaternion (..., 4) ``(w, x, y, z)`` -> rotation (..., 3, 3).

    The quaternion need not be unit length; it is normalised first.
    """
    _check_last(quaternion, 4, "quaternion")
    q = quaternion / torch.linalg.vector_norm(quaternion, dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


@_numpy_in_numpy_out
def matrix_to_quaternion(matrix: torch.Tensor) -> torch.Tensor:
    """Rotation (..., 3, 3) -> unit quaternion (..., 4) ``(w, x, y, z)``, w >= 0.

    Shepperd's method: of the four algebraically equal candidates, use the one
    with the largest denominator, so it is accurate for every angle
    including pi.
    """
    _check_matrix(matrix)
    m = matrix
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # 4 * (w^2, x^2, y^2, z^2)
    four_sq = torch.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22],
        dim=-1,
    )
    root = torch.sqrt(torch.clamp(four_sq, min=1e-12))  # 2 * |component|
    r21, r12 = m[..., 2, 1], m[..., 1, 2]
    r02, r20 = m[..., 0, 2], m[..., 2, 0]
    r10, r01 = m[..., 1, 0], m[..., 0, 1]
    # Row c: the quaternion computed from the candidate whose component c is
    # largest, each entry times 4 * q_c.
    candidates = torch.stack(
        [
            torch.stack([four_sq[..., 0], r21 - r12, r02 - r20, r10 - r01], dim=-1),
            torch.stack([r21 - r12, four_sq[..., 1], r10 + r01, r02 + r20], dim=-1),
            torch.stack([r02 - r20, r10 + r01, four_sq[..., 2], r21 + r12], dim=-1),
            torch.stack([r10 - r01, r20 + r02, r21 + r12, four_sq[..., 3]], dim=-1),
        ],
        dim=-2,
    ) / (2.0 * root[..., None])
    best = torch.argmax(four_sq, dim=-1)
    q = torch.gather(candidates, -2, best[..., None, None].expand(*best.shape, 1, 4))[..., 0, :]
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


@_numpy_in_numpy_out
def quaternion_to_axis_angle(quaternion: torch.Tensor) -> torch.Tensor:
    """Quaternion (..., 4) ``(w, x, y, z)`` -> axis-angle (..., 3), angle in [0, pi]."""
    _check_last(quaternion, 4, "quaternion")
    q = quaternion / torch.linalg.vector_norm(quaternion, dim=-1, keepdim=True)
    q = torch.where(q[..., :1] < 0, -q, q)
    w, xyz = q[..., 0], q[..., 1:]
    sin_half = torch.linalg.vector_norm(xyz, dim=-1)
    angle = 2.0 * torch.atan2(sin_half, w)
    small = angle < _SMALL_ANGLE
    safe_angle = torch.where(small, torch.ones_like(angle), angle)
    # angle / sin(angle/2); Taylor: 2 + angle^2/12 + 7 angle^4/2880
    factor = torch.where(
        small,
        2.0 + angle**2 / 12.0 + 7.0 * angle**4 / 2880.0,
        safe_angle / torch.sin(safe_angle / 2.0),
    )
    return xyz * factor[..., None]


@_numpy_in_numpy_out
def matrix_to_axis_angle(matrix: torch.Tensor) -> torch.Tensor:
    """Rotation (..., 3, 3) -> axis-angle (..., 3) radians, angle in [0, pi].

    Goes through :func:`matrix_to_quaternion`, so it is robust near 0 and
    near pi (at exactly pi, ``v`` and ``-v`` are the same rotation; either
    may be returned).
    """
    return quaternion_to_axis_angle(matrix_to_quaternion(matrix))


@_numpy_in_numpy_out
def matrix_to_rot6d(matrix: torch.Tensor) -> torch.Tensor:
    """Rotation (..., 3, 3) -> 6D representation (..., 6): first two columns."""
    _check_matrix(matrix)
    return torch.cat([matrix[..., :, 0], matrix[..., :, 1]], dim=-1)


@_numpy_in_numpy_out
def rot6d_to_matrix(rot6d: torch.Tensor) -> torch.Tensor:
    """6D representation (..., 6) -> rotation (..., 3, 3) by Gram-Schmidt.

    Parameters
    ----------
    rot6d : (..., 6) float
        Two 3-vectors ``a1, a2`` (any length, not parallel).

    Returns
    -------
    (..., 3, 3) with columns ``b1 = a1/|a1|``, ``b2`` = unit part of ``a2``
    orthogonal to ``b1``, ``b3 = b1 x b2``.
    """
    _check_last(rot6d, 6, "rot6d")
    a1, a2 = rot6d[..., :3], rot6d[..., 3:]
    b1 = torch.nn.functional.normalize(a1, dim=-1)
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def random_rotations(n: int, seed: int) -> np.ndarray:
    """Rotations drawn uniformly (Haar measure) on SO(3).

    Normalised 4D Gaussians are uniform on the unit quaternion sphere, which
    double-covers SO(3) uniformly.

    Parameters
    ----------
    n : int
    seed : int

    Returns
    -------
    (n, 3, 3) float64
    """
    if isinstance(n, bool) or int(n) != n or n < 0:
        raise ValueError(f"n must be a non-negative integer, got {n!r}")
    rng = np.random.default_rng(seed)
    q = rng.standard_normal((int(n), 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return quaternion_to_matrix(q)


def look_at(
    eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)
) -> np.ndarray:
    """World-to-camera extrinsics for a camera at ``eye`` looking at ``target``.

    OpenCV convention: camera x right, y down, z forward (towards target).

    Parameters
    ----------
    eye, target : (3,) float, metres, world frame
    up : (3,) float
        World direction that should appear up in the image (-y in camera).

    Returns
    -------
    (4, 4) float64 ``T`` with ``x_cam = T[:3, :3] @ x_world + T[:3, 3]``.
    """
    eye_v = np.asarray(eye, dtype=np.float64).reshape(-1)
    target_v = np.asarray(target, dtype=np.float64).reshape(-1)
    up_v = np.asarray(up, dtype=np.float64).reshape(-1)
    for name, vec in (("eye", eye_v), ("target", target_v), ("up", up_v)):
        if vec.shape != (3,) or not np.all(np.isfinite(vec)):
            raise ValueError(f"{name} must be a finite (3,) vector, got {vec}")
    forward = target_v - eye_v
    if np.linalg.norm(forward) == 0.0:
        raise ValueError("eye and target coincide")
    z = forward / np.linalg.norm(forward)
    x = np.cross(z, up_v)
    if np.linalg.norm(x) < 1e-9 * max(np.linalg.norm(up_v), 1e-300):
        raise ValueError("up is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    extrinsics = np.eye(4)
    extrinsics[:3, :3] = np.stack([x, y, z])
    extrinsics[:3, 3] = -extrinsics[:3, :3] @ eye_v
    return extrinsics


def rigid_transform(points: Array, rotation: Array, translation: Array) -> Array:
    """Apply ``x -> R x + t`` to row-vector points.

    Parameters
    ----------
    points : (..., n, 3) tensor or array, metres
    rotation : (..., 3, 3), broadcastable against points' leading dims
    translation : (..., 3), metres

    Returns
    -------
    (..., n, 3), same type as ``points``.
    """
    if points.shape[-1] != 3 or rotation.shape[-2:] != (3, 3) or translation.shape[-1] != 3:
        raise ValueError(
            "expected points (..., n, 3), rotation (..., 3, 3), translation (..., 3); got "
            f"{tuple(points.shape)}, {tuple(rotation.shape)}, {tuple(translation.shape)}"
        )
    if isinstance(points, torch.Tensor):
        return points @ rotation.transpose(-1, -2) + translation[..., None, :]
    return points @ np.swapaxes(rotation, -1, -2) + np.asarray(translation)[..., None, :]
