"""Grasp shards as single-image reconstruction samples (hand-root-centric camera frame).

One item per grasp: one of its ``R`` renders, or of the extra views that
``graspfield data add-views`` wrote beside the shards (:mod:`training.data.views`), drawn
uniformly when training (view 0 otherwise), cropped around hand and object
(:mod:`model.pipeline.image_io`; the tight box comes from the projected hand and object
surface points), resized to ``image_size``, and augmented when training (crop scale and
centre jitter, colour jitter, Gaussian blur). The
field targets are the grasp's query points in the **camera frame relative to the hand
root** (the wrist joint), ``R_cam (x - wrist)``, times ``GF_SCALE``; SDFs are invariant under
that rigid motion and only scaled.

Randomness: every choice of an item comes from ``np.random.default_rng([seed, epoch,
index])`` (as :class:`training.dataset.GraspShardDataset`), so resumed runs and DDP ranks
see the same items.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import ImageEnhance, ImageFilter

from model.config import GF_SCALE
from model.pipeline.image_io import (
    DEFAULT_CROP_SCALE,
    crop_resize,
    project_points,
    square_box,
    tight_box,
    to_tensor,
)
from training.data.views import VIEW_KEYS, view_count, views_path
from training.dataset import FAR_PART, GraspShardDataset, read_shard

IMAGE_KEYS = ("rgb", "cam_K", "cam_T")
ITEM_KEYS = ("query_points", "hand_sdf", "object_sdf", "hand_part", "object_points",
             "hand_points", "hand_joints")


def camera_root_transform(cam_T: np.ndarray, wrist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(R, c)`` with ``x_rel = R @ x_world + c``: the camera rotation of ``cam_T`` and the
    translation that puts the wrist (world, metres) at the origin."""
    rot = np.asarray(cam_T, dtype=np.float64)[:3, :3]
    return rot, -(rot @ np.asarray(wrist, dtype=np.float64))


class ImageGraspDataset(GraspShardDataset):
    """Rendered grasps of one split for the image GF (shard reading, index and per-epoch
    seeding as :class:`training.dataset.GraspShardDataset`; items differ).

    Parameters
    ----------
    root : str or Path
        Dataset directory with renders (``rgb``, ``cam_K``, ``cam_T`` per shard).
    split : str
    image_size : int
        Side of the network's input crop, pixels.
    queries_per_grasp : int
        Random subset of the stored query points per item.
    object_points : int
        Object surface points per item (object frame; the known-object variant's input).
    augment : bool
        Training augmentation and a random view; False: view 0, the mean crop, no jitter.
    seed : int
    max_grasps : int, optional
        Only ``max_grasps`` grasps, evenly spaced over the split (as
        :class:`training.dataset.GraspShardDataset`).
    shard_stride : int
        Only the shards whose number is a multiple of ``shard_stride`` (as
        :class:`training.dataset.GraspShardDataset`; default 1: all).
    crop_scale : (float, float)
        Range of the crop side / larger side of the tight box (augmented; mean otherwise).
    crop_shift : float
        Largest centre shift, fraction of the crop side.
    colour : float
        Brightness, contrast and saturation factors are drawn from ``1 ± colour``.
    blur_prob, blur_radius : float
        Probability of a Gaussian blur and its largest radius (pixels of the crop).
    cache_shards : int
        Shards kept open per process.
    extra_keys : tuple of str
        More shard arrays to read for :meth:`grasp` (e.g. hand parameters for evaluation).
    object_inside_fraction : float
        Share of an item's queries drawn from the stored queries inside the object (object
        SDF < 0; the rest uniformly from all), instead of the ~16 % a uniform subset holds.
        Under the L1 loss the predicted SDF at a point is the median of its targets, so a
        field unsure where the object is predicts "outside" everywhere and has no object
        surface; more inside points move that threshold (a share ``f`` instead of ``p``
        weights inside points by about ``f (1 - p) / (p (1 - f))``). 0: uniform subset.
    extra_views : bool
        When augmenting, also draw from the shards' extra views (``<root>/views/``, see
        :mod:`training.data.views`) where they exist; ignored without ``augment``.
    far_fraction : float
        Share of an item's queries drawn uniformly in the hand-root cube of half side
        ``far_half_m`` but outside the scene box that the stored queries cover (the
        surfaces' bounding box padded by ``far_margin_m``), instead of stored queries. The
        stored queries never leave that box, so without these the fields are unsupervised
        over most of the volume the Reconstructor meshes, and the object field grows blobs
        there. Their targets are the distance to the surfaces' box (a lower bound of both
        SDFs, at least ``far_margin_m``, beyond the loss clamp); part -1. Training items
        only (ignored without ``augment``, so validation reads the stored queries). 0: none.
    far_half_m, far_margin_m : float
        The far queries' cube half side (default 0.26 m: the Reconstructor's object box)
        and their margin around the surfaces' box (default 4.5 cm, the build's
        uniform-query padding), metres.

    Notes
    -----
    Items: ``image`` (3, S, S) float32 RGB in [0, 1]; ``query_points`` (Q, 3), ``hand_sdf``,
    ``object_sdf`` (Q,) GF units; ``hand_part`` (Q,) int64 (−1 far from the hand);
    ``object_points`` (N, 3) GF units, object frame; ``hand_joints`` (21, 3) GF units,
    hand-root camera frame, also as ``joints`` with the identity frame ``hand_rotation``
    (3, 3) and ``wrist`` (3,) zeros (the trainer's joint-head loss, decoder
    ``part_joints``); ``cam_rotation`` (3, 3) world→camera; ``wrist_world`` (3,)
    metres; ``crop_box`` (4,) pixels; ``view`` () and ``index`` () int64 (views ``>= R`` are the
    extra views, ``R + v`` for side-file view ``v``).
    """

    def __init__(self, root: str | Path, split: str, image_size: int = 128,
                 queries_per_grasp: int = 2048, object_points: int = 1024,
                 augment: bool = False, seed: int = 0, max_grasps: int | None = None,
                 crop_scale: tuple[float, float] = (1.15, 1.45), crop_shift: float = 0.08,
                 colour: float = 0.3, blur_prob: float = 0.3, blur_radius: float = 1.5,
                 cache_shards: int = 2, extra_keys: tuple[str, ...] = (),
                 extra_views: bool = True, object_inside_fraction: float = 0.0,
                 shard_stride: int = 1, far_fraction: float = 0.0, far_half_m: float = 0.26,
                 far_margin_m: float = 0.045):
        super().__init__(root, split, queries_per_grasp=queries_per_grasp,
                         object_points=object_points, seed=seed, max_grasps=max_grasps,
                         cache_shards=cache_shards, shard_stride=shard_stride)
        self.keys = ITEM_KEYS + IMAGE_KEYS + tuple(extra_keys)
        with np.load(self.paths[0], allow_pickle=False) as npz:
            if "rgb" not in npz.files:
                raise KeyError(f"{self.paths[0]} has no renders (rgb); build the dataset with "
                               "renders")
        self.image_size = int(image_size)
        self.augment = bool(augment)
        self.crop_scale = (float(crop_scale[0]), float(crop_scale[1]))
        self.crop_shift = float(crop_shift)
        self.colour = float(colour)
        self.blur_prob = float(blur_prob)
        self.blur_radius = float(blur_radius)
        if not 0.0 <= object_inside_fraction < 1.0:
            raise ValueError(f"object_inside_fraction must be in [0, 1), got "
                             f"{object_inside_fraction}")
        self.object_inside_fraction = float(object_inside_fraction)
        if not 0.0 <= far_fraction < 1.0:
            raise ValueError(f"far_fraction must be in [0, 1), got {far_fraction}")
        if not 0.0 < far_margin_m < far_half_m:
            raise ValueError(f"need 0 < far_margin_m < far_half_m, got {far_margin_m}, "
                             f"{far_half_m}")
        self.far_fraction = float(far_fraction)
        self.far_half_m = float(far_half_m)
        self.far_margin_m = float(far_margin_m)
        # Extra views per shard (0: none or not used); their arrays are memory-mapped.
        self.extra_view_counts = [view_count(self.root, p.stem) if (augment and extra_views)
                                  else 0 for p in self.paths]
        self._view_arrays: dict[int, dict[str, np.ndarray]] = {}

    @property
    def num_extra_views(self) -> int:
        """Extra views per grasp available to this set (the smallest over its shards)."""
        return min(self.extra_view_counts) if self.extra_view_counts else 0

    def view_arrays(self, s: int, view: int) -> tuple[Mapping[str, np.ndarray], int]:
        """Where view ``view`` of shard ``s`` lives: (arrays with ``rgb``, ``cam_K``,
        ``cam_T``, index along their view axis) — the shard itself for ``view < R``, else
        its side file."""
        arr = self._shard(s)
        renders = int(arr["rgb"].shape[1])
        if view < renders:
            return arr, view
        if s not in self._view_arrays:
            self._view_arrays[s] = read_shard(views_path(self.root, self.paths[s].stem),
                                              VIEW_KEYS)
        return self._view_arrays[s], view - renders

    def grasp(self, i: int) -> tuple[dict[str, np.ndarray], int]:
        """The raw shard arrays and the grasp's row in them (for evaluation)."""
        s, g = self.index[i]
        return self._shard(s), g

    def crop_box(self, arr: Mapping[str, np.ndarray], g: int, view: int,
                 rng: np.random.Generator | None,
                 cams: Mapping[str, np.ndarray] | None = None
                 ) -> tuple[float, float, float, float]:
        """The square crop of grasp ``g``, ``view`` (jittered when ``rng`` is given);
        the camera comes from ``cams`` (``cam_K``, ``cam_T``) when given, else ``arr``."""
        cams = arr if cams is None else cams
        pts = np.concatenate([arr["hand_points"][g][::4], arr["object_points"][g][::4]])
        uv = project_points(pts.astype(np.float64), cams["cam_K"][g][view],
                            cams["cam_T"][g][view])
        if rng is None:
            return square_box(tight_box(uv), DEFAULT_CROP_SCALE)
        scale = rng.uniform(*self.crop_scale)
        shift = tuple(rng.uniform(-self.crop_shift, self.crop_shift, size=2))
        return square_box(tight_box(uv), scale, shift)  # type: ignore[arg-type]

    def _image(self, arr: Mapping[str, np.ndarray], g: int, view: int,
               rng: np.random.Generator | None, cams: Mapping[str, np.ndarray]
               ) -> tuple[torch.Tensor, tuple[float, ...]]:
        box = self.crop_box(arr, g, view, rng, cams)
        crop = crop_resize(np.asarray(cams["rgb"][g][view]), box, self.image_size)
        if rng is not None:
            lo, hi = 1.0 - self.colour, 1.0 + self.colour
            for enhancer in (ImageEnhance.Brightness, ImageEnhance.Contrast, ImageEnhance.Color):
                crop = enhancer(crop).enhance(float(rng.uniform(lo, hi)))
            if rng.uniform() < self.blur_prob:
                radius = float(rng.uniform(0.3, self.blur_radius))
                crop = crop.filter(ImageFilter.GaussianBlur(radius))
        return to_tensor(crop), box

    def query_subset(self, arr: Mapping[str, np.ndarray], g: int,
                     rng: np.random.Generator) -> np.ndarray:
        """Sorted indices of the item's ``queries_per_grasp`` stored queries (uniform, or
        with ``object_inside_fraction`` of them inside the object)."""
        total_q = arr["query_points"].shape[1]
        n = self.queries_per_grasp
        n_in = int(round(self.object_inside_fraction * n))
        inside = (np.flatnonzero(np.asarray(arr["object_sdf"][g]) < 0) if n_in > 0
                  else np.zeros(0, dtype=np.int64))
        if len(inside) == 0:
            return np.sort(rng.choice(total_q, size=n, replace=n > total_q))
        picked_in = rng.choice(inside, size=n_in, replace=n_in > len(inside))
        rest = rng.choice(total_q, size=n - n_in, replace=n - n_in > total_q)
        return np.sort(np.concatenate([picked_in, rest]))

    def far_queries(self, surface_gf: np.ndarray, n: int, rng: np.random.Generator,
                    max_rounds: int = 8) -> tuple[np.ndarray, np.ndarray]:
        """Up to ``n`` points (k, 3) uniform in the cube of half side ``far_half_m`` (GF units)
        outside the box of ``surface_gf`` (M, 3) padded by ``far_margin_m``, and their
        distance to the unpadded box (k,), GF units: a lower bound of the hand and object
        SDFs there. Rejection sampling, at most ``max_rounds`` rounds (k < n only when the
        padded box fills nearly all of the cube)."""
        lo, hi = surface_gf.min(axis=0), surface_gf.max(axis=0)
        pad = self.far_margin_m * GF_SCALE
        half = self.far_half_m * GF_SCALE
        kept: list[np.ndarray] = []
        have = 0
        for _ in range(max_rounds):
            if have >= n:
                break
            cand = rng.uniform(-half, half, size=(2 * n, 3))
            out = np.any((cand < lo - pad) | (cand > hi + pad), axis=1)
            kept.append(cand[out])
            have += int(out.sum())
        points = np.concatenate(kept)[:n] if kept else np.zeros((0, 3))
        dist = np.linalg.norm(np.maximum(np.maximum(lo - points, points - hi), 0.0), axis=1)
        return points.astype(np.float32), dist.astype(np.float32)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        s, g = self.index[i]
        arr = self._shard(s)
        rng = np.random.default_rng([self.seed, self.epoch, i])
        views = int(arr["rgb"].shape[1]) + self.extra_view_counts[s]
        view = int(rng.integers(views)) if self.augment else 0
        cams, local_view = self.view_arrays(s, view)
        image, box = self._image(arr, g, local_view, rng if self.augment else None, cams)
        wrist = np.asarray(arr["hand_joints"][g][0], dtype=np.float64)
        rot, shift = camera_root_transform(cams["cam_T"][g][local_view], wrist)

        def to_frame(x: np.ndarray) -> torch.Tensor:
            rel = np.asarray(x, dtype=np.float64) @ rot.T + shift
            return torch.from_numpy((rel * GF_SCALE).astype(np.float32))

        sel = self.query_subset(arr, g, rng)
        part = arr["hand_part"][g][sel].astype(np.int64)
        part[part == FAR_PART] = -1
        queries = to_frame(arr["query_points"][g][sel])
        hand_sdf = torch.from_numpy(arr["hand_sdf"][g][sel].astype(np.float32)
                                    * np.float32(GF_SCALE))
        object_sdf = torch.from_numpy(arr["object_sdf"][g][sel].astype(np.float32)
                                      * np.float32(GF_SCALE))
        n_far = int(round(self.far_fraction * len(sel))) if self.augment else 0
        if n_far:
            surface = to_frame(np.concatenate([arr["hand_points"][g],
                                               arr["object_points"][g]])).numpy()
            far, bound = self.far_queries(surface, n_far, rng)
            k = len(far)  # they replace k stored queries drawn at random (``sel`` is sorted)
            if k:
                keep = np.sort(rng.permutation(len(sel))[:len(sel) - k])
                kt = torch.from_numpy(keep)
                queries = torch.cat([queries[kt], torch.from_numpy(far)])
                hand_sdf = torch.cat([hand_sdf[kt], torch.from_numpy(bound)])
                object_sdf = torch.cat([object_sdf[kt], torch.from_numpy(bound)])
                part = np.concatenate([part[keep], np.full(k, -1, dtype=np.int64)])
        n_obj = arr["object_points"].shape[1]
        obj_sel = np.sort(rng.choice(n_obj, size=self.num_object_points,
                                     replace=self.num_object_points > n_obj))
        obj = arr["object_points"][g][obj_sel].astype(np.float32) * np.float32(GF_SCALE)
        joints = to_frame(arr["hand_joints"][g])
        return {
            "image": image,
            "query_points": queries,
            "hand_sdf": hand_sdf,
            "object_sdf": object_sdf,
            "hand_part": torch.from_numpy(part),
            "object_points": torch.from_numpy(obj),
            "hand_joints": joints,
            # The trainer's joint-head loss (decoder ``part_joints``) reads ``joints`` in the
            # frame (``hand_rotation``, ``wrist``): here the identity at the root, since the
            # query points are already hand-root-relative.
            "joints": joints,
            "hand_rotation": torch.eye(3),
            "wrist": torch.zeros(3),
            "cam_rotation": torch.from_numpy(rot.astype(np.float32)),
            "wrist_world": torch.from_numpy(wrist.astype(np.float32)),
            "crop_box": torch.tensor(box, dtype=torch.float32),
            "view": torch.tensor(view, dtype=torch.int64),
            "index": torch.tensor(i, dtype=torch.int64),
        }


def image_splits(config: Mapping[str, Any], root: str | Path, seed: int
                 ) -> tuple[ImageGraspDataset, ImageGraspDataset | None]:
    """Train (augmented) and validation (plain, ``data.val_grasps``) sets of a preset's
    ``data`` section: ``image_size``, ``queries_per_grasp``, ``object_points``,
    ``augment`` (default true), ``extra_views`` (default true: draw training images from
    the extra views too where ``graspfield data add-views`` wrote them),
    ``object_inside_fraction`` and ``far_fraction`` (default 0; training set only),
    ``train_shard_stride``
    (default 1; train only the shards whose number it divides) and optional
    ``crop_scale``, ``crop_shift``, ``colour``, ``blur_prob``. The validation set is None
    when the dataset has no val split."""
    dcfg = config["data"]
    common: dict[str, Any] = {
        "image_size": int(dcfg.get("image_size", 128)),
        "queries_per_grasp": int(dcfg["queries_per_grasp"]),
        "object_points": int(dcfg["object_points"]),
    }
    aug = {k: dcfg[k] for k in ("crop_scale", "crop_shift", "colour", "blur_prob") if k in dcfg}
    train = ImageGraspDataset(root, "train", augment=bool(dcfg.get("augment", True)), seed=seed,
                              extra_views=bool(dcfg.get("extra_views", True)),
                              object_inside_fraction=float(dcfg.get("object_inside_fraction", 0.0)),
                              shard_stride=int(dcfg.get("train_shard_stride", 1)),
                              far_fraction=float(dcfg.get("far_fraction", 0.0)),
                              **common, **aug)
    try:
        val: ImageGraspDataset | None = ImageGraspDataset(
            root, "val", augment=False, seed=seed + 1,
            max_grasps=int(dcfg.get("val_grasps", 256)), **common)
    except FileNotFoundError:
        val = None
    return train, val
