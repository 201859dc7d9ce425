"""Checkpoint files: safetensors weights plus one JSON metadata record.

The safetensors header's ``metadata`` dict holds one key, ``graspfield``, whose value is a
JSON object with:

- ``format_version`` (int, :data:`FORMAT_VERSION`),
- ``config`` (the full preset the network was built from; ``config["model"]`` rebuilds it),
- ``gf_scale`` (GF frame = metres × gf_scale),
- ``hand_model``: ``{"name", "sha256"}`` of the hand model the data was made with,
- ``dataset_sha256`` (sha256 of the dataset's ``manifest.json``, the dataset card hash),
- ``code_version``, ``training_steps``, ``evaluation`` (dict, may be empty).

Loading never unpickles anything (no ``torch.load``): tensors come from safetensors and
everything else from JSON.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from torch import nn

from model.config import GF_SCALE

FORMAT_VERSION = 1
METADATA_KEY = "graspfield"


class CheckpointError(ValueError):
    """A checkpoint that cannot or must not be used (version, hand model, contents)."""


@dataclass
class LoadedCheckpoint:
    """A rebuilt network (eval mode) and its metadata record."""

    model: nn.Module
    metadata: dict[str, Any]


def code_version() -> str:
    """``model.__version__`` plus the git commit when run from a checkout."""
    from model import __version__

    head = Path(__file__).resolve().parents[1] / ".git" / "HEAD"
    try:
        ref = head.read_text().strip()
        if ref.startswith("ref: "):
            ref = (head.parent / ref[5:]).read_text().strip()
        return f"{__version__}+g{ref[:12]}"
    except OSError:
        return __version__


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if hasattr(model, "module") else model  # DDP


def save_checkpoint(path: str | Path, model: nn.Module, metadata: Mapping[str, Any]) -> Path:
    """Write ``model``'s weights and ``metadata`` to ``path`` (atomically).

    Parameters
    ----------
    path : str or Path
        Destination ``.safetensors`` file.
    model : nn.Module
        The network (a DDP wrapper is unwrapped).
    metadata : mapping
        Must contain ``config``; ``format_version``, ``gf_scale`` and ``code_version`` are
        filled in, and the other fields default to null / 0 / {}.

    Returns
    -------
    Path
    """
    meta = {
        "hand_model": {"name": None, "sha256": None},
        "dataset_sha256": None,
        "training_steps": 0,
        "evaluation": {},
        **dict(metadata),
        "format_version": FORMAT_VERSION,
        "gf_scale": GF_SCALE,
    }
    meta.setdefault("code_version", code_version())
    if "config" not in meta:
        raise CheckpointError("checkpoint metadata needs the config the network was built from")
    tensors = {k: v.detach().cpu().contiguous() for k, v in _unwrap(model).state_dict().items()}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp), metadata={METADATA_KEY: json.dumps(meta, sort_keys=True)})
    os.replace(tmp, path)
    return path


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The JSON metadata record of a checkpoint, without loading the weights."""
    try:
        with safe_open(str(path), framework="pt") as fh:
            raw = (fh.metadata() or {}).get(METADATA_KEY)
    except Exception as exc:  # safetensors raises its own error types for bad headers
        raise CheckpointError(f"{path}: not a safetensors file ({exc})") from exc
    if raw is None:
        raise CheckpointError(f"{path}: no '{METADATA_KEY}' metadata; not a graspfield checkpoint")
    try:
        meta = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{path}: metadata is not valid JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: metadata must be a JSON object")
    return meta


def flush_subnormal_weights(model: torch.nn.Module) -> int:
    """Zero the weight entries of ``model`` that are subnormal, in place; returns how many.

    Trained weights hold thousands of them (weight decay and Adam drive unused weights
    toward zero). On x86 CPUs an fp32 matmul that meets subnormal operands falls to a
    microcode path: measured 54 s instead of 1.1 s for 65k fp32 meshing queries of the
    skeleton-head gf-grasp-v1 (v1.3), 3.5 s instead of 0.14 s for one 8k-query decode.
    :func:`load_checkpoint` calls this, so every loaded network is flushed once.

    Plain parameters are flushed directly. For weight-normalised layers (``w = g v / |v|``)
    the entries of ``v`` whose effective weight is subnormal are zeroed; ``|v|`` changes
    by less than a part in 1e30, so no other weight moves.
    """
    from torch.nn.utils import parametrize

    count = 0
    tiny = torch.finfo(torch.float32).tiny
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, parametrize.ParametrizationList):
                continue  # its tensors are handled through the module's effective weight
            if parametrize.is_parametrized(module, "weight"):
                plist = module.parametrizations.weight
                g = getattr(plist, "original0", None)
                v = getattr(plist, "original1", None)
                weight = module.weight
                if v is not None and g is not None and v.shape == weight.shape:
                    mask = (weight.abs() < tiny) & (weight != 0)
                    if bool(mask.any()):
                        count += int(mask.sum())
                        keep = v.clone()
                        v[mask] = 0.0
                        # A row zeroed whole would make |v| = 0 (NaN): keep its direction
                        # and zero its gain instead.
                        dead = v.reshape(len(v), -1).abs().amax(1) == 0
                        if bool(dead.any()):
                            v[dead] = keep[dead]
                            g[dead] = 0.0
                    # A row of v so small that |v|^2 underflows in fp32 (a dead unit; the
                    # session-12 run: |v| 1.5e-24, g 7e-39) gives 0/0 = NaN: rescale it to
                    # unit norm (same direction and effective weight); zero a subnormal g.
                    norm = v.double().reshape(len(v), -1).norm(dim=1)
                    small = (norm > 0) & (norm < 1e-15)
                    if bool(small.any()):
                        count += int(small.sum())
                        shape = (-1,) + (1,) * (v.dim() - 1)
                        v[small] = (v[small].double() / norm[small].reshape(shape)).to(v.dtype)
                    g[g.abs() < tiny] = 0.0
            for _name, param in module.named_parameters(recurse=False):
                if param.is_floating_point():
                    mask = (param.abs() < torch.finfo(param.dtype).tiny) & (param != 0)
                    if bool(mask.any()):
                        count += int(mask.sum())
                        param[mask] = 0.0
    return count


def load_checkpoint(
    path: str | Path,
    expected_hand_sha256: str | None = None,
    map_location: str | torch.device = "cpu",
) -> LoadedCheckpoint:
    """Rebuild the network stored in ``path``.

    Parameters
    ----------
    path : str or Path
        A file written by :func:`save_checkpoint`.
    expected_hand_sha256 : str, optional
        Refuse a checkpoint trained with another hand model.
    map_location : str or torch.device
        Device of the returned network.

    Returns
    -------
    LoadedCheckpoint
        ``model`` in eval mode, ``metadata``.

    Raises
    ------
    CheckpointError
        Wrong format version, hand model hash mismatch, or weights that do not fit the
        network described by the config.
    """
    from model.nets import build_model

    meta = read_metadata(path)
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format_version {version!r}, this code reads {FORMAT_VERSION}"
        )
    hand = meta.get("hand_model") or {}
    if expected_hand_sha256 is not None and hand.get("sha256") != expected_hand_sha256:
        raise CheckpointError(
            f"{path}: trained with hand model {hand.get('name')!r} sha256 {hand.get('sha256')!r}, "
            f"but the loaded hand model has sha256 {expected_hand_sha256!r}"
        )
    if "config" not in meta:
        raise CheckpointError(f"{path}: metadata has no config to rebuild the network from")
    model = build_model(meta["config"])
    state = load_file(str(path), device="cpu")
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: weights do not match the config's network: {exc}") from exc
    flush_subnormal_weights(model)
    model.to(map_location).eval()
    return LoadedCheckpoint(model=model, metadata=meta)
