"""MANO-format pickles: the open hand round-trips; anything but MANO's classes is refused."""

from __future__ import annotations

import collections
import os
import pickle
import pickletools

import numpy as np
import pytest
import torch

from model.hand import load_hand_model
from model.hand.mano_pickle import UnsafePickleError, load_mano_pickle, save_mano_pickle


@pytest.fixture(scope="module")
def open_hand():
    return load_hand_model(dtype=torch.float64)


@pytest.fixture(scope="module")
def mano_like(open_hand, tmp_path_factory):
    path = tmp_path_factory.mktemp("mano") / "MANO_RIGHT.pkl"
    return save_mano_pickle(path, open_hand.arrays())


def _globals(data: bytes) -> set[str]:
    """``module name`` of every GLOBAL / STACK_GLOBAL in a pickle (protocol 2 uses GLOBAL)."""
    names, strings = set(), []
    for opcode, arg, _ in pickletools.genops(data):
        if opcode.name == "GLOBAL":
            names.add(arg)
        elif opcode.name in ("SHORT_BINUNICODE", "BINUNICODE", "UNICODE"):
            strings.append(arg)
        elif opcode.name == "STACK_GLOBAL":
            names.add(f"{strings[-2]} {strings[-1]}")
    return names


def test_written_pickle_has_manos_object_layout(mano_like):
    names = _globals(mano_like.read_bytes())
    assert {"chumpy.ch Ch", "chumpy.reordering Select", "scipy.sparse.csc csc_matrix"} <= names
    assert not any(n.startswith(("os ", "builtins eval", "subprocess")) for n in names)


def test_round_trip_gives_the_same_hand(open_hand, mano_like):
    mano = load_hand_model(mano_like, dtype=torch.float64)
    assert mano.name == "mano-right"
    assert mano.sha256 == open_hand.sha256
    g = torch.Generator().manual_seed(0)
    params = {"global_orient": 0.5 * torch.randn(3, 3, generator=g, dtype=torch.float64),
              "hand_pose": 0.5 * torch.randn(3, 45, generator=g, dtype=torch.float64),
              "betas": torch.randn(3, 10, generator=g, dtype=torch.float64),
              "transl": 0.1 * torch.randn(3, 3, generator=g, dtype=torch.float64)}
    a, b = open_hand(**params), mano(**params)
    assert (a.vertices - b.vertices).abs().max() <= 1e-6
    assert (a.joints - b.joints).abs().max() <= 1e-6
    arrays = load_mano_pickle(mano_like)
    assert arrays["J_regressor"].shape == (16, open_hand.num_vertices)
    assert arrays["f"].dtype == np.int64


class _RunsShell:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_code_in_a_pickle_is_refused_and_never_run(tmp_path):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps({"v_template": _RunsShell(str(marker))}, protocol=2))
    assert any(n.endswith(" system") for n in _globals(evil.read_bytes()))
    with pytest.raises(UnsafePickleError, match=r"(posix|os|nt)\.system"):
        load_hand_model(evil)
    with pytest.raises(UnsafePickleError):
        load_mano_pickle(evil)
    assert not marker.exists()


def test_any_other_class_is_refused_by_name(tmp_path):
    path = tmp_path / "ordered.pkl"
    path.write_bytes(pickle.dumps({"v_template": collections.OrderedDict(a=1)}, protocol=2))
    with pytest.raises(UnsafePickleError, match=r"collections\.OrderedDict"):
        load_mano_pickle(path)


def test_truncated_pickle_is_a_clear_value_error(mano_like, tmp_path):
    path = tmp_path / "MANO_RIGHT.pkl"
    path.write_bytes(mano_like.read_bytes()[:5000])
    with pytest.raises(ValueError, match="not a readable MANO pickle"):
        load_hand_model(path)


def test_pickle_without_mano_keys_is_a_clear_error(tmp_path):
    path = tmp_path / "other.pkl"
    path.write_bytes(pickle.dumps({"v_template": np.zeros((3, 3))}, protocol=2))
    with pytest.raises(ValueError, match=r"lacks keys \['shapedirs'"):
        load_hand_model(path)


def test_not_a_dict_and_missing_file_are_clear_errors(tmp_path):
    path = tmp_path / "list.pkl"
    path.write_bytes(pickle.dumps([1, 2, 3], protocol=2))
    with pytest.raises(ValueError, match="expected a dict"):
        load_mano_pickle(path)
    with pytest.raises(FileNotFoundError):
        load_hand_model(tmp_path / "MANO_RIGHT.pkl")
