"""Chumpy-free reading (and writing) of MANO-format ``.pkl`` hand models.

The official ``MANO_RIGHT.pkl`` is a Python-2 pickle whose arrays are chumpy
objects (``chumpy.ch.Ch``, ``chumpy.reordering.Select``) and whose joint
regressor is a ``scipy.sparse.csc_matrix``. Importing chumpy is neither
possible on modern Python nor safe, so a restricted unpickler maps exactly
these classes (plus numpy's array reconstruction) to inert stand-ins that
are converted to plain ``numpy`` arrays. **Any other global in the pickle is
refused** with :class:`UnsafePickleError` — unpickling runs no foreign code.

``save_mano_pickle`` writes a hand model in the same format (protocol 2,
chumpy-like wrappers, sparse regressor), e.g. to test that a MANO file drops
in, without ever needing MANO itself.
"""

from __future__ import annotations

import io
import pickle
import sys
import types
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np


class UnsafePickleError(pickle.UnpicklingError):
    """The pickle references a class or function outside the MANO allow-list."""


class _Stub:
    """Inert stand-in that records the state a pickled object was built with."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._args = args
        self.__dict__.update(kwargs)

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2:  # (dict, slots)
            state = {**(state[0] or {}), **(state[1] or {})}
        if isinstance(state, dict):
            self.__dict__.update(state)
        else:
            self.__dict__["_state"] = state


class _ChStub(_Stub):
    """``chumpy.ch.Ch``: the array lives in attribute ``x``."""

    def to_array(self) -> np.ndarray:
        return np.asarray(_to_array(self.__dict__["x"]))


class _SelectStub(_Stub):
    """``chumpy.reordering.Select``: ``a.ravel()[idxs]`` reshaped to ``preferred_shape``."""

    def to_array(self) -> np.ndarray:
        src = _to_array(self.__dict__["a"]).ravel()
        out = src[np.asarray(self.__dict__["idxs"]).ravel()]
        shape = self.__dict__.get("preferred_shape")
        return out.reshape(shape) if shape is not None else out


class _CscStub(_Stub):
    """``scipy.sparse.csc_matrix`` state (``data``, ``indices``, ``indptr``, ``_shape``)."""

    def to_array(self) -> np.ndarray:
        d = self.__dict__
        shape = d.get("_shape") or d.get("shape")
        data, indices, indptr = (np.asarray(d[k]) for k in ("data", "indices", "indptr"))
        dense = np.zeros(shape, dtype=np.float64)
        for col in range(shape[1]):
            sl = slice(indptr[col], indptr[col + 1])
            dense[indices[sl], col] = data[sl]
        return dense


def _reconstructor(cls: Any, base: Any, state: Any) -> Any:
    """Python-2 ``copy_reg._reconstructor`` restricted to the stand-ins and numpy."""
    if isinstance(cls, type) and issubclass(cls, _Stub):
        return cls.__new__(cls)
    import copyreg

    return copyreg._reconstructor(cls, base, state)  # type: ignore[attr-defined]


def _codecs_encode(text: Any, encoding: str = "utf-8", errors: str = "strict") -> bytes:
    """``_codecs.encode`` restricted to text: Python 3 writes ``bytes`` (numpy array
    data) into protocol-2 pickles as ``_codecs.encode(str, 'latin1')``."""
    if not isinstance(text, str) or not isinstance(encoding, str):
        raise UnsafePickleError("refusing '_codecs.encode' on a non-string argument")
    return text.encode(encoding, errors)


_ALLOWED: dict[tuple[str, str], Any] = {
    ("_codecs", "encode"): _codecs_encode,
    ("chumpy.ch", "Ch"): _ChStub,
    ("chumpy.reordering", "Select"): _SelectStub,
    ("scipy.sparse.csc", "csc_matrix"): _CscStub,
    ("scipy.sparse._csc", "csc_matrix"): _CscStub,
    ("scipy.sparse", "csc_matrix"): _CscStub,
    ("numpy.core.multiarray", "_reconstruct"): "numpy-reconstruct",
    ("numpy._core.multiarray", "_reconstruct"): "numpy-reconstruct",
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    ("copy_reg", "_reconstructor"): _reconstructor,
    ("copyreg", "_reconstructor"): _reconstructor,
    ("__builtin__", "object"): object,
    ("builtins", "object"): object,
}


def _numpy_reconstruct() -> Any:
    try:
        from numpy._core.multiarray import _reconstruct
    except ImportError:  # numpy < 2
        from numpy.core.multiarray import _reconstruct  # type: ignore[no-redef]
    return _reconstruct


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that only resolves the MANO allow-list (see module docstring)."""

    def find_class(self, module: str, name: str) -> Any:
        key = (module, name)
        if key not in _ALLOWED:
            raise UnsafePickleError(
                f"refusing to load global '{module}.{name}' from a hand-model pickle: only "
                "chumpy arrays, scipy csc matrices and numpy arrays are allowed")
        target = _ALLOWED[key]
        return _numpy_reconstruct() if target == "numpy-reconstruct" else target


def _to_array(obj: Any) -> Any:
    if isinstance(obj, (_ChStub, _SelectStub, _CscStub)):
        return obj.to_array()
    return obj


def load_mano_pickle(path: str | Path) -> dict[str, np.ndarray]:
    """Read a MANO-format pickle into plain numpy arrays.

    Returns
    -------
    dict with MANO's keys (``v_template`` (V,3), ``shapedirs`` (V,3,10),
    ``posedirs`` (V,3,135), ``J_regressor`` (16,V) dense, ``weights`` (V,16),
    ``kintree_table`` (2,16), ``f`` (F,3), ``hands_components`` (45,45),
    ``hands_mean`` (45,)) plus any other array-valued entries.

    Raises
    ------
    UnsafePickleError
        If the file references anything outside the allow-list.
    """
    data = Path(path).read_bytes()
    try:
        raw = RestrictedUnpickler(io.BytesIO(data), encoding="latin1").load()
    except UnsafePickleError as exc:
        raise UnsafePickleError(f"{path}: {exc}") from None
    except Exception as exc:  # truncated / not a pickle
        raise ValueError(f"{path}: not a readable MANO pickle ({exc})") from None
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: expected a dict of arrays, got {type(raw).__name__}")
    out: dict[str, np.ndarray] = {}
    for key, value in raw.items():
        value = _to_array(value)
        if isinstance(value, np.ndarray) or isinstance(value, (list, tuple)):
            try:
                out[str(key)] = np.asarray(value)
            except ValueError:
                continue
    if "f" in out:
        out["f"] = out["f"].astype(np.int64)
    return out


# --------------------------------------------------------------------------- writer
@contextmanager
def _fake_modules() -> Any:
    """Temporarily register chumpy/scipy-like classes so pickle can name them."""
    created: list[str] = []

    class Ch:
        def __init__(self, x: np.ndarray) -> None:
            self.x = x

    class Select:
        def __init__(self, a: Any, idxs: np.ndarray, preferred_shape: tuple[int, ...]) -> None:
            self.a = a
            self.idxs = idxs
            self.preferred_shape = preferred_shape

    class csc_matrix:
        def __init__(self, dense: np.ndarray) -> None:
            cols = [np.nonzero(dense[:, c])[0] for c in range(dense.shape[1])]
            self.indices = np.concatenate(cols).astype(np.int32)
            self.indptr = np.concatenate([[0], np.cumsum([len(c) for c in cols])]).astype(np.int32)
            self.data = np.concatenate([dense[c, i] for i, c in enumerate(cols)])
            self._shape = dense.shape
            self.maxprint = 50

    mods = {"chumpy": None, "chumpy.ch": {"Ch": Ch}, "chumpy.reordering": {"Select": Select},
            "scipy.sparse.csc": {"csc_matrix": csc_matrix}}
    saved = {}
    try:
        for name, members in mods.items():
            saved[name] = sys.modules.get(name)
            mod = types.ModuleType(name)
            for attr, cls in (members or {}).items():
                cls.__module__ = name
                cls.__qualname__ = attr
                setattr(mod, attr, cls)
            sys.modules[name] = mod
            created.append(name)
        yield Ch, Select, csc_matrix
    finally:
        for name in created:
            if saved[name] is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = saved[name]


def save_mano_pickle(path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
    """Write hand arrays as a MANO-format pickle (protocol 2, chumpy-like objects).

    ``v_template``, ``shapedirs``, ``weights`` and ``posedirs`` become chumpy
    ``Ch`` objects, ``hands_components`` a ``Select`` view, ``J_regressor`` a
    csc matrix, the rest plain arrays — the same layout as the official file.
    """
    path = Path(path)
    with _fake_modules() as (ch, select, csc):
        out: dict[str, Any] = {}
        for key, value in arrays.items():
            value = np.asarray(value)
            if key in ("v_template", "shapedirs", "weights", "posedirs"):
                out[key] = ch(value.astype(np.float64))
            elif key == "hands_components":
                flat = value.astype(np.float64).ravel()
                out[key] = select(ch(flat), np.arange(flat.size), value.shape)
            elif key == "J_regressor":
                out[key] = csc(value.astype(np.float64))
            elif key == "f":
                out[key] = value.astype(np.uint32)
            else:
                out[key] = value
        out["bs_style"] = "lbs"
        out["bs_type"] = "lrotmin"
        path.write_bytes(pickle.dumps(out, protocol=2))
    return path
