"""The bundled open hand: a closed manifold of human size with clean 90-degree flexion."""

from __future__ import annotations

import numpy as np
import pytest
import torch

trimesh = pytest.importorskip("trimesh")

from scipy.spatial import cKDTree  # noqa: E402

from model.geometry.intersections import self_intersecting_faces  # noqa: E402
from model.geometry.voxels import voxelize_solid  # noqa: E402
from model.hand import load_hand_model  # noqa: E402
from model.hand.build_open_hand import CHAINS  # noqa: E402

# Joint j (1..15) -> part label of its finger.
JOINT_PART = {a + k: part for a, _, part in CHAINS for k in range(3)}
CMC = 13


@pytest.fixture(scope="module")
def hand():
    return load_hand_model(dtype=torch.float64)


@pytest.fixture(scope="module")
def rest(hand):
    v = hand.v_template.numpy()
    return v, hand.j_regressor.numpy() @ v


def _volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    tri = vertices[faces]
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


@pytest.fixture(scope="module")
def finger_volumes(hand, rest):
    """Voxel volume (1 mm) of the rest solid per part, by the part of the nearest vertex (m³)."""
    v, _ = rest
    grid = voxelize_solid(v, hand.faces, 0.001)
    _, nearest = cKDTree(v).query(grid.centres())
    return np.bincount(hand.vertex_parts[nearest], minlength=6) * grid.pitch**3


def test_rest_mesh_is_one_closed_manifold(hand, rest):
    v, _ = rest
    mesh = trimesh.Trimesh(v, hand.faces, process=False)
    assert 700 <= len(v) <= 3000
    assert mesh.is_watertight
    assert mesh.is_winding_consistent
    assert mesh.volume > 0
    assert len(mesh.split(only_watertight=False)) == 1
    assert len(self_intersecting_faces(v, hand.faces)) == 0


def test_rest_frame_and_sizes(hand, rest):
    v, joints = rest
    assert np.linalg.norm(joints[0]) < 0.005  # wrist joint at the origin
    middle_tip = v[hand.tip_vertex_ids[2]]
    assert middle_tip[0] == pytest.approx(v[:, 0].max())  # fingers along +x
    length = np.linalg.norm(middle_tip - joints[0])
    assert 0.18 <= length <= 0.19
    assert v[hand.tip_vertex_ids[0], 2] < -0.05  # thumb on -z
    rows = (hand.vertex_parts != 1) & (v[:, 0] > 0.06) & (v[:, 0] < 0.09)
    assert 0.08 <= np.ptp(v[rows, 2]) <= 0.09


def _section_diameter(hand, v, joints, j0, j1, part):
    """Mean of the section's width and thickness (m) half-way between joints j0 and j1."""
    mid = 0.5 * (joints[j0] + joints[j1])
    bone = (joints[j1] - joints[j0]) / np.linalg.norm(joints[j1] - joints[j0])
    mesh = trimesh.Trimesh(v, hand.faces, process=False)
    segments, face_ids = trimesh.intersections.mesh_plane(mesh, bone, mid, return_faces=True)
    points = segments[hand.face_parts[face_ids] == part].reshape(-1, 3)
    axes = hand.joint_axes[j0 - 1].astype(np.float64)
    return 0.5 * (np.ptp(points @ axes[0]) + np.ptp(points @ axes[1]))


@pytest.mark.parametrize("chain", range(4), ids=[c[1] for c in CHAINS[:4]])
def test_finger_thickness_at_mid_proximal_phalanx(hand, rest, chain):
    v, joints = rest
    a, _, part = CHAINS[chain]
    assert 0.015 <= _section_diameter(hand, v, joints, a, a + 1, part) <= 0.020


def test_thumb_thickness_at_mid_proximal_phalanx(hand, rest):
    """The thumb is thicker than the fingers (measured 2.07 cm, human ~2.0-2.3 cm)."""
    v, joints = rest
    assert 0.018 <= _section_diameter(hand, v, joints, 14, 15, 1) <= 0.024


def test_every_vertex_and_face_has_a_part(hand, rest):
    v, _ = rest
    assert hand.vertex_parts.shape == (len(v),)
    assert hand.face_parts.shape == (len(hand.faces),)
    assert hand.vertex_parts.min() >= 0 and hand.vertex_parts.max() <= 5
    assert hand.face_parts.min() >= 0 and hand.face_parts.max() <= 5
    assert np.all(np.bincount(hand.vertex_parts, minlength=6) > 0)
    assert np.all(np.bincount(hand.face_parts, minlength=6) > 0)
    # fingertip keypoints sit on their own finger (OpenPose order: thumb, index, middle, ring, little)
    assert hand.vertex_parts[hand.tip_vertex_ids].tolist() == [1, 2, 3, 4, 5]


@pytest.mark.parametrize("joint", list(range(1, 16)))
def test_ninety_degree_flexion_criterion(hand, rest, finger_volumes, joint):
    """At 90 deg flexion of one joint: no self-intersection, finger volume kept within 10 %.

    The thumb CMC (joint 13) flexes at most ``joint_limits[12, 0, 1]`` (1.1 rad, 63 deg)
    anatomically, so it is tested at that limit instead of 90 deg. The volume criterion
    is two-sided: |rest volume - bent volume| <= 10 % of that finger's voxel volume
    (a gain would hide a fold).
    """
    v, _ = rest
    angle = float(hand.joint_limits[12, 0, 1]) if joint == CMC else np.pi / 2
    pose = torch.zeros(1, 45, dtype=torch.float64)
    pose[0, 3 * (joint - 1) : 3 * joint] = torch.as_tensor(hand.joint_axes[joint - 1, 0] * angle)
    bent = hand(hand_pose=pose).vertices[0].numpy()
    assert len(self_intersecting_faces(bent, hand.faces)) == 0
    change = (_volume(v, hand.faces) - _volume(bent, hand.faces)) / finger_volumes[JOINT_PART[joint]]
    assert abs(change) <= 0.10


@pytest.mark.slow
def test_bundled_asset_is_what_the_script_builds(tmp_path):
    """Rebuilding into a temp dir reproduces every array of the bundled npz.

    The build starts from the pinned design mesh (MeshLab's remeshing depends on the
    heap layout; see ``test_fresh_remesh_matches_the_pinned_design_mesh``) and runs in a
    single-threaded subprocess so that BLAS reductions keep one order.
    """
    import os
    import subprocess
    import sys

    from model.hand.build_open_hand import ASSET_PATH

    built = tmp_path / "open_hand_right.npz"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "OPENBLAS_NUM_THREADS": "1"}
    code = ("import sys; from pathlib import Path; from model.hand.build_open_hand import main; "
            "main(Path(sys.argv[1]))")
    subprocess.run([sys.executable, "-c", code, str(built)], check=True, env=env, timeout=600)
    with np.load(built, allow_pickle=False) as new, np.load(ASSET_PATH, allow_pickle=False) as old:
        assert sorted(new.files) == sorted(old.files)
        for key in old.files:
            a, b = new[key], old[key]
            assert a.shape == b.shape and a.dtype == b.dtype, key
            if key == "hands_components":
                _assert_same_pca(a, b)
            elif np.issubdtype(b.dtype, np.floating):
                np.testing.assert_allclose(a, b, atol=1e-6, rtol=0, err_msg=key)
            else:
                assert np.array_equal(a, b), key


@pytest.mark.slow
def test_fresh_remesh_matches_the_pinned_design_mesh():
    """pymeshlab's remesh of the design SDF agrees with the pinned design mesh in shape.

    Its topology can differ by a vertex or two between processes (1,868 vs 1,869 seen
    with identical binaries and input), so this compares counts and surfaces.
    """
    pytest.importorskip("pymeshlab")
    from model.hand.build_open_hand import DESIGN_MESH_PATH, design_mesh, make_skeleton, mesh_design

    sk = make_skeleton()
    with np.load(DESIGN_MESH_PATH, allow_pickle=False) as pinned:
        v_pin, f_pin = pinned["vertices"], pinned["faces"]
    v_new, f_new = mesh_design(sk)
    assert abs(len(v_new) - len(v_pin)) <= 0.01 * len(v_pin)
    assert abs(len(f_new) - len(f_pin)) <= 0.01 * len(f_pin)
    assert trimesh.Trimesh(v_new, f_new, process=False).is_watertight
    # Same surface: vertices of each mesh lie on the other mesh (5.2 mm edges: where the
    # topologies differ, a vertex can sit up to a chord's sag plus a flip away, ~1 mm).
    pin_mesh = trimesh.Trimesh(v_pin, f_pin, process=False)
    new_mesh = trimesh.Trimesh(v_new, f_new, process=False)
    _, d1, _ = trimesh.proximity.closest_point(pin_mesh, v_new)
    _, d2, _ = trimesh.proximity.closest_point(new_mesh, v_pin)
    assert max(d1.max(), d2.max()) < 2e-3
    assert max(d1.mean(), d2.mean()) < 2e-4
    # The bundled rest mesh is the pinned design mesh projected onto the design surface.
    v_proj, f_proj = design_mesh(sk)
    hand = load_hand_model(dtype=torch.float64)
    assert np.array_equal(f_proj, hand.faces)
    np.testing.assert_allclose(v_proj, hand.v_template.numpy(), atol=1e-6, rtol=0)


NULL_POSE_DIRECTIONS = 4
"""The sampled grasp poses never move two of the thumb's axes at each of its two outer
joints (``sample_grasp_poses``): 4 directions of zero variance, the last 4 PCA rows."""


def _assert_same_pca(a: np.ndarray, b: np.ndarray) -> None:
    """PCA rows with variance agree one by one; the zero-variance rows have no preferred
    basis (LAPACK picks one per CPU: on an AVX2 AMD EPYC rows 41-44 came out rotated
    against the Intel build), so there only the subspace they span must agree."""
    k = len(b) - NULL_POSE_DIRECTIONS
    np.testing.assert_allclose(a[:k], b[:k], atol=1e-6, rtol=0, err_msg="hands_components")
    np.testing.assert_allclose(a @ a.T, np.eye(len(a)), atol=1e-5)
    np.testing.assert_allclose(a[k:].T @ a[k:], b[k:].T @ b[k:], atol=1e-5)
