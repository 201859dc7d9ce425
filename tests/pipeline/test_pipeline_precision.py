"""Precision selection: bfloat16 only where the hardware has it (model.runtime)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from model import runtime
from model.pipeline.generator import Generator, GeneratorConfig
from model.pipeline.reconstruct import ReconstructorConfig


def _cpuinfo(tmp_path: Path, flags: str) -> Path:
    path = tmp_path / "cpuinfo"
    path.write_text(f"processor\t: 0\nmodel name\t: test\nflags\t\t: {flags}\n\n"
                    f"processor\t: 1\nflags\t\t: {flags}\n")
    return path


def test_cpu_flags_reads_the_flags_line(tmp_path: Path) -> None:
    flags = runtime.cpu_flags(_cpuinfo(tmp_path, "fpu sse2 avx2 amx_bf16"))
    assert {"fpu", "avx2", "amx_bf16"} <= flags and "model" not in flags
    assert runtime.cpu_flags(tmp_path / "missing") == frozenset()


@pytest.mark.parametrize(("flags", "machine", "native"), [
    ("fpu avx2 fma", "x86_64", False),            # AVX2 only: emulated, slower than fp32
    ("fpu avx512f avx512_bf16", "x86_64", True),
    ("fpu avx512f amx_bf16 amx_tile", "x86_64", True),
    ("fp asimd bf16", "aarch64", False),          # not x86: float32
])
def test_native_bf16_follows_the_cpu(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                     flags: str, machine: str, native: bool) -> None:
    parsed = runtime.cpu_flags(_cpuinfo(tmp_path, flags))
    monkeypatch.setattr(runtime, "cpu_flags", lambda: parsed)
    monkeypatch.setattr(runtime.platform, "machine", lambda: machine)
    assert runtime.native_bf16("cpu") is native
    monkeypatch.delenv("GF_BF16", raising=False)
    assert runtime.resolve_bf16(None) is native
    assert runtime.resolve_bf16(True) is True and runtime.resolve_bf16(False) is False


def test_gf_bf16_overrides_the_detection(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GF_BF16", "1")
    assert runtime.resolve_bf16(None) is True
    monkeypatch.setenv("GF_BF16", "0")
    assert runtime.resolve_bf16(None) is False
    assert runtime.resolve_bf16(True) is True  # an explicit config wins
    monkeypatch.setenv("GF_BF16", "fast")
    with pytest.raises(ValueError, match="GF_BF16"):
        runtime.resolve_bf16(None)


def test_configs_default_to_detection_and_keep_the_callers_object(
        monkeypatch: pytest.MonkeyPatch, analytic_net: torch.nn.Module) -> None:
    assert GeneratorConfig().bf16 is None and ReconstructorConfig().bf16 is None
    meta = {"config": {"data": {"object_points": 128}}}
    for env, expected in (("0", False), ("1", True)):
        monkeypatch.setenv("GF_BF16", env)
        cfg = GeneratorConfig(resolution=64)
        gen = Generator(analytic_net, meta, config=cfg)
        assert gen.config.bf16 is expected and gen.info["config"]["bf16"] is expected
        assert cfg.bf16 is None and gen.config.resolution == 64
    monkeypatch.setenv("GF_BF16", "1")
    assert Generator(analytic_net, meta, config=GeneratorConfig(bf16=False)).config.bf16 is False


def test_int8_where_bf16_is_off_on_x86_and_gf_int8_overrides(
        monkeypatch: pytest.MonkeyPatch, analytic_net: torch.nn.Module) -> None:
    monkeypatch.delenv("GF_INT8", raising=False)
    monkeypatch.setattr(runtime.platform, "machine", lambda: "x86_64")
    assert runtime.resolve_int8(None, bf16=False) is True
    assert runtime.resolve_int8(None, bf16=True) is False  # bfloat16 is the faster path
    assert runtime.resolve_int8(False, bf16=False) is False  # an explicit config wins
    monkeypatch.setattr(runtime.platform, "machine", lambda: "aarch64")
    assert runtime.resolve_int8(None, bf16=False) is False  # fbgemm's kernels are x86
    monkeypatch.setenv("GF_INT8", "1")
    assert runtime.resolve_int8(None, bf16=False) is True
    monkeypatch.setenv("GF_INT8", "0")
    assert runtime.resolve_int8(None, bf16=False) is False
    monkeypatch.setenv("GF_INT8", "maybe")
    with pytest.raises(ValueError, match="GF_INT8"):
        runtime.resolve_int8(None, bf16=False)
    # The Generator resolves it with bf16 (a copy: the caller's config keeps None); the
    # Reconstructor's config has no int8 and stays fp32 where bfloat16 is off.
    monkeypatch.setenv("GF_INT8", "auto")
    monkeypatch.setattr(runtime.platform, "machine", lambda: "x86_64")
    meta = {"config": {"data": {"object_points": 128}}}
    for bf16, expected in (("0", True), ("1", False)):
        monkeypatch.setenv("GF_BF16", bf16)
        cfg = GeneratorConfig(resolution=64)
        gen = Generator(analytic_net, meta, config=cfg)
        assert gen.config.int8 is expected and gen.info["config"]["int8"] is expected
        assert cfg.int8 is None
    assert not hasattr(ReconstructorConfig(), "int8")


def test_torch_threads_lowers_the_count_for_the_block_and_restores_it() -> None:
    from model.runtime import torch_threads

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with torch_threads(1):
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 2
        with pytest.raises(RuntimeError, match="inside"), torch_threads(1):
            raise RuntimeError("inside")
        assert torch.get_num_threads() == 2  # restored on an exception too
        for unchanged in (None, 2, 3):  # never raised above the caller's setting
            with torch_threads(unchanged):
                assert torch.get_num_threads() == 2
        with pytest.raises(ValueError, match=">= 1"), torch_threads(0):
            pass
    finally:
        torch.set_num_threads(before)
