"""Loss-weight schedules switch at the right fractions of the run."""

from __future__ import annotations

import pytest

from model.config import load_config
from training.schedules import kl_weight, loss_weights, lr_factor, switch_weight

T = 1300  # steps in the run (the paper's epochs, as a convenient count)


def test_kl_weight_ramp_fractions() -> None:
    assert kl_weight(0, T) == 0.0
    assert kl_weight(int(T / 6) - 1, T) == 0.0  # off for the first sixth
    assert kl_weight(T // 4, T) == pytest.approx(0.1 * (T // 4 / T - 1 / 6) * 6, abs=1e-12)
    assert kl_weight(T // 4, T) == pytest.approx(0.05, abs=1e-3)  # half way up the ramp
    assert kl_weight(int(T / 3) + 1, T) == 0.1
    assert kl_weight(T, T) == 0.1


def test_presets_schedule_part_loss_last_thirteenth_and_mask() -> None:
    losses = load_config("gf-grasp-paper")["losses"]
    first_on = next(s for s in range(T) if loss_weights(s, T, losses)["part"] > 0)
    assert first_on == 1200  # the paper's 1200 + 100 epochs
    assert loss_weights(1199, T, losses)["part"] == 0.0
    assert loss_weights(1200, T, losses)["part"] == pytest.approx(0.1)
    # No contact loss in the grasp VAE: the other-mesh mask stays on all run.
    assert all(loss_weights(s, T, losses)["mask"] == 1.0 for s in (0, 650, 1299))
    assert loss_weights(200, T, losses)["kl"] == pytest.approx(0.0, abs=1e-3)
    assert loss_weights(434, T, losses)["kl"] == pytest.approx(0.1)


def test_mask_switches_off_when_contact_starts() -> None:
    losses = {"contact": {"weight": 0.5, "start": 0.75}, "mask_other_mesh": True}
    assert loss_weights(974, 1300, losses)["mask"] == 1.0
    assert loss_weights(975, 1300, losses) == pytest.approx(
        {"kl": 0.1, "part": 0.0, "penetration": 0.0, "contact": 0.5, "mask": 0.0,
         "frame": 0.1, "frame_kl": 1e-3,  # frame terms: used by hand-frame fields only
         "joints": 1.0})  # joint regression: used by skeleton-aware part heads only


def test_lr_halved_at_half_and_switch_off() -> None:
    assert lr_factor(649, T) == 1.0
    assert lr_factor(650, T) == 0.5
    assert switch_weight(10, T, 1.0, None) == 0.0
