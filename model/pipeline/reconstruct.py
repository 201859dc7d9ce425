"""``Reconstructor``: one RGB image -> hand mesh, object mesh, fitted hand (GF-MANO), metrics.

Pipeline (the paper's §3.3 and appendix; the image GF of :mod:`model.nets.image`):

1. ``preprocess``: RGB, a square box around hand and object (the caller's ``box``, else
   the foreground box: pixels that differ from the border colour), ``crop_scale`` × its
   larger side, resized to the network's input size — the crop used in training
   (:mod:`model.pipeline.image_io`);
2. ``encode``: the image code (and, for the known-object variant, the object code of the
   caller's object points, centred at their centroid);
3. ``hand_mesh`` / ``object_mesh``: adaptive two-stage meshing of each SDF (bf16 autocast,
   4k-point chunks) in a box around the hand root; part labels at the hand vertices;
4. ``fit`` (optional): per-part Chamfer fit of the hand model to the field's hand surface
   (:func:`model.pipeline.fitting.fit_hand`) and to the network's joint head when it has
   one, which also gives the 21 joints;
5. ``refine`` (optional, with the fit): the fitted hand refined against the field's object
   mesh (:func:`model.pipeline.refine.refine_hands`, the grasp Generator's refinement):
   pushed out of it, its finger pads that are near it pulled onto its surface;
6. ``metrics``: contact, penetration depth and intersection volume of the field's hand
   (and the fitted hand) against the field's object.

**Frame and units of every output**: camera axes (OpenCV: x right, y down, z forward),
origin at the hand root (the wrist joint), metres — the paper's hand-root-centric frame
(:data:`model.pipeline.results.RECONSTRUCTION_FRAME`).
"""

from __future__ import annotations

import concurrent.futures
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from PIL import Image

from model.geometry.frames import GF_SCALE
from model.geometry.meshing import extract_mesh
from model.hand import HandModel, load_hand_model
from model.metrics.solid import Solid
from model.pipeline.field import LatentField, vertex_parts
from model.pipeline.fitting import FitConfig
from model.pipeline.fitting import fit_hand as fit_hand_model
from model.pipeline.image_io import (
    DEFAULT_CROP_SCALE,
    Box,
    crop_resize,
    foreground_box,
    square_box,
    to_tensor,
)
from model.pipeline.refine import CloudSDF, RefineConfig, refine_hands
from model.pipeline.results import FittedHand, HandParams, ReconstructionResult
from model.runtime import torch_threads, with_precision

TASK = "hand_object_reconstruction"
HAND_BOX_M = 0.25
"""Half side (metres) of the hand's meshing box around the root: a hand is < 22 cm long."""
OBJECT_BOX_M = 1.0 / GF_SCALE
"""Half side (metres) of the object's meshing box: the whole GF cube [-1, 1]³."""
MIN_HAND_VERTICES = 50
RECON_FIT = {"num_inits": 2, "rigid_steps": 20, "full_steps": 80, "num_points": 600,
             "keypoint_weight": 16.0}
"""The hand fit's defaults here: lighter than :class:`FitConfig`'s (4 initialisations of
30 + 120 steps on 800 points), which took 3.5 s of a 7.5 s ``POST /reconstruct`` on one
shared thread (measured with the session-4 network, docs/MODEL_CARD.md). The keypoint
weight is 16 (:class:`FitConfig`: 1): the joint head is the better guide, since the part
head labels only ~59 % of the val queries right. With gf-recon-v1 v1.2 on 20 val images,
unrefined GF-MANO, aligned, weight 1 / 4 / 16 / 64 / 256: hand Chamfer 1.61 / 1.54 / 1.51 /
1.50 / 1.50 cm², joints 2.30 / 2.23 / 2.21 / 2.21 / 2.21 cm; 4 initialisations of 30 + 120
steps at weight 16 gave 1.52 cm² and 2.22 cm (docs/MODEL_CARD.md, session 18)."""

RECON_HAND_LEVEL_M = 0.003
"""The hand surface is meshed 3 mm outside the hand SDF's zero level set. A single image
leaves the fingers uncertain, and an SDF regressed under that uncertainty is too large near
thin parts: the zero level set of gf-recon-v1 is a thinned hand (the paper protocol's
alignment scaled it by 1.24 on average to fit the true hand). gf-recon-v1 v1.2 on 20 val
images, hand Chamfer of the field's mesh (GF row) at 0 / 3 / 5 / 7 mm: unaligned 14.0 /
6.7 / 7.8 / 11.7 cm², aligned 4.31 / 2.85 / 2.62 / 2.66 cm²; GF-MANO, fitted to that mesh
and the joint head, 1.51 / 1.52 / 1.51 / 1.50 cm² (docs/MODEL_CARD.md, session 19)."""

RECON_REFINE = {"contact_reach_m": 0.01}
"""The refinement's settings here, over :class:`RefineConfig`'s: finger pads are pulled onto
the field's object only from within 1 cm (the Generator: 2 cm). The object mesh is a blob, and
pulling from farther moved a well-fitted hand off. gf-recon-v1 v1.2, the same fitted hands
refined both ways, 2 cm against 1 cm (docs/MODEL_CARD.md, session 18):
- 20 val images, aligned: hand Chamfer 1.63 against 1.58 cm², joints 2.40 against 2.26 cm,
  0.45 against 0.09 cm³, contact 90 % both.
- 40 test images, aligned: 1.15 against 1.03 cm², joints 2.14 against 2.00 cm; unaligned
  3.56 against 3.09 cm², 3.15 against 2.90 cm; 0.27 against 0.10 cm³, contact 92.5 % both."""

#: The crop ensemble (``ReconstructorConfig.crop_ensemble``): (scale offset, (x, y) shift) of
#: each crop, the scale added to ``crop_scale``, the shift in fractions of the crop's side, as
#: :func:`~model.pipeline.image_io.square_box` takes them. Five scales within training's
#: jitter range (1.15-1.45 around 1.3) times three centres along one diagonal.
CROP_ENSEMBLE: tuple[tuple[float, tuple[float, float]], ...] = tuple(
    (ds, shift) for ds in (0.0, -0.15, -0.08, 0.07, 0.15)
    for shift in ((0.0, 0.0), (0.06, 0.06), (-0.06, -0.06)))


@dataclass
class _ObjectStage:
    """What :meth:`Reconstructor._object_stage` computed: the object mesh (metres), its
    seconds, and optionally the refinement's object SDF with its seconds."""

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    seconds: float
    refine_sdf: CloudSDF | None = None
    refine_sdf_seconds: float = 0.0


@dataclass
class ReconstructorConfig:
    """Inference settings.

    Attributes
    ----------
    resolution : grid points per axis of each meshing stage (paper: 128; 64 by default for
        latency: the second stage re-grids the hand's own box, ~3 mm spacing)
    object_resolution : grid points per axis of the object mesh's second stage (None:
        ``resolution``). 48 (session 27) against 64, gf-recon-v1 on 20 test images (one in
        three of the first 60): object Chamfer 28.13 against 28.25 cm² mean, unaligned
        (paired -0.12 +- 0.10), ~5.2k against ~9.4k vertices, the object mesh 0.45 against
        0.57 s; a whole reconstruction 0.93x the time paired (8 images x 2 rounds, 2
        threads: 2.00 against 2.16 s median), as the object mesh is what the overlapped fit
        waits for; the returned hand, refined against the coarser mesh, moved 2.8 mm and
        kept its rows (hand Chamfer 1.056 against 1.063 cm² aligned, contact 100 % both).
        40: 28.07 cm², 0.42 s
    initial_resolution : cells per axis of the coarsest adaptive grid (>= 32)
    first_stage_resolution : grid points per axis of the adaptive first stage of both meshes,
        whose only use is the box the second stage re-grids (None: ``resolution``, as the
        paper; see :func:`~model.geometry.meshing.extract_mesh`). 33 (the default) is the
        coarsest start grid alone, evaluated densely: with gf-recon-v1 on 20 val images the
        same Table-2 rows within 0.01 cm² (hand Chamfer 4.31 / 1.51 / 1.51 cm² for GF,
        GF-MANO, GF-MANO+R against 4.31 / 1.51 / 1.58 with the paper's first stage, object
        233 against 234 cm²) for ~30 % fewer queries (docs/MODEL_CARD.md, session 19)
    mode : "adaptive" or "dense" (the paper's two 128³ grids)
    bf16 : bfloat16 for the decoder's hidden layers; None (the default): where the hardware
        computes it natively, float32 elsewhere (:func:`model.runtime.resolve_bf16`)
    chunk_size : points per decoder call
    lipschitz : assumed gradient bound of the SDFs for adaptive meshing. 0.25 (session 24)
        gave the very meshes of 1.0 (same vertices and faces, hand and object, 24 test
        images of gf-recon-v1) with 45 % fewer hand and 47 % fewer object queries (hand
        ~72k against ~132k, object ~71k against ~134k); 0.125 also gave the same meshes
    crop_scale : crop side / larger side of the hand+object box (training's mean)
    object_radius_m : the object SDF is read as "outside" farther than this from the hand
        root (``max(sdf - level, |x| - r)``) and meshed in that cube: training queries lie in the
        hand+object box grown by 3 cm, and beyond it the field is unsupervised (measured
        with gf-recon-v1: without the bound its object mesh was a sheet 14–37 cm from the
        root). None: the whole GF cube, unbounded
    hand_level_m : the hand surface is meshed where the hand SDF equals this (metres; positive:
        outside the zero level set). See :data:`RECON_HAND_LEVEL_M`
    object_level_m : the object surface is meshed where the object SDF equals this (metres;
        negative: inside). The stage-2/3 training draws a quarter of its queries inside the
        object, and the field then predicts "inside" where it is about a quarter sure: its
        zero level set is a blob far larger than the object. Measured with gf-recon-v1 v1.1
        on 32 val images, object Chamfer mean / median (cm², unaligned) at 0, -0.25, -0.5,
        -0.75 mm: 137 / 105, 105 / 66, 119 / 31, 90 / 21 (largest side 27, 21, 13, 8 cm);
        at -2 mm no object surface is left. v1.2 (default -0.5 mm): -0.75 mm left its refined
        hand touching the object in 65 % of 20 val images, -0.5 mm in 90 % (hand Chamfer
        1.31 against 1.38 cm², aligned; docs/MODEL_CARD.md)
    fit : settings of the hand fit (default :data:`RECON_FIT`)
    joint_head : when the network has a joint head (``model.joint_head``), fit the hand to
        its 21 predicted joints as well as to the field's hand surface, starting from the
        wrist frame they give (``fit.keypoint_weight`` weighs them)
    refine : refine the fitted hand against the field's object mesh (stage 5 of the module
        doc); off gives the paper's GF-MANO
    refine_config : settings of that refinement (:data:`RECON_REFINE`: the Generator's
        defaults with a 1 cm contact reach instead of 2 cm, and the 3 cm snap; a 3 cm reach
        and a 10 cm snap gave more contact, 97.5 against 92.5 %, but a worse hand, on 40
        test images with gf-recon-v1 v1.1, docs/MODEL_CARD.md)
    refine_points : object-surface samples the refinement reads (its signed distance grid
        and its snap to contact)
    metrics : compute contact / penetration metrics
    overlap : with two or more torch threads, mesh the object and build the refinement's
        object SDF of it in a second thread while the hand is fitted (the same meshes, fit
        and refinement; ``timings["object_mesh_wait"]`` is how long the fit then waited for
        them, ``timings["refine_sdf"]`` that SDF's seconds)
    crop_ensemble : encode the image in the 15 :data:`CROP_ENSEMBLE` crops (5 scales times
        3 centres around the mean crop, within training's crop jitter) and decode the mean of
        their latents; off: the mean crop alone. The joint head is linear in the latent, so
        this averages its joints over the crops
    """

    resolution: int = 64
    object_resolution: int | None = 48
    initial_resolution: int = 32
    first_stage_resolution: int | None = 33
    mode: str = "adaptive"
    bf16: bool | None = None
    chunk_size: int = 4096
    lipschitz: float = 0.25
    crop_scale: float = DEFAULT_CROP_SCALE
    object_radius_m: float | None = 0.25
    hand_level_m: float = RECON_HAND_LEVEL_M
    object_level_m: float = -0.0005
    fit: FitConfig = field(default_factory=lambda: FitConfig(**RECON_FIT))
    joint_head: bool = True
    refine: bool = True
    refine_config: RefineConfig = field(default_factory=lambda: RefineConfig(**RECON_REFINE))
    refine_points: int = 3000
    metrics: bool = True
    overlap: bool = True
    crop_ensemble: bool = True


def as_rgb_array(image: ArrayLike | Image.Image) -> NDArray[np.uint8]:
    """An image as (H, W, 3) uint8 RGB: PIL images of any mode are converted; arrays may be
    (H, W) grey, (H, W, 3) RGB or (H, W, 4) RGBA (alpha dropped), uint8 or float in [0, 1]."""
    if isinstance(image, Image.Image):
        return np.asarray(image.convert("RGB"), dtype=np.uint8)
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        arr = np.clip(np.asarray(arr, dtype=np.float64) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if arr.ndim == 2:
        arr = np.repeat(arr[..., None], 3, axis=2)
    if arr.ndim != 3 or arr.shape[2] not in (3, 4) or min(arr.shape[:2]) < 1:
        raise ValueError(f"image must be (H, W), (H, W, 3) or (H, W, 4), got {arr.shape}")
    return np.ascontiguousarray(arr[..., :3])


class Reconstructor:
    """Single-image hand-object reconstruction from an image-GF checkpoint.

    Parameters
    ----------
    net : ImageGraspField (eval mode)
    metadata : checkpoint metadata record
    hand : HandModel, optional (default: the bundled open hand)
    config : ReconstructorConfig, optional
    """

    def __init__(self, net: torch.nn.Module, metadata: dict[str, Any] | None = None,
                 hand: HandModel | None = None, config: ReconstructorConfig | None = None) -> None:
        self.net = net.eval()
        self.metadata = dict(metadata or {})
        self.hand = hand or load_hand_model()
        self.config = with_precision(config or ReconstructorConfig(), self.net)
        data_cfg = (self.metadata.get("config") or {}).get("data", {})
        self.image_size = int(data_cfg.get("image_size", 128))
        self.num_object_points = int(data_cfg.get("object_points", 1024))
        self.checkpoint_path: str | None = None

    @classmethod
    def from_checkpoint(cls, path: str | Path, hand: HandModel | None = None,
                        config: ReconstructorConfig | None = None) -> Reconstructor:
        """Load an image-GF checkpoint (``model.type: gf_image``; safetensors, never unpickled)."""
        from model.checkpoint import load_checkpoint

        loaded = load_checkpoint(path)
        if not hasattr(loaded.model, "image_encoder"):
            raise ValueError(f"{path}: not an image (reconstruction) checkpoint")
        rec = cls(loaded.model, loaded.metadata, hand, config)
        rec.checkpoint_path = str(path)
        return rec

    @property
    def needs_object(self) -> bool:
        """True for the known-object variant: ``reconstruct`` needs ``object_points``."""
        return bool(getattr(self.net, "needs_object", False))

    @property
    def info(self) -> dict[str, Any]:
        """Name, version, task, hand model, config summary and evaluation table."""
        meta = self.metadata
        cfg = meta.get("config") or {}
        model_cfg = cfg.get("model", {})
        return {
            "name": Path(self.checkpoint_path or "graspfield-recon").stem,
            "version": meta.get("code_version", "unknown"),
            "task": TASK,
            "hand_model": {"name": (meta.get("hand_model") or {}).get("name", self.hand.name),
                           "sha256": (meta.get("hand_model") or {}).get("sha256")},
            "config": {"image_size": self.image_size,
                       "image_dim": model_cfg.get("image_dim"),
                       "decoder_branches": (model_cfg.get("decoder") or {}).get("branches", 1),
                       "decoder_width": (model_cfg.get("decoder") or {}).get("width"),
                       "known_object": self.needs_object,
                       "training_steps": meta.get("training_steps"),
                       "mode": self.config.mode, "resolution": self.config.resolution,
                       "object_resolution": self.config.object_resolution
                       or self.config.resolution,
                       "hand_level_m": self.config.hand_level_m,
                       "bf16": self.config.bf16, "frame": "hand-root-relative camera frame, m"},
            "evaluation": meta.get("evaluation", {}),
        }

    # ------------------------------------------------------------------ stages
    def preprocess(self, image: ArrayLike | Image.Image, box: Box | None = None,
                   ensemble: bool = False) -> tuple[torch.Tensor, Box]:
        """The network input (K, 3, S, S) and the square mean crop box (pixels).

        ``box`` is a tight box around hand and object ``(x0, y0, x1, y1)``; without it the
        foreground box is used, and the whole image when nothing stands out. K is 1 (the
        mean crop), or with ``ensemble`` ``len(CROP_ENSEMBLE)`` (the mean crop first).
        """
        rgb = as_rgb_array(image)
        h, w = rgb.shape[:2]
        tight = box if box is not None else foreground_box(rgb)
        if tight is None:
            tight = (0.0, 0.0, float(w), float(h))
        scale = float(self.config.crop_scale)
        crops = CROP_ENSEMBLE if ensemble else ((0.0, (0.0, 0.0)),)
        tensors = [to_tensor(crop_resize(rgb, square_box(tight, scale + ds, shift),
                                         self.image_size))[None] for ds, shift in crops]
        return torch.cat(tensors), square_box(tight, scale)

    def encode(self, image_tensor: torch.Tensor, object_points: ArrayLike | None = None,
               seed: int = 0) -> torch.Tensor:
        """Decoder latents (K, D) of K preprocessed crops (K, 3, S, S) of one image (and the
        known object's points, (N, 3) metres in its own frame; centred here and subsampled
        with ``seed``, the same for every crop)."""
        obj = None
        if self.needs_object:
            if object_points is None:
                raise ValueError("this checkpoint needs the object: pass object_points")
            pts = np.asarray(object_points, dtype=np.float64)
            if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 16 or not np.isfinite(pts).all():
                raise ValueError(f"object_points must be finite (N >= 16, 3), got {pts.shape}")
            pts = pts - pts.mean(axis=0)
            idx = np.random.default_rng(seed).choice(len(pts), self.num_object_points,
                                                     replace=len(pts) < self.num_object_points)
            obj = torch.as_tensor(pts[idx] * GF_SCALE, dtype=torch.float32)[None]
            obj = obj.expand(len(image_tensor), -1, -1)
        with torch.no_grad():
            return self.net.encode(image_tensor, obj)

    def predicted_joints(self, latent: torch.Tensor) -> NDArray[np.float64] | None:
        """The joint head's 21 joints (21, 3) of a latent (1, D), metres, hand-root camera
        frame, OpenPose order; None when the network has no joint head."""
        if getattr(self.net, "joint_head", None) is None:
            return None
        with torch.no_grad():
            return self.net.predict_joints(latent)[0].double().numpy() / GF_SCALE

    def _extract(self, field: Any, half_gf: float, level_gf: float = 0.0,
                 resolution: int | None = None):
        """Mesh ``field`` (GF points -> GF units) in the cube of half side ``half_gf`` at
        ``level_gf`` with the config's meshing settings (both meshes share them but the
        second stage's ``resolution``; None: ``config.resolution``)."""
        cfg = self.config
        bounds = (np.full(3, -half_gf), np.full(3, half_gf))
        return extract_mesh(field, bounds, mode=cfg.mode,  # type: ignore[arg-type]
                            level=level_gf, resolution=int(resolution or cfg.resolution),
                            initial_resolution=cfg.initial_resolution,
                            chunk_size=cfg.chunk_size, lipschitz=cfg.lipschitz,
                            first_stage_resolution=cfg.first_stage_resolution)

    def _object_half_gf(self) -> float:
        """Half side (GF units) of the cube the object is meshed in: the object ball's with a
        margin so its surface lies inside, or the whole GF cube when unbounded."""
        radius = self.config.object_radius_m
        r_gf = float(radius) * GF_SCALE if radius is not None else math.inf
        return min(r_gf + 0.02, OBJECT_BOX_M * GF_SCALE)

    def _hand_half_gf(self) -> float:
        """Half side (GF units) of the hand's meshing cube: ``HAND_BOX_M``, or the object's
        cube when that is within 5 cm of it (the default radius), so that both meshes' first
        stages query the same grid and the object's is read from the field's memo."""
        hand = min(HAND_BOX_M * GF_SCALE, 1.0)
        obj = self._object_half_gf()
        return obj if hand <= obj <= hand + 0.05 * GF_SCALE else hand

    def _hand_mesh(self, lf: LatentField):
        return self._extract(lf.sdf("hand_sdf"), self._hand_half_gf(),
                             float(self.config.hand_level_m) * GF_SCALE)

    def _object_mesh(self, lf: LatentField):
        cfg = self.config
        raw = lf.sdf("object_sdf")
        level = float(cfg.object_level_m) * GF_SCALE
        radius = cfg.object_radius_m
        r_gf = float(radius) * GF_SCALE if radius is not None else math.inf

        def bounded(points: np.ndarray) -> np.ndarray:
            values = raw(points) - level
            if radius is not None:
                values = np.maximum(values, np.linalg.norm(points, axis=1) - r_gf)
            return values.astype(np.float32)

        return self._extract(bounded, self._object_half_gf(), resolution=cfg.object_resolution)

    def _fit(self, latent: torch.Tensor, hand_v: NDArray[np.float64], parts: NDArray,
             seed: int, timings: dict[str, float]) -> FittedHand:
        """The hand model fitted to the field's hand mesh (vertices (V, 3) metres, part
        labels (V,)) and, with ``config.joint_head``, to the latent's (1, D) joint head;
        adds ``timings["fit"]``."""
        t = time.perf_counter()
        keypoints = self.predicted_joints(latent) if self.config.joint_head else None
        out = fit_hand_model(self.hand, [hand_v], [parts], self.config.fit, seed=seed,
                             keypoints=None if keypoints is None else keypoints[None])
        timings["fit"] = time.perf_counter() - t
        return self._fitted_hand(out.params, out.vertices, out.joints, float(out.fit_error_m[0]))

    def _fitted_hand(self, params: Any, vertices: torch.Tensor, joints: torch.Tensor,
                     fit_error_m: float) -> FittedHand:
        """A :class:`FittedHand` from hand parameters (1, ·), vertices (1, V, 3) and joints
        (1, 21, 3), torch, metres."""
        return FittedHand(params=HandParams.from_tensors(params),
                          vertices=vertices[0].detach().numpy().astype(np.float64),
                          faces=np.asarray(self.hand.faces),
                          joints=joints[0].detach().numpy().astype(np.float64),
                          fit_error_m=fit_error_m)

    def _refine_sdf(self, obj_v: NDArray[np.float64], obj_f: NDArray[np.int64], seed: int
                    ) -> CloudSDF:
        """The refinement's object SDF: ``config.refine_points`` seeded samples of the object
        mesh (metres, the result's frame) and their normals, on a distance grid."""
        from model.geometry.sampling import sample_surface

        points, normals, _ = sample_surface(obj_v, obj_f, self.config.refine_points, seed)
        return CloudSDF(points, normals)

    def _refine(self, fitted: FittedHand, object_sdf: CloudSDF,
                config: RefineConfig | None = None) -> FittedHand:
        """The fitted hand refined against ``object_sdf`` (:meth:`_refine_sdf`) with
        ``config`` (None: ``self.config.refine_config``)."""
        from model.pipeline.energy import HandParameters

        params = HandParameters(**fitted.params.to_tensors())
        refined = refine_hands(self.hand, params, object_sdf,
                               config or self.config.refine_config)[0]
        with torch.no_grad():
            o = self.hand(refined.global_orient, refined.hand_pose, refined.betas,
                          refined.transl)
        return self._fitted_hand(refined, o.vertices, o.joints, fitted.fit_error_m)

    def _object_stage(self, lf: LatentField, refine_seed: int | None) -> _ObjectStage:
        """Stage 3's object half: the object mesh, then the refinement's object SDF of it
        (seeded by ``refine_seed``; None: not built), so that a second thread does both
        while the hand is fitted."""
        t = time.perf_counter()
        mesh = self._object_mesh(lf)
        out = _ObjectStage(vertices=(mesh.vertices / GF_SCALE).astype(np.float64),
                           faces=np.asarray(mesh.faces, dtype=np.int64),
                           seconds=time.perf_counter() - t)
        if refine_seed is not None and len(out.faces):
            t = time.perf_counter()
            out.refine_sdf = self._refine_sdf(out.vertices, out.faces, refine_seed)
            out.refine_sdf_seconds = time.perf_counter() - t
        return out

    def refine_result(self, result: ReconstructionResult, seed: int = 0,
                      config: RefineConfig | None = None) -> ReconstructionResult:
        """``result`` with its fitted hand refined against its object mesh (stage 5) and the
        fitted hand's metrics recomputed; unchanged without a fitted hand or an object mesh.
        ``reconstruct(..., refine=False)`` then this gives both hands of one reconstruction
        (the evaluation's GF-MANO and GF-MANO+R rows). ``config`` replaces
        ``self.config.refine_config`` for this call (the evaluation's refinement variants)."""
        from dataclasses import replace

        from model.pipeline.evaluation import grasp_metrics

        if result.hand is None or not len(result.object_faces):
            return result
        t = time.perf_counter()
        timings = dict(result.timings)
        hand = self._refine(result.hand,
                            self._refine_sdf(result.object_vertices, result.object_faces, seed),
                            config)
        timings["refine"] = extra = time.perf_counter() - t
        fitted_metrics = None
        if self.config.metrics:
            t = time.perf_counter()
            fitted_metrics = grasp_metrics(hand.vertices, hand.faces, self.hand.vertex_parts,
                                           result.object_vertices, result.object_faces)
            seconds = time.perf_counter() - t
            timings["metrics"] = timings.get("metrics", 0.0) + seconds
            extra += seconds
        timings["total"] = timings.get("total", 0.0) + extra
        return replace(result, hand=hand, fitted_metrics=fitted_metrics, timings=timings)

    # ------------------------------------------------------------------ API
    def reconstruct(self, image: ArrayLike | Image.Image, object_points: ArrayLike | None = None,
                    fit_hand: bool = True, box: Box | None = None, seed: int = 0,
                    refine: bool | None = None) -> ReconstructionResult:
        """Reconstruct hand and object from one RGB image.

        Parameters
        ----------
        image : (H, W, 3) uint8 array or PIL image (any mode; converted to RGB)
            One hand holding one object.
        object_points : (N, 3) float, metres, optional
            The known object's surface points in its own frame (any origin; centred here).
            Required by the known-object variant, ignored by the image-only networks.
        fit_hand : bool
            Fit the hand model to the field's hand surface (parameters and 21 joints), then
            refine it against the object when ``config.refine``.
        box : (x0, y0, x1, y1), optional
            Tight pixel box around hand and object (default: the foreground box).
        seed : int
            Seeds the object subsample, the fit's initialisations and the refinement's
            object samples.
        refine : bool, optional
            Refine the fitted hand against the object (default: ``config.refine``).

        Returns
        -------
        ReconstructionResult
            Meshes, fitted hand and metrics in the hand-root-relative camera frame, metres.
        """
        from model.pipeline.evaluation import grasp_metrics

        cfg = self.config
        t0 = time.perf_counter()
        timings: dict[str, float] = {}
        tensor, crop_box = self.preprocess(image, box, ensemble=cfg.crop_ensemble)
        timings["preprocess"] = time.perf_counter() - t0
        t = time.perf_counter()
        latent = self.encode(tensor, object_points, seed).mean(0, keepdim=True)
        lf = LatentField(self.net, latent[0], cfg.chunk_size, cfg.bf16)
        timings["encode"] = time.perf_counter() - t

        t = time.perf_counter()
        hand_mesh = self._hand_mesh(lf)
        hand_v = (hand_mesh.vertices / GF_SCALE).astype(np.float64)
        parts = vertex_parts(lf, hand_mesh.vertices)
        timings["hand_mesh"] = time.perf_counter() - t
        fitting = fit_hand and len(hand_v) >= MIN_HAND_VERTICES
        refining = fitting and (cfg.refine if refine is None else refine)
        threads = torch.get_num_threads()
        overlap = fitting and cfg.overlap and threads >= 2
        with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool, \
                torch_threads(threads // 2 if overlap else None):
            # The object half of stage 3 (its mesh, then the refinement's SDF of it) runs
            # in a second thread while the hand is fitted. torch.set_num_threads is
            # process-wide (one count for both threads), so each half gets half of this
            # call's torch threads: never more CPUs in all than torch.get_num_threads().
            # On 2 threads (this machine) that is one each, as measured; the fit, many
            # small ops, runs on one as fast as on several. The metrics stay in this
            # thread: in the second one their Python-heavy work held the GIL and slowed
            # the fit more than it saved (session 24, 8 test images x 2 rounds: 2.52
            # against 2.46 s).
            staged = None
            if overlap:
                staged = pool.submit(self._object_stage, lf, seed if refining else None)
            else:
                obj = self._object_stage(lf, seed if refining else None)
            try:
                fitted = self._fit(latent, hand_v, parts, seed, timings) if fitting else None
            finally:
                if staged is not None:
                    t = time.perf_counter()
                    obj = staged.result()
                    timings["object_mesh_wait"] = time.perf_counter() - t
        timings["object_mesh"] = obj.seconds
        obj_v, obj_f = obj.vertices, obj.faces
        if obj.refine_sdf is not None:
            timings["refine_sdf"] = obj.refine_sdf_seconds

        if fitted is not None and obj.refine_sdf is not None:
            t = time.perf_counter()
            fitted = self._refine(fitted, obj.refine_sdf)
            timings["refine"] = time.perf_counter() - t

        metrics = fitted_metrics = None
        if cfg.metrics and len(obj_f) and len(hand_v) >= MIN_HAND_VERTICES:
            t = time.perf_counter()
            solid = Solid(obj_v, obj_f)  # one AABB tree for both hands' metrics
            metrics = grasp_metrics(hand_v, hand_mesh.faces, parts, obj_v, obj_f,
                                    object_solid=solid)
            if fitted is not None:
                fitted_metrics = grasp_metrics(fitted.vertices, fitted.faces,
                                               self.hand.vertex_parts, obj_v, obj_f,
                                               object_solid=solid)
            timings["metrics"] = time.perf_counter() - t
        timings["total"] = time.perf_counter() - t0
        info = self.info
        return ReconstructionResult(
            hand_vertices=hand_v, hand_faces=np.asarray(hand_mesh.faces, dtype=np.int64),
            hand_parts=parts, object_vertices=obj_v, object_faces=obj_f, hand=fitted,
            metrics=metrics, fitted_metrics=fitted_metrics,
            crop_box=tuple(float(v) for v in crop_box),  # type: ignore[arg-type]
            timings=timings,
            model={"name": str(info["name"]), "version": str(info["version"]), "task": TASK,
                   "hand_model": self.hand.name})


def is_image_checkpoint(metadata: dict[str, Any]) -> bool:
    """True for a single-image reconstruction checkpoint's metadata (``model.type: gf_image``)."""
    return ((metadata.get("config") or {}).get("model") or {}).get("type") == "gf_image"


def bundled_reconstruction_checkpoints() -> list[Path]:
    """The reconstruction checkpoints bundled in ``model/checkpoints/`` (sorted by name)."""
    from model.checkpoint import read_metadata

    folder = Path(__file__).resolve().parents[1] / "checkpoints"
    return [p for p in sorted(folder.glob("*.safetensors")) if is_image_checkpoint(read_metadata(p))]


def default_reconstruction_checkpoint() -> Path:
    """The bundled reconstruction checkpoint (``model/checkpoints/gf-recon-v1.safetensors``).

    Raises
    ------
    FileNotFoundError
        When it is not bundled (pass a checkpoint path instead).
    """
    path = Path(__file__).resolve().parents[1] / "checkpoints" / "gf-recon-v1.safetensors"
    if not path.is_file():
        raise FileNotFoundError(f"no bundled reconstruction checkpoint at {path}; pass one")
    return path
