"""``GET /models``: the served checkpoints and their model cards."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request

from service.api.deps import app_state
from service.schemas import HandModelInfo, ModelInfo, ModelList

router = APIRouter(tags=["models"])

_EXAMPLE = {"default": "gf-grasp-cpu", "models": [{
    "name": "gf-grasp-cpu", "version": "0.1.0+g1a2b3c4d5e6f", "task": "grasp_synthesis",
    "hand_model": {"name": "open-hand-right-v1", "sha256": "5f1c…"}, "default": True,
    "checkpoint": "gf-grasp-cpu.safetensors",
    "config": {"latent_dim": 256, "decoder_width": 512, "training_steps": 20000},
    "evaluation": {"contact_ratio_pct": 88.0, "intersection_volume_cm3": 6.1,
                   "penetration_depth_cm": 0.55, "simulation_displacement_cm": 2.1}}]}


def model_info(name: str, checkpoint: str, info: dict[str, Any], default: bool) -> ModelInfo:
    hand = info.get("hand_model") or {}
    return ModelInfo(
        name=name, version=None if info.get("version") is None else str(info["version"]),
        task=str(info.get("task", "grasp_synthesis")),
        hand_model=HandModelInfo(name=hand.get("name"), sha256=hand.get("sha256")),
        default=default, checkpoint=checkpoint, config=dict(info.get("config") or {}),
        evaluation=dict(info.get("evaluation") or {}))


@router.get("/models", response_model=ModelList, summary="Served models and their model cards",
            responses={200: {"content": {"application/json": {"example": _EXAMPLE}}}})
async def list_models(request: Request) -> ModelList:
    """Every loaded checkpoint: name, version, task, hand model, config summary and the
    evaluation table of its model card. Empty while nothing is loaded (see ``/readyz``)."""
    registry = app_state(request).registry
    default = registry.default
    return ModelList(
        models=[model_info(m.name, m.checkpoint.name, m.info, m is default)
                for m in registry.models.values()],
        default=None if default is None else default.name)
