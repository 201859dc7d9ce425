"""Grasp-sample shards (docs/DATA_FORMAT.md) as a torch ``Dataset`` in the GF frame.

Shards are read with ``np.load(..., allow_pickle=False)``. Members stored uncompressed
(``np.savez``) are memory-mapped straight out of the ``.npz`` (no copy of the 40,000-point
arrays); compressed members are loaded once per shard and kept in a small LRU cache.

Every random choice of an item (query subset, encoder point subsets, rotation) comes from
``np.random.default_rng([seed, epoch, index])``: an item depends only on those three
numbers, not on worker processes or the order of reads, which makes resumed runs and DDP
ranks reproducible.
"""

from __future__ import annotations

import json
import zipfile
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial.transform import Rotation
from torch.utils.data import Dataset

from model.config import GF_SCALE

FIELD_KEYS = ("query_points", "hand_sdf", "object_sdf", "hand_part")
CLOUD_KEYS = ("object_points", "hand_points")
PARAM_KEYS = ("global_orient", "hand_pose", "betas", "transl", "hand_joints")
FAR_PART = 255


def _npz_member_mmap(path: Path, zf: zipfile.ZipFile, key: str) -> np.ndarray | None:
    """Memory-map member ``key.npy`` of an uncompressed npz; None if it is compressed."""
    info = zf.getinfo(f"{key}.npy")
    if info.compress_type != zipfile.ZIP_STORED:
        return None
    with path.open("rb") as fh:
        fh.seek(info.header_offset)
        local = fh.read(30)
        name_len = int.from_bytes(local[26:28], "little")
        extra_len = int.from_bytes(local[28:30], "little")
        fh.seek(info.header_offset + 30 + name_len + extra_len)
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
        else:
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
        if dtype.hasobject:
            raise ValueError(f"{path}:{key} holds Python objects; refusing to read it")
        offset = fh.tell()
    order = "F" if fortran else "C"
    return np.memmap(path, dtype=dtype, mode="r", shape=shape, order=order, offset=offset)


def read_shard(path: str | Path, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Arrays ``keys`` of one shard (memory-mapped where stored uncompressed).

    Parameters
    ----------
    path : str or Path
        A ``shards/<split>-<k>.npz`` file.
    keys : tuple of str
        Member names (without ``.npy``).
    """
    path = Path(path)
    out: dict[str, np.ndarray] = {}
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        missing = [k for k in keys if f"{k}.npy" not in names]
        if missing:
            raise KeyError(f"{path} lacks {missing}")
        for key in keys:
            arr = _npz_member_mmap(path, zf, key)
            if arr is not None:
                out[key] = arr
    rest = [k for k in keys if k not in out]
    if rest:
        with np.load(path, allow_pickle=False) as npz:
            for key in rest:
                out[key] = npz[key]
    return out


def shard_paths(root: str | Path, split: str) -> list[Path]:
    """Shard files of ``split`` in the order of ``manifest.json`` (or sorted by name)."""
    root = Path(root)
    manifest = root / "manifest.json"
    names: list[str] | None = None
    if manifest.is_file():
        names = json.loads(manifest.read_text()).get("splits", {}).get(split)
    if names is None:
        return sorted((root / "shards").glob(f"{split}-*.npz"))
    return [root / "shards" / (n if n.endswith(".npz") else f"{n}.npz") for n in names]


def shard_number(path: str | Path) -> int:
    """The number of a shard file (``shards/train-00042.npz`` -> 42)."""
    stem = Path(path).name.removesuffix(".npz")
    head, _, number = stem.rpartition("-")
    if not head or not number.isdigit():
        raise ValueError(f"not a shard name: {Path(path).name!r} (expected SPLIT-NNNNN.npz)")
    return int(number)


def strided_shards(paths: list[Path], stride: int) -> list[Path]:
    """The shards of ``paths`` whose number ``stride`` divides (all of them, names unread,
    for a stride of 1); raises ValueError for a stride below 1."""
    if int(stride) < 1:
        raise ValueError(f"shard_stride must be >= 1, got {stride}")
    if int(stride) == 1:  # any names work without a stride
        return list(paths)
    return [p for p in paths if shard_number(p) % int(stride) == 0]


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniform random rotation matrix (3, 3) from ``rng`` (normalised Gaussian quaternion)."""
    q = rng.normal(size=4)
    return Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()


def evenly_spaced(items: list, count: int | None) -> list:
    """``count`` items evenly spaced over ``items`` (starting with the first), or all of them
    when ``count`` is None or not smaller. Splits are stored category by category, so the
    first ``count`` would cover only the first categories."""
    if count is None or count >= len(items):
        return list(items)
    m = max(int(count), 0)
    return [items[i] for i in (np.arange(m) * len(items)) // max(m, 1)]


class GraspShardDataset(Dataset):
    """Grasps of one split, one item per grasp, in the GF frame.

    Parameters
    ----------
    root : str or Path
        Dataset directory (``manifest.json``, ``shards/``).
    split : str
        ``train``, ``val`` or ``test``.
    queries_per_grasp : int
        Q, size of the random query subset per item (0: no field arrays).
    object_points, hand_points : int
        Encoder input points per cloud (random subsets of the stored P).
    rotate : bool
        Random rotation about the object centre (the object-frame origin).
    seed : int
        Base seed of all per-item randomness.
    with_params : bool
        Also return hand parameters (baseline training), rotated consistently.
    max_grasps : int, optional
        Use only ``max_grasps`` grasps, evenly spaced over the split in shard order (a
        fixed validation or evaluation subset). Shards are category-major, so the first
        ``max_grasps`` would cover only the first categories.
    shard_stride : int
        Use only the shards whose number (``train-00042`` is 42) is a multiple of
        ``shard_stride`` (default 1: all). Every category spans several consecutive
        shards, so a stride keeps every category; the choice depends on the shard names
        only, so a partly built dataset and the finished one select the same shards.
    cache_shards : int
        Loaded (compressed) shards kept in memory per process.
    with_frame : bool
        Also return the hand's root frame in the GF frame (hand-frame decoders).

    Notes
    -----
    Items are dicts of tensors: ``object_points`` (N_obj, 3), ``hand_points`` (N_hand, 3),
    ``query_points`` (Q, 3), ``hand_sdf`` (Q,), ``object_sdf`` (Q,) float32 GF frame / GF
    units; ``hand_part`` (Q,) int64 with −1 far from the hand; with ``with_params``
    ``global_orient`` (3,) axis-angle, ``hand_pose`` (45,), ``betas`` (10,),
    ``transl`` (3,) **metres**; with ``with_frame`` ``hand_rotation`` (3, 3) (global
    orientation as a matrix), ``wrist`` (3,) (wrist joint, GF units) and ``joints`` (21, 3)
    (all hand joints, OpenPose order as stored, GF units), rotated with the
    scene; and ``index`` () int64.
    """

    def __init__(
        self,
        root: str | Path,
        split: str,
        queries_per_grasp: int = 20000,
        object_points: int = 3000,
        hand_points: int = 3000,
        rotate: bool = False,
        seed: int = 0,
        with_params: bool = False,
        max_grasps: int | None = None,
        cache_shards: int = 2,
        with_frame: bool = False,
        shard_stride: int = 1,
    ):
        self.root = Path(root)
        self.split = split
        self.queries_per_grasp = int(queries_per_grasp)
        self.num_object_points = int(object_points)
        self.num_hand_points = int(hand_points)
        self.rotate = bool(rotate)
        self.seed = int(seed)
        self.with_params = bool(with_params)
        self.with_frame = bool(with_frame)
        self.epoch = 0
        self.cache_shards = max(int(cache_shards), 1)
        self.keys = CLOUD_KEYS + (FIELD_KEYS if self.queries_per_grasp > 0 else ())
        self.keys += PARAM_KEYS if self.with_params or self.with_frame else ()
        stride = int(shard_stride)
        self.paths = strided_shards(shard_paths(self.root, split), stride)
        if not self.paths:
            raise FileNotFoundError(f"no {split} shards under {self.root / 'shards'}"
                                    + (f" with a number divisible by {stride}"
                                       if stride > 1 else ""))
        index: list[tuple[int, int]] = []
        for s, path in enumerate(self.paths):
            with np.load(path, allow_pickle=False) as npz:
                count = int(npz["object_index"].shape[0])
            index += [(s, g) for g in range(count)]
        self.index = evenly_spaced(index, max_grasps)
        self._cache: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()

    def __len__(self) -> int:
        return len(self.index)

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch whose per-item randomness ``__getitem__`` draws."""
        self.epoch = int(epoch)

    def _shard(self, s: int) -> dict[str, np.ndarray]:
        if s in self._cache:
            self._cache.move_to_end(s)
            return self._cache[s]
        arrays = read_shard(self.paths[s], self.keys)
        self._cache[s] = arrays
        while len(self._cache) > self.cache_shards:
            self._cache.popitem(last=False)
        return arrays

    @staticmethod
    def _subset(rng: np.random.Generator, total: int, num: int) -> np.ndarray:
        idx = rng.choice(total, size=num, replace=num > total)
        return np.sort(idx)  # sorted reads are faster on memory maps; order is irrelevant

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        s, g = self.index[i]
        arr = self._shard(s)
        rng = np.random.default_rng([self.seed, self.epoch, i])
        # A separate stream for the rotation: the subsets do not depend on ``rotate``.
        rot = random_rotation(np.random.default_rng([self.seed, self.epoch, i, 1])) \
            if self.rotate else np.eye(3)
        item: dict[str, Any] = {"index": torch.tensor(i, dtype=torch.int64)}

        def points(key: str, num: int) -> torch.Tensor:
            cloud = arr[key][g]
            sel = cloud[self._subset(rng, cloud.shape[0], num)].astype(np.float64)
            return torch.from_numpy((sel @ rot.T * GF_SCALE).astype(np.float32))

        item["object_points"] = points("object_points", self.num_object_points)
        item["hand_points"] = points("hand_points", self.num_hand_points)
        if self.queries_per_grasp > 0:
            sel = self._subset(rng, arr["query_points"].shape[1], self.queries_per_grasp)
            q = arr["query_points"][g][sel].astype(np.float64)
            item["query_points"] = torch.from_numpy((q @ rot.T * GF_SCALE).astype(np.float32))
            for key in ("hand_sdf", "object_sdf"):
                sdf = arr[key][g][sel].astype(np.float32) * np.float32(GF_SCALE)
                item[key] = torch.from_numpy(sdf)
            part = arr["hand_part"][g][sel].astype(np.int64)
            part[part == FAR_PART] = -1
            item["hand_part"] = torch.from_numpy(part)
        if self.with_params:
            item.update(self._params(arr, g, rot))
        if self.with_frame:
            orient = Rotation.from_rotvec(np.asarray(arr["global_orient"][g], dtype=np.float64))
            wrist = np.asarray(arr["hand_joints"][g][0], dtype=np.float64)
            item["hand_rotation"] = torch.from_numpy((rot @ orient.as_matrix()).astype(np.float32))
            item["wrist"] = torch.from_numpy((rot @ wrist * GF_SCALE).astype(np.float32))
            joints = np.asarray(arr["hand_joints"][g], dtype=np.float64)
            item["joints"] = torch.from_numpy((joints @ rot.T * GF_SCALE).astype(np.float32))
        return item

    @staticmethod
    def _params(arr: dict[str, np.ndarray], g: int, rot: np.ndarray) -> dict[str, torch.Tensor]:
        # Rotating the scene about the origin: the wrist (root joint) w = j0(betas) + transl
        # moves to R w, and the global orientation composes with R; j0 = w - transl.
        orient = np.asarray(arr["global_orient"][g], dtype=np.float64)
        transl = np.asarray(arr["transl"][g], dtype=np.float64)
        wrist = np.asarray(arr["hand_joints"][g][0], dtype=np.float64)
        new_orient = (Rotation.from_matrix(rot) * Rotation.from_rotvec(orient)).as_rotvec()
        new_transl = rot @ wrist - (wrist - transl)
        return {
            "global_orient": torch.from_numpy(new_orient.astype(np.float32)),
            "hand_pose": torch.from_numpy(np.array(arr["hand_pose"][g], dtype=np.float32)),
            "betas": torch.from_numpy(np.array(arr["betas"][g], dtype=np.float32)),
            "transl": torch.from_numpy(new_transl.astype(np.float32)),
        }


def dataset_object_ids(root: str | Path) -> list[str]:
    """Object ids of a dataset, by object index: from ``manifest.json``, or from the build's
    ``plan.json`` while the build is still running (same ids, same order), so that a split
    built on its own (``graspfield data build --split test``) can be evaluated."""
    root = Path(root)
    for name in ("manifest.json", "plan.json"):
        path = root / name
        if path.is_file():
            return [str(o["id"]) for o in json.loads(path.read_text())["objects"]]
    raise FileNotFoundError(f"{root} has neither manifest.json nor plan.json")


def manifest_info(root: str | Path) -> dict[str, Any]:
    """``hand_model`` and the sha256 of ``manifest.json`` (the dataset card hash)."""
    import hashlib

    path = Path(root) / "manifest.json"
    if not path.is_file():
        return {"hand_model": {"name": None, "sha256": None}, "dataset_sha256": None}
    raw = path.read_bytes()
    manifest = json.loads(raw)
    return {
        "hand_model": manifest.get("hand_model", {"name": None, "sha256": None}),
        "dataset_sha256": hashlib.sha256(raw).hexdigest(),
    }
