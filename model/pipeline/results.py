"""Result types shared by the pipeline (``Generator``, ``Reconstructor``) and the service.

Every array is numpy, in the **caller's frame and metres** unless a field says
otherwise; the service converts to the caller's units at the edge.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class HandParams:
    """MANO-style hand parameters (full axis-angle pose, ``flat_hand_mean=True``).

    Attributes
    ----------
    global_orient : (3,) axis-angle, radians
    hand_pose : (45,) axis-angle of the 15 finger joints, radians
    betas : (10,) shape coefficients
    transl : (3,) metres
    """

    global_orient: np.ndarray
    hand_pose: np.ndarray
    betas: np.ndarray
    transl: np.ndarray

    def as_dict(self) -> dict[str, list[float]]:
        return {k: np.asarray(getattr(self, k), dtype=float).tolist()
                for k in ("global_orient", "hand_pose", "betas", "transl")}

    @classmethod
    def from_tensors(cls, params: Any, index: int = 0) -> HandParams:
        """Row ``index`` of batched torch parameters (``global_orient`` (B, 3), ``hand_pose``
        (B, 45), ``betas`` (B, 10), ``transl`` (B, 3), e.g.
        :class:`model.pipeline.energy.HandParameters`), as float64 numpy."""
        return cls(*[getattr(params, k)[index].detach().numpy().astype(np.float64)
                     for k in ("global_orient", "hand_pose", "betas", "transl")])

    def to_tensors(self) -> dict[str, Any]:
        """The parameters as float32 torch tensors with a batch of one (keyword arguments of
        :class:`model.pipeline.energy.HandParameters` and of the hand model)."""
        import torch

        return {k: torch.as_tensor(np.asarray(getattr(self, k), np.float32))[None]
                for k in ("global_orient", "hand_pose", "betas", "transl")}


@dataclass
class FittedHand:
    """A hand model fitted to a predicted surface.

    Attributes
    ----------
    params : HandParams
    vertices : (V, 3) metres
    faces : (F, 3) int
    joints : (21, 3) metres, OpenPose order (``model.hand.KEYPOINT_NAMES``)
    fit_error_m : mean per-part Chamfer distance (one way, metres) at the end of the fit
    """

    params: HandParams
    vertices: np.ndarray
    faces: np.ndarray
    joints: np.ndarray
    fit_error_m: float = float("nan")


@dataclass
class GraspMetrics:
    """Physical plausibility of one grasp against the object (paper units).

    Attributes
    ----------
    in_contact : hand touches or penetrates the object
    per_finger : part name -> in contact (palm, thumb, index, middle, ring, little)
    fingers_in_contact : number of the five fingers in contact
    penetration_depth_cm : max depth of hand surface inside the object
    intersection_volume_cm3 : solid-voxel intersection (0.5 cm voxels)
    """

    in_contact: bool
    per_finger: dict[str, bool]
    fingers_in_contact: int
    penetration_depth_cm: float
    intersection_volume_cm3: float

    def as_dict(self) -> dict[str, object]:
        return {"in_contact": self.in_contact, "per_finger": self.per_finger,
                "fingers_in_contact": self.fingers_in_contact,
                "penetration_depth_cm": self.penetration_depth_cm,
                "intersection_volume_cm3": self.intersection_volume_cm3}


@dataclass
class Grasp:
    """One generated grasp.

    Attributes
    ----------
    seed : the seed that reproduces this grasp alone
    gf_hand_vertices, gf_hand_faces : hand mesh extracted from the field (metres)
    gf_hand_parts : (V_gf,) int part label per GF-mesh vertex (0 palm .. 5 little)
    hand : the fitted (and, if requested, refined) hand model
    metrics : metrics of ``hand`` against the object; ``metrics_before_refine`` of the fit
    hold_cm : the hold test's simulated object displacement (cm) against the surface
        reconstructed from the cloud, or None when the test did not run
        (``GeneratorConfig.hold_test``)
    attempts : draws this grasp took (> 1 when earlier attempts failed the hold test)
    """

    seed: int
    gf_hand_vertices: np.ndarray
    gf_hand_faces: np.ndarray
    gf_hand_parts: np.ndarray
    hand: FittedHand
    metrics: GraspMetrics | None = None
    metrics_before_refine: GraspMetrics | None = None
    hold_cm: float | None = None
    attempts: int = 1


@dataclass
class GenerationResult:
    """Output of ``Generator.generate``.

    Attributes
    ----------
    grasps : one entry per requested grasp (a failed decode is dropped and counted)
    timings : stage name -> seconds (``encode``, ``decode_mesh``, ``fit``, ``refine``,
        ``hold``, ``metrics``, ``total``; the decode, fit and refine times add up every
        hold-test attempt), plus ``num_queries`` and ``attempts`` (draws in all)
    model : name, version and hand model of the checkpoint used
    object_centre : (3,) metres, the centre the object was moved from (caller frame)
    failed : number of draws that produced no usable hand surface
    """

    grasps: list[Grasp]
    timings: dict[str, float] = field(default_factory=dict)
    model: dict[str, str] = field(default_factory=dict)
    object_centre: np.ndarray = field(default_factory=lambda: np.zeros(3))
    failed: int = 0


RECONSTRUCTION_FRAME = ("camera axes (OpenCV: x right, y down, z forward), origin at the "
                        "hand root (wrist joint), metres")
"""The frame of every :class:`ReconstructionResult` array (the paper's hand-root-centric
frame: a single image fixes neither the hand's distance to the camera nor, exactly, its
scale, so nothing is returned in absolute camera coordinates)."""


@dataclass
class ReconstructionResult:
    """Output of ``Reconstructor.reconstruct``: hand and object from one image.

    Every array is in :data:`RECONSTRUCTION_FRAME` (hand-root-relative, camera axes, metres).

    Attributes
    ----------
    hand_vertices, hand_faces : hand surface extracted from the field (empty if none)
    hand_parts : (V,) int part label per hand vertex (0 palm .. 5 little)
    object_vertices, object_faces : object surface extracted from the field
    hand : the hand model fitted to the field's hand surface (GF-MANO) and, when asked for,
        refined against the object mesh; None when not asked for or when there was no hand
        surface to fit
    metrics : contact / penetration of the field's hand mesh against its object mesh
    fitted_metrics : the same for the fitted hand
    crop_box : (x0, y0, x1, y1) pixels of the input image the network saw
    timings : stage -> seconds (``preprocess``, ``encode``, ``hand_mesh``, ``object_mesh``,
        ``fit``, ``refine``, ``metrics``, ``total``)
    model : name, version, task and hand model of the checkpoint
    frame : :data:`RECONSTRUCTION_FRAME`
    """

    hand_vertices: np.ndarray
    hand_faces: np.ndarray
    hand_parts: np.ndarray
    object_vertices: np.ndarray
    object_faces: np.ndarray
    hand: FittedHand | None = None
    metrics: GraspMetrics | None = None
    fitted_metrics: GraspMetrics | None = None
    crop_box: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    timings: dict[str, float] = field(default_factory=dict)
    model: dict[str, str] = field(default_factory=dict)
    frame: str = RECONSTRUCTION_FRAME
