"""Rotations, cameras, rigid transforms; plus units and the GF frame."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model.geometry import frames, units
from model.geometry.transforms import (
    axis_angle_to_matrix,
    axis_angle_to_quaternion,
    look_at,
    matrix_to_axis_angle,
    matrix_to_quaternion,
    matrix_to_rot6d,
    quaternion_to_matrix,
    random_rotations,
    rigid_transform,
    rot6d_to_matrix,
)


def random_axis_angles(n: int, seed: int) -> torch.Tensor:
    """Axes uniform on the sphere, angles spanning 0..pi with extra mass at both ends."""
    rng = np.random.default_rng(seed)
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate(
        [
            rng.uniform(0, np.pi, n - 4 * (n // 8)),
            10.0 ** rng.uniform(-9, -2, n // 8),  # near 0
            np.pi - 10.0 ** rng.uniform(-9, -2, n // 8),  # near pi
            np.zeros(n // 8),
            np.full(n // 8, np.pi),
        ]
    )
    return torch.tensor(axes * angles[:, None], dtype=torch.float64)


def rodrigues_reference(aa: np.ndarray) -> np.ndarray:
    theta = np.linalg.norm(aa)
    if theta == 0:
        return np.eye(3)
    k = aa / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def assert_rotations(r: torch.Tensor, atol: float) -> None:
    eye = torch.eye(3, dtype=r.dtype).expand_as(r)
    assert torch.allclose(r.transpose(-1, -2) @ r, eye, atol=atol)
    assert torch.allclose(torch.linalg.det(r), torch.ones(r.shape[:-2], dtype=r.dtype), atol=atol)


def test_axis_angle_to_matrix_matches_rodrigues_and_is_orthonormal():
    aa = random_axis_angles(400, seed=0)
    r = axis_angle_to_matrix(aa)
    assert r.shape == (400, 3, 3)
    assert_rotations(r, 1e-12)
    ref = np.stack([rodrigues_reference(x) for x in aa.numpy()])
    np.testing.assert_allclose(r.numpy(), ref, atol=1e-14)
    # Batched over extra leading dims, float32 too.
    r32 = axis_angle_to_matrix(aa.float().reshape(20, 20, 3))
    assert r32.dtype == torch.float32 and r32.shape == (20, 20, 3, 3)
    np.testing.assert_allclose(r32.reshape(400, 3, 3).numpy(), ref, atol=2e-6)


def test_matrix_axis_angle_round_trip_near_zero_and_pi():
    aa = random_axis_angles(400, seed=1)
    r = axis_angle_to_matrix(aa)
    back = matrix_to_axis_angle(r)
    angle = torch.linalg.vector_norm(back, dim=-1)
    assert float(angle.max()) <= np.pi + 1e-12
    np.testing.assert_allclose(axis_angle_to_matrix(back).numpy(), r.numpy(), atol=1e-12)
    # Away from pi the axis-angle itself comes back; at pi only up to sign.
    away = torch.linalg.vector_norm(aa, dim=-1) < np.pi - 1e-3
    np.testing.assert_allclose(back[away].numpy(), aa[away].numpy(), atol=1e-12)
    near_pi = ~away
    err = torch.minimum((back - aa).norm(dim=-1), (back + aa).norm(dim=-1))[near_pi]
    assert float(err.max()) < 1e-7
    # float32 round trip.
    r32 = r.float()
    np.testing.assert_allclose(
        axis_angle_to_matrix(matrix_to_axis_angle(r32)).numpy(), r32.numpy(), atol=1e-5
    )


def test_gradients_are_finite_and_correct_at_zero():
    zero = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(axis_angle_to_matrix, (zero,))
    assert torch.autograd.gradcheck(axis_angle_to_quaternion, (zero,))
    small = torch.full((2, 3), 1e-5, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(axis_angle_to_matrix, (small,), eps=1e-8)
    # d R / d v at 0 is the skew-symmetric generator: dR[1, 0]/dv_z = 1.
    r = axis_angle_to_matrix(zero[0])
    (grad,) = torch.autograd.grad(r[1, 0], zero)
    np.testing.assert_allclose(grad[0].numpy(), [0.0, 0.0, 1.0], atol=1e-12)
    # matrix -> axis-angle -> matrix has an identity Jacobian near 0.
    x = torch.tensor([1e-4, -2e-4, 3e-4], dtype=torch.float64, requires_grad=True)
    jac = torch.autograd.functional.jacobian(
        lambda v: matrix_to_axis_angle(axis_angle_to_matrix(v)), x
    )
    np.testing.assert_allclose(jac.numpy(), np.eye(3), atol=1e-8)
    # And finite at the identity and at pi.
    for start in (torch.zeros(3), torch.tensor([np.pi - 1e-6, 0.0, 0.0])):
        v = start.double().requires_grad_(True)
        matrix_to_axis_angle(axis_angle_to_matrix(v)).sum().backward()
        assert torch.isfinite(v.grad).all()


def test_quaternions_and_rot6d():
    aa = random_axis_angles(200, seed=2)
    r = axis_angle_to_matrix(aa)
    q = axis_angle_to_quaternion(aa)
    np.testing.assert_allclose(q.norm(dim=-1).numpy(), 1.0, atol=1e-14)
    np.testing.assert_allclose(quaternion_to_matrix(q).numpy(), r.numpy(), atol=1e-12)
    q_back = matrix_to_quaternion(r)
    assert float(q_back[:, 0].min()) >= 0.0
    np.testing.assert_allclose(quaternion_to_matrix(q_back).numpy(), r.numpy(), atol=1e-12)
    # Same rotation: q and q_back equal up to sign.
    dots = (q * q_back).sum(-1).abs()
    np.testing.assert_allclose(dots.numpy(), 1.0, atol=1e-12)
    six = matrix_to_rot6d(r)
    assert six.shape == (200, 6)
    np.testing.assert_allclose(rot6d_to_matrix(six).numpy(), r.numpy(), atol=1e-12)
    # Gram-Schmidt turns any non-degenerate 6-vector into a rotation.
    noisy = rot6d_to_matrix(torch.randn(50, 6, generator=torch.Generator().manual_seed(0),
                                        dtype=torch.float64))
    assert_rotations(noisy, 1e-12)


def test_numpy_inputs_return_numpy():
    aa = np.array([[0.1, 0.2, 0.3]])
    r = axis_angle_to_matrix(aa)
    assert isinstance(r, np.ndarray) and r.dtype == np.float64
    np.testing.assert_allclose(r[0], rodrigues_reference(aa[0]), atol=1e-15)
    assert axis_angle_to_matrix(aa.astype(np.float32)).dtype == np.float32
    np.testing.assert_allclose(matrix_to_axis_angle(r), aa, atol=1e-14)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        axis_angle_to_matrix(np.zeros((2, 4)))


def test_random_rotations_uniform_and_deterministic():
    rots = random_rotations(20000, seed=0)
    assert rots.shape == (20000, 3, 3) and rots.dtype == np.float64
    assert_rotations(torch.as_tensor(rots), 1e-12)
    np.testing.assert_array_equal(rots, random_rotations(20000, seed=0))
    # Haar measure: E[R] = 0 and E[R_ij^2] = 1/3 (std of the mean ~ 0.004).
    np.testing.assert_allclose(rots.mean(axis=0), 0.0, atol=0.02)
    np.testing.assert_allclose((rots**2).mean(axis=0), 1 / 3, atol=0.02)
    # Rotation angle density (1 - cos t) / pi: P(t < pi/2) = 1/2 - 1/pi.
    angle = np.arccos(np.clip((np.trace(rots, axis1=1, axis2=2) - 1) / 2, -1, 1))
    assert np.mean(angle < np.pi / 2) == pytest.approx(0.5 - 1 / np.pi, abs=0.015)


def test_look_at_opencv_convention():
    eye = np.array([0.5, 0.0, 0.0])
    extrinsics = look_at(eye, np.zeros(3), up=(0.0, 0.0, 1.0))
    rotation, t = extrinsics[:3, :3], extrinsics[:3, 3]
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(extrinsics[3], [0, 0, 0, 1])

    def project(x: np.ndarray) -> np.ndarray:
        return rotation @ x + t

    np.testing.assert_allclose(project(eye), 0.0, atol=1e-15)
    np.testing.assert_allclose(project(np.zeros(3)), [0, 0, 0.5], atol=1e-15)  # z forward
    assert project(np.array([0.0, 0.0, 0.1]))[1] < 0  # world up -> image up (y down)
    # Looking along -x with z up, right = forward x up = world +y -> camera +x.
    np.testing.assert_allclose(project(np.array([0.0, 0.1, 0.0])), [0.1, 0, 0.5], atol=1e-15)
    with pytest.raises(ValueError, match="parallel"):
        look_at(np.array([0.0, 0.0, 1.0]), np.zeros(3), up=(0.0, 0.0, 1.0))


def test_rigid_transform_torch_and_numpy():
    rot = random_rotations(2, seed=3)
    t = np.array([[0.1, 0.2, 0.3], [-0.1, 0.0, 0.05]])
    points = np.random.default_rng(4).normal(size=(2, 7, 3))
    out = rigid_transform(points, rot, t)
    expected = np.einsum("bij,bnj->bni", rot, points) + t[:, None]
    np.testing.assert_allclose(out, expected, atol=1e-15)
    out_t = rigid_transform(torch.as_tensor(points), torch.as_tensor(rot), torch.as_tensor(t))
    np.testing.assert_allclose(out_t.numpy(), expected, atol=1e-15)
    # Distances are preserved.
    d0 = np.linalg.norm(points[0, 0] - points[0, 1])
    assert np.linalg.norm(out[0, 0] - out[0, 1]) == pytest.approx(d0)


def test_units():
    assert units.UNITS == {"m": 1.0, "cm": 0.01, "mm": 0.001}
    assert units.to_metres(25.0, "cm") == pytest.approx(0.25)
    assert units.to_metres(5.0, "mm") == pytest.approx(0.005)
    np.testing.assert_allclose(units.from_metres(np.array([0.01, 1.0]), "mm"), [10.0, 1000.0])
    assert units.m_to_cm(0.0056) == pytest.approx(0.56)
    assert units.m2_to_cm2(0.419e-4) == pytest.approx(0.419)
    assert units.m3_to_cm3(6.05e-6) == pytest.approx(6.05)
    with pytest.raises(ValueError, match="'m', 'cm', 'mm'"):
        units.to_metres(1.0, "inch")


def test_gf_frame():
    assert frames.GF_SCALE == 3.0 and frames.CLAMP_DELTA_M == 0.01
    assert frames.CLAMP_DELTA_GF == pytest.approx(0.03)
    # A +-0.33 m scene fits in the unit cube.
    assert abs(frames.to_gf_frame(0.33)) <= 1.0
    points = torch.tensor([[0.1, -0.2, 0.05]])
    np.testing.assert_allclose(frames.from_gf_frame(frames.to_gf_frame(points)).numpy(),
                               points.numpy())
    assert frames.sdf_to_gf(0.01) == pytest.approx(0.03)
    assert frames.sdf_from_gf(np.array([0.03]))[0] == pytest.approx(0.01)
