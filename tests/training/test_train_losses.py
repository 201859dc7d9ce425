"""Loss terms: values on hand-computed cases."""

from __future__ import annotations

import math

import pytest
import torch

from training import losses as L


def test_clamped_l1_clamps_both_sides() -> None:
    pred = torch.tensor([[0.0, 0.5, -0.01]])
    target = torch.tensor([[0.02, 0.04, 0.2]])
    # |0 - 0.02| + |0.03 - 0.03| + |-0.01 - 0.03| = 0.06 over 3 points
    assert float(L.clamped_l1(pred, target, delta=0.03)) == pytest.approx(0.02)
    assert L.DEFAULT_CLAMP_GF == pytest.approx(0.03)


def test_other_mesh_mask_uses_nearer_surface() -> None:
    hand = torch.tensor([[0.001, 0.05, -0.002]])
    obj = torch.tensor([[0.02, 0.001, 0.003]])
    w_hand, w_obj = L.other_mesh_masks(hand, obj)
    assert w_hand.tolist() == [[1.0, 0.0, 1.0]]
    assert w_obj.tolist() == [[0.0, 1.0, 0.0]]
    # Masked: the hand-near points' object error is ignored.
    rec = L.reconstruction_loss(torch.zeros(1, 3), torch.zeros(1, 3), hand, obj, 0.03, mask=True)
    assert float(rec["object"]) == pytest.approx(0.001)
    assert float(rec["hand"]) == pytest.approx(0.0015)


def test_kl_and_part_cross_entropy() -> None:
    assert float(L.kl_divergence(torch.zeros(2, 8), torch.zeros(2, 8))) == 0.0
    # KL(N(1, 1) || N(0, 1)) = 0.5 per dim
    assert float(L.kl_divergence(torch.ones(1, 4), torch.zeros(1, 4))) == pytest.approx(2.0)
    logits = torch.zeros(1, 3, 6)
    labels = torch.tensor([[0, -1, 5]])
    assert float(L.part_cross_entropy(logits, labels)) == pytest.approx(math.log(6))
    assert float(L.part_cross_entropy(logits, torch.full((1, 3), -1))) == 0.0


def test_interpenetration_and_contact() -> None:
    h = torch.tensor([[-0.01, 0.02, 0.0]])
    o = torch.tensor([[-0.02, -0.01, 0.0]])
    assert float(L.interpenetration_loss(h, o)) == pytest.approx(0.01)
    # only points on the predicted hand surface (|h| < delta) count
    c = L.contact_loss(torch.tensor([[0.0, 0.5]]), torch.tensor([[0.03, 0.0]]), 0.005, 0.03)
    assert float(c) == pytest.approx(0.005)


def test_free_space_points_are_far_from_the_hand_and_pull_the_sdf_up() -> None:
    from training.losses import free_space_loss, free_space_points

    gen = torch.Generator().manual_seed(0)
    hand = torch.nn.functional.normalize(torch.randn(1, 2000, 3, generator=gen), dim=-1) * 0.1
    rot, wrist = torch.eye(3)[None], torch.zeros(1, 3)
    box = ((-0.3, -0.3, -0.3), (0.3, 0.3, 0.3))
    pts, w = free_space_points(hand, rot, wrist, box, 500, 0.06, generator=gen)
    assert pts.shape == (1, 500, 3) and 0 < w.sum() < 500
    dist = torch.cdist(pts, hand).min(-1).values
    assert torch.all(dist[w > 0] > 0.06) and torch.all(dist[w == 0] <= 0.06)
    delta = 0.03
    assert float(free_space_loss(torch.full((1, 500), 0.05), w, delta)) == 0.0
    assert abs(float(free_space_loss(torch.full((1, 500), -0.05), w, delta)) - 2 * delta) < 1e-6


def test_pass_through_clamp_keeps_a_gradient_beyond_the_band() -> None:
    delta = 0.03
    target = torch.tensor([[0.0, 0.01, 0.2]])
    pred = torch.tensor([[0.05, 0.02, 0.1]], requires_grad=True)
    L.clamped_l1(pred, target, delta).backward()
    assert pred.grad is not None and float(pred.grad[0, 0]) == 0.0  # the paper's form: dead
    pred.grad = None
    value = L.clamped_l1(pred, target, delta, pass_through=True)
    value.backward()
    assert float(pred.grad[0, 0]) > 0  # pulled back towards the surface
    assert float(pred.grad[0, 2]) == 0.0  # target beyond the band: no penalty either way
    inside = torch.tensor([[0.005, 0.02, 0.1]])
    assert torch.isclose(L.clamped_l1(inside, target, delta),
                         L.clamped_l1(inside, target, delta, pass_through=True))
