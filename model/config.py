"""Model/training presets: YAML files with inheritance, loaded as plain dictionaries.

A preset is a YAML mapping; ``inherit_from: other.yaml`` (a path relative to the file,
or a bare preset name) is loaded first and deep-merged under it (mappings merge key by
key, everything else is replaced). Presets live in ``model/configs/``; ``load_config``
accepts a preset name (``gf-grasp-cpu``), a file name (``gf-grasp-cpu.yaml``) or a path.
Files are read with ``yaml.safe_load`` only.

``GF_SCALE`` is the one global scale of the GF frame (GF = metres × ``GF_SCALE``); it is
taken from ``model.geometry.frames`` when that module exists and defined here otherwise.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

try:  # the geometry package owns the frame definition once it exists
    from model.geometry.frames import GF_SCALE as _GF_SCALE
except ImportError:  # pragma: no cover - depends on which modules are present
    _GF_SCALE = 3.0

GF_SCALE: float = float(_GF_SCALE)
"""GF-frame coordinates = metres × GF_SCALE (a 25 cm object plus hand fits in [-1, 1]³)."""

CONFIG_DIR = Path(__file__).resolve().parent / "configs"


def deep_merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Return ``base`` updated recursively by ``override`` (inputs are not modified)."""
    out = copy.deepcopy(dict(base))
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def resolve_preset(name: str | Path) -> Path:
    """Path of a preset given its name, file name or a path."""
    path = Path(name)
    if path.is_file():
        return path.resolve()
    for candidate in (CONFIG_DIR / path, CONFIG_DIR / f"{path}.yaml"):
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(f"no config preset {name!r}; available: {', '.join(list_presets())}")


def list_presets() -> list[str]:
    """Names of the bundled presets (without ``.yaml``)."""
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))


def load_config(name: str | Path, _seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """Load a preset with its ``inherit_from`` chain resolved.

    Parameters
    ----------
    name : str or Path
        Preset name, file name or path.

    Returns
    -------
    dict
        The merged configuration, without the ``inherit_from`` key; ``preset`` is set to
        the name of the leaf file.
    """
    path = resolve_preset(name)
    if path in _seen:
        raise ValueError(f"circular inherit_from: {' -> '.join(str(p) for p in (*_seen, path))}")
    with path.open("r", encoding="utf-8") as fh:
        data = yaml.safe_load(fh) or {}
    if not isinstance(data, Mapping):
        raise ValueError(f"{path}: a preset must be a YAML mapping")
    parent = data.pop("inherit_from", None)
    if parent is not None:
        parent_path = path.parent / parent
        base = load_config(parent_path if parent_path.is_file() else parent, (*_seen, path))
        data = deep_merge(base, data)
    data["preset"] = path.stem
    return dict(data)
