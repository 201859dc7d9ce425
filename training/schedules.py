"""Loss weights and learning rate as functions of ``(step, total_steps)``.

Every schedule is expressed in fractions of the run so that it scales to any run length
(paper: 1300 epochs; KL 0 until epoch 200, linear to 0.1 by 400; part loss for the last
100 epochs; learning rate halved after half of training).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def _progress(step: int, total_steps: int) -> float:
    return step / max(int(total_steps), 1)


def kl_weight(step: int, total_steps: int, weight: float = 0.1, start: float = 1 / 6,
              ramp: float = 1 / 6) -> float:
    """KL annealing: 0 before ``start``, linear to ``weight`` over ``ramp``, then ``weight``.

    Parameters
    ----------
    step, total_steps : int
        Optimiser steps done and in the run.
    weight : float
        Final weight (0.1).
    start, ramp : float
        Fractions of the run (1/6 each).
    """
    p = _progress(step, total_steps)
    if p < start:
        return 0.0
    if ramp <= 0 or p >= start + ramp:
        return float(weight)
    return float(weight) * (p - start) / ramp


def switch_weight(step: int, total_steps: int, weight: float, start: float | None) -> float:
    """``weight`` from fraction ``start`` of the run on, 0 before; 0 always if ``start`` is None."""
    if start is None or weight == 0:
        return 0.0
    return float(weight) if _progress(step, total_steps) >= start else 0.0


def lr_factor(step: int, total_steps: int, decay_at: float = 0.5, factor: float = 0.5) -> float:
    """Multiplier of the base learning rate: 1, then ``factor`` from fraction ``decay_at``."""
    return 1.0 if _progress(step, total_steps) < decay_at else float(factor)


def loss_weights(step: int, total_steps: int, losses: Mapping[str, Any]) -> dict[str, float]:
    """All loss weights at ``step`` from a ``losses`` config section.

    Returns
    -------
    dict
        ``kl``, ``part``, ``penetration``, ``contact`` weights, ``mask`` (1.0 while the
        other-mesh mask is on: until the contact loss starts, or always without one), and
        for hand-frame fields ``frame`` (frame prior reconstruction, constant) and
        ``frame_kl`` (its KL, annealed like ``kl`` to ``losses.frame.kl``), and ``joints``
        (the skeleton-aware part head's joint regression, ``losses.joints.weight``,
        constant; default 1.0).
    """
    kl = losses.get("kl", {})
    part = losses.get("part", {})
    pen = losses.get("penetration", {})
    con = losses.get("contact", {})
    frame = losses.get("frame", {})
    contact_w = switch_weight(step, total_steps, float(con.get("weight", 0.0)), con.get("start"))
    mask_on = bool(losses.get("mask_other_mesh", True)) and contact_w == 0.0
    return {
        "kl": kl_weight(step, total_steps, float(kl.get("weight", 0.1)),
                        float(kl.get("start", 1 / 6)), float(kl.get("ramp", 1 / 6))),
        "part": switch_weight(step, total_steps, float(part.get("weight", 0.0)), part.get("start")),
        "penetration": switch_weight(step, total_steps, float(pen.get("weight", 0.0)),
                                     pen.get("start")),
        "contact": contact_w,
        "mask": 1.0 if mask_on else 0.0,
        "frame": float(frame.get("weight", 0.1)),
        "joints": float(losses.get("joints", {}).get("weight", 1.0)),
        "frame_kl": kl_weight(step, total_steps, float(frame.get("kl", 1e-3)),
                              float(kl.get("start", 1 / 6)), float(kl.get("ramp", 1 / 6))),
    }
