"""Service settings, read from ``GF_*`` environment variables (pydantic-settings).

=====================  =======================================================
``GF_MODEL_DIR``       directory of ``*.safetensors`` checkpoints (default: the
                       bundled ``model/checkpoints/``)
``GF_HAND_MODEL``      optional ``MANO_RIGHT.pkl`` (default: the open hand)
``GF_WORKERS``         inference worker threads (default 1)
``GF_TORCH_THREADS``   torch threads per worker (default: cores // workers)
``GF_MAX_UPLOAD_MB``   request body limit, MiB (default 50)
``GF_MAX_POINTS``      larger clouds are subsampled (seeded) to this many points
``GF_QUEUE``           requests that may wait for a worker (default 8)
``GF_TIMEOUT_S``       per-request time limit, seconds (default 120)
``GF_CORS_ORIGINS``    comma-separated origins (default: none, CORS off)
``GF_LOG_LEVEL``       debug, info, warning, error
=====================  =======================================================

``GF_MAX_IMAGE_PIXELS`` (default 4096²) is the largest image (width × height) that
``POST /reconstruct`` decodes; larger ones get 413, as do PIL's decompression bombs.

``workers × torch_threads`` may not exceed the CPUs this process may use
(:func:`available_cpus`, which honours CPU affinity and a cgroup CPU limit), because
oversubscribed torch thread pools are slower than fewer threads.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

import model.checkpoints

BUNDLED_MODEL_DIR = Path(model.checkpoints.__file__).resolve().parent


def available_cpus() -> int:
    """CPUs this process may use: affinity mask, capped by a cgroup v2/v1 CPU quota."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cpus = os.cpu_count() or 1
    quota = _cgroup_cpu_quota()
    if quota is not None:
        cpus = min(cpus, max(1, math.floor(quota)))
    return max(1, cpus)


def _cgroup_cpu_quota() -> float | None:
    try:  # cgroup v2: "max 100000" or "200000 100000"
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
        return None if quota == "max" else int(quota) / int(period)
    except (OSError, ValueError):
        pass
    try:  # cgroup v1
        quota_us = int(Path("/sys/fs/cgroup/cpu/cpu.cfs_quota_us").read_text())
        period_us = int(Path("/sys/fs/cgroup/cpu/cpu.cfs_period_us").read_text())
        return None if quota_us <= 0 else quota_us / period_us
    except (OSError, ValueError):
        return None


class Settings(BaseSettings):
    """Service configuration; every field is ``GF_<NAME>`` in the environment."""

    model_config = SettingsConfigDict(env_prefix="GF_", env_file=None, extra="ignore",
                                      protected_namespaces=())

    model_dir: Path | None = Field(None, description="Checkpoint directory (None: bundled).")
    hand_model: Path | None = Field(None, description="MANO_RIGHT.pkl (None: open hand).")
    workers: int = Field(1, ge=1, le=64, description="Inference worker threads.")
    torch_threads: int | None = Field(None, ge=1, description="torch threads per worker.")
    max_upload_mb: float = Field(50.0, gt=0, le=1024, description="Body limit, MiB.")
    max_points: int = Field(30_000, ge=100, le=1_000_000,
                            description="Clouds above this are subsampled (seeded).")
    max_image_pixels: int = Field(4096 * 4096, ge=64 * 64, le=89_478_485,
                                  description="Largest image decoded (width × height).")
    queue: int = Field(8, ge=0, le=10_000, description="Requests waiting for a worker.")
    timeout_s: float = Field(120.0, gt=0, description="Per-request time limit, seconds.")
    warmup: int = Field(3, ge=0, le=10, description=(
        "One-grasp generations per grasp model before ready (a cold process's first "
        "requests ran 1.5-1.9x slower); 0 disables."))
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Allowed CORS origins (comma-separated).")
    log_level: Literal["debug", "info", "warning", "error"] = "info"
    check_cpus: bool = Field(True, description="Refuse workers × torch_threads > CPUs.")

    @field_validator("model_dir", "hand_model", mode="before")
    @classmethod
    def _empty_is_none(cls, value: object) -> object:
        return None if isinstance(value, str) and not value.strip() else value

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _split_origins(cls, value: object) -> object:
        if isinstance(value, str):
            return [item.strip() for item in value.split(",") if item.strip()]
        return value

    @field_validator("log_level", mode="before")
    @classmethod
    def _lower(cls, value: object) -> object:
        return value.lower() if isinstance(value, str) else value

    @model_validator(mode="after")
    def _threads_fit_cores(self) -> Settings:
        cpus = available_cpus()
        if self.torch_threads is None:
            self.torch_threads = max(1, cpus // self.workers)
        if self.check_cpus and self.workers * self.torch_threads > cpus:
            raise ValueError(
                f"GF_WORKERS × GF_TORCH_THREADS = {self.workers} × {self.torch_threads} exceeds "
                f"the {cpus} CPUs available; lower one of them")
        return self

    @property
    def resolved_model_dir(self) -> Path:
        """``model_dir``, or the bundled checkpoint directory when unset."""
        return self.model_dir if self.model_dir is not None else BUNDLED_MODEL_DIR

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 1024 * 1024)

    @property
    def threads_per_worker(self) -> int:
        """``torch_threads`` after defaulting (never None once validated)."""
        return int(self.torch_threads or 1)
