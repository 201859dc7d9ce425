"""Which number format the decoders run in on this machine.

bfloat16 is only fast where the hardware multiplies it natively: on x86 CPUs with AMX
(``amx_bf16``) or AVX-512 BF16 (``avx512_bf16``), and on CUDA GPUs that support it. Elsewhere
it is emulated, and *slower* than float32: on a 2-core AMD EPYC with AVX2 only, the bundled
``gf-grasp-v1`` decoder ran 12.0k queries/s in float32 against 2.1k under bfloat16 autocast
(``scripts/bench_decoder.py``, one thread, which prints the ratio on any machine), and one
grasp took 14-17 s against 66-75 s (one thread, next to a dataset build). Hence the inference configs'
``bf16=None``: bfloat16 where :func:`native_bf16` says the hardware has it, float32 otherwise.

``GF_BF16`` in the environment overrides the detection: ``1`` forces bfloat16, ``0`` float32,
``auto`` (or unset) detects.

Where bfloat16 is not native, the grasp generator's decoder runs its hidden layers as dynamic
int8 matmuls instead (``GeneratorConfig.int8=None``, :func:`resolve_int8`): on that AVX2 CPU
~1.3x float32's queries per second. ``GF_INT8`` overrides it as ``GF_BF16`` does.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import platform
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TypeVar

import torch

__all__ = ["cpu_flags", "native_bf16", "resolve_bf16", "resolve_int8", "torch_threads",
           "with_precision"]

_Config = TypeVar("_Config")

BF16_CPU_FLAGS = frozenset({"amx_bf16", "avx512_bf16"})
"""``/proc/cpuinfo`` flags of x86 CPUs that compute bfloat16 matrix products natively."""


@functools.cache
def cpu_flags(cpuinfo: str | os.PathLike[str] = "/proc/cpuinfo") -> frozenset[str]:
    """The CPU feature flags (Linux ``/proc/cpuinfo``); empty where it cannot be read."""
    try:
        text = Path(cpuinfo).read_text(errors="replace")
    except OSError:
        return frozenset()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features"):
            return frozenset(value.split())
    return frozenset()


def native_bf16(device: str | torch.device = "cpu") -> bool:
    """Whether ``device`` computes bfloat16 matrix products natively (and so faster than
    float32). CUDA: ``torch.cuda.is_bf16_supported()``. CPU: an x86 CPU with one of
    :data:`BF16_CPU_FLAGS`; any other CPU (AVX2-only x86, ARM, unknown): False."""
    kind = torch.device(device).type
    if kind == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    if kind != "cpu":
        return False
    if platform.machine().lower() not in ("x86_64", "amd64", "x86", "i686"):
        return False
    return bool(cpu_flags() & BF16_CPU_FLAGS)


def resolve_bf16(requested: bool | None, device: str | torch.device = "cpu") -> bool:
    """The precision to run: ``requested`` when it is a bool, else ``GF_BF16`` (``1`` / ``0``)
    when set, else :func:`native_bf16`.

    Raises
    ------
    ValueError
        ``GF_BF16`` is set to anything but ``0``, ``1`` or ``auto``.
    """
    if requested is not None:
        return bool(requested)
    env = _env_switch("GF_BF16")
    return native_bf16(device) if env is None else env


def _env_switch(name: str) -> bool | None:
    """The environment variable ``name`` as a switch: True (``1``), False (``0``) or None
    (``auto`` or unset); anything else raises ValueError."""
    env = os.environ.get(name, "auto").strip().lower()
    if env in ("1", "true", "yes"):
        return True
    if env in ("0", "false", "no"):
        return False
    if env not in ("", "auto"):
        raise ValueError(f"{name} must be 0, 1 or auto, got {env!r}")
    return None


def resolve_int8(requested: bool | None, bf16: bool, device: str | torch.device = "cpu"
                 ) -> bool:
    """Whether the decoder's hidden layers run as int8 matmuls: ``requested`` when it is a
    bool, else ``GF_INT8`` (``1`` / ``0``) when set, else on a CPU where bfloat16 is off
    (``bf16`` false) and the CPU is x86 (fbgemm's int8 kernels). The evaluator falls back
    to float32 where this torch lacks them (``model.pipeline.field.int8_available``).

    Raises
    ------
    ValueError
        ``GF_INT8`` is set to anything but ``0``, ``1`` or ``auto``.
    """
    if requested is not None:
        return bool(requested)
    env = _env_switch("GF_INT8")
    if env is not None:
        return env
    if bf16 or torch.device(device).type != "cpu":
        return False
    return platform.machine().lower() in ("x86_64", "amd64", "x86", "i686")


def with_precision(config: _Config, net: torch.nn.Module) -> _Config:
    """``config`` (a dataclass with a ``bf16: bool | None`` field, e.g. ``GeneratorConfig``,
    and optionally an ``int8: bool | None`` one) with ``None`` resolved for the device of
    ``net``'s weights (:func:`resolve_bf16`, then :func:`resolve_int8`): a copy; the
    caller's object is never changed. A bool is kept as given."""
    param: Any = next(iter(net.parameters()), None)
    device = param.device if param is not None else torch.device("cpu")
    changes: dict[str, bool] = {}
    bf16 = getattr(config, "bf16", None)
    if bf16 is None:
        bf16 = changes["bf16"] = resolve_bf16(None, device)
    if hasattr(config, "int8") and getattr(config, "int8", False) is None:
        changes["int8"] = resolve_int8(None, bool(bf16), device)
    if not changes:
        return config
    return dataclasses.replace(config, **changes)  # type: ignore[type-var]


@contextlib.contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """Run the block on at most ``threads`` torch intra-op threads, then restore the count
    it found. None, or a count at or above the current one: unchanged.

    For loops of many small ops (the hand fit and the refinement: a 778-vertex hand per
    step), where a second thread adds synchronisation and no throughput.
    ``torch.set_num_threads`` is process-wide (a worker thread's call changes the main
    thread's count too; measured with this torch), so where several service workers run
    more than one torch thread each (``GF_WORKERS`` > 1 on a larger machine), one worker's
    block lowers the others' count meanwhile: their speed, not their results. A block
    that finds the count already at or below ``threads`` changes nothing, so the count
    always returns to what the first block found.
    """
    if threads is not None and threads < 1:
        raise ValueError(f"threads must be >= 1 or None, got {threads}")
    if threads is None or threads >= torch.get_num_threads():
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        yield
    finally:
        torch.set_num_threads(before)
