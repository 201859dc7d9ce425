"""Grasp synthesis internals that the dataset's throughput depends on (issue: synthetic dataset)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model.hand import load_hand_model
from model.pipeline import energy as E
from training.data.grasps import GRASP_TYPES, GraspSynthesizer, SynthesisConfig


@pytest.fixture(scope="module")
def synth() -> GraspSynthesizer:
    return GraspSynthesizer(load_hand_model())


def test_sparse_capsule_energy_matches_the_dense_one(synth: GraspSynthesizer) -> None:
    torch.manual_seed(0)
    pose = (0.2 * torch.randn(6, 45)).requires_grad_(True)
    joints = synth.hand(torch.zeros(6, 3), pose, torch.zeros(6, 10), torch.zeros(6, 3)).joints
    # Object points scattered around the keypoints, so some lie inside the capsules.
    points = (joints.detach()[:, :, None] + 0.008 * torch.randn(6, 21, 10, 3)).reshape(6, -1, 3)
    dense = E.capsule_penetration(points, joints[:, synth.capsule_a], joints[:, synth.capsule_b],
                                  synth.capsule_r)
    sparse = synth._capsule_energy(points, joints)
    assert int((dense > 0).sum()) == 6
    torch.testing.assert_close(sparse, dense, rtol=1e-5, atol=1e-12)
    (g_dense,) = torch.autograd.grad(dense.sum(), pose, retain_graph=True)
    (g_sparse,) = torch.autograd.grad(sparse.sum(), pose)
    torch.testing.assert_close(g_sparse, g_dense, rtol=1e-4, atol=1e-9)


def test_zone_table_holds_each_types_zones(synth: GraspSynthesizer) -> None:
    for t, grasp_type in enumerate(GRASP_TYPES):
        names = {synth.zone_names[z] for z in np.flatnonzero(synth.type_zones[t].numpy())}
        assert names == set(synth.zones_for(grasp_type))
    for z, name in enumerate(synth.zone_names):
        rows = synth.zone_table[z][synth.zone_valid[z]]
        assert torch.equal(rows, synth.zones[name])
    assert len(synth.zone_names) == 17 and synth.type_zones.sum(dim=1).tolist() == [12, 2, 3, 2, 4]


def test_halving_keeps_the_better_half_of_each_type(synth: GraspSynthesizer) -> None:
    # Power energies per zone are all above the precision ones: a joint ranking keeps no
    # power grasp at all, the per-type one keeps the best half of every type.
    types = ["power"] * 6 + ["pinch"] * 4 + ["tripod"] * 2
    score = np.array([9, 5, 7, 6, 8, 10, 1, 4, 2, 3, 0.5, 0.7])
    kept = synth._halve(score, types, 6)
    assert sorted(kept.tolist()) == [1, 2, 3, 6, 8, 10]
    joint = GraspSynthesizer(synth.hand, SynthesisConfig(halving_per_type=False))
    assert sorted(joint._halve(score, types, 6).tolist()) == [6, 7, 8, 9, 10, 11]
