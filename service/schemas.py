"""Request and response bodies (pydantic) of the HTTP API; see docs/API.md.

Lengths are in the request's ``units`` (m, cm or mm) and frame; metrics are in the
paper's units and say so in their names (``penetration_depth_cm``).
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from model.hand import KEYPOINT_NAMES, PART_NAMES

Units = Literal["m", "cm", "mm"]
Vec3 = list[float]

MAX_GRASPS = 16
MAX_SEED = 2**32 - 1


class ErrorResponse(BaseModel):
    """Every error: ``detail`` is a message (or, for parameter errors, a list of them)."""

    detail: str | list[Any] = Field(examples=["the object has 12 points; at least 100 are needed"])


class GraspParams(BaseModel):
    """Parameters of ``POST /grasps`` (multipart form fields or JSON keys)."""

    model_config = ConfigDict(extra="forbid", protected_namespaces=())

    num_grasps: int = Field(4, ge=1, le=MAX_GRASPS, description="Grasps to sample.")
    seed: int | None = Field(None, ge=0, le=MAX_SEED,
                             description="Same seed, same grasps; drawn and returned if omitted.")
    units: Units = Field("m", description="Units of the object coordinates and of the response.")
    refine: bool = Field(True, description="Refine the fitted hand against the object.")
    hold_test: bool = Field(
        True, description="Physics check of each grasp (pybullet: the hand held fixed, the "
                          "object under gravity, against the surface reconstructed from the "
                          "points); a grasp the object falls out of (> 2 cm in 0.15 s) is "
                          "drawn again, at most 5 draws per grasp, so a request can cost up to "
                          "5x. Each grasp reports `hold_cm` and `attempts`.")
    gravity: tuple[float, float, float] = Field(
        (0.0, 0.0, -1.0), description="Direction of gravity for the hold test in the "
                                      "object's frame (any length, not zero); a form field "
                                      "takes it as `x,y,z`.")
    include_object_mesh: bool = Field(
        False, description="Return the object (mesh if uploaded, else the points used).")
    model: str | None = Field(None, description="Model name from GET /models (default: first).")

    @field_validator("gravity", mode="before")
    @classmethod
    def _gravity_from_form(cls, value: Any) -> Any:
        if isinstance(value, str):  # a multipart form field: "x,y,z" or "[x, y, z]"
            parts = value.strip().strip("[]()").replace(",", " ").split()
            return parts if len(parts) == 3 else value
        return value

    @field_validator("gravity")
    @classmethod
    def _gravity_not_zero(cls, value: tuple[float, float, float]) -> tuple[float, float, float]:
        norm = math.sqrt(sum(float(v) ** 2 for v in value))
        if not (math.isfinite(norm) and norm > 0.0):
            raise ValueError("gravity must be a finite, non-zero direction")
        return value


class GraspJSONRequest(GraspParams):
    """JSON body of ``POST /grasps``: the object as points plus the parameters."""

    points: list[tuple[float, float, float]] = Field(
        description="Object surface points [[x, y, z], ...] in `units` (at least 100).")


class HandModelInfo(BaseModel):
    name: str | None = None
    sha256: str | None = None


class ModelRef(BaseModel):
    """The checkpoint that produced a response."""

    name: str
    version: str | None = None
    hand_model: HandModelInfo


class ModelInfo(BaseModel):
    """One served checkpoint (``GET /models``)."""

    model_config = ConfigDict(protected_namespaces=())

    name: str
    version: str | None = None
    task: str = "grasp_synthesis"
    hand_model: HandModelInfo
    default: bool = False
    checkpoint: str = Field(description="File name of the checkpoint in the model directory.")
    config: dict[str, Any] = Field(default_factory=dict, description="Config summary.")
    evaluation: dict[str, Any] = Field(default_factory=dict,
                                       description="Evaluation table from the model card.")


class ModelList(BaseModel):
    models: list[ModelInfo]
    default: str | None = None


class Health(BaseModel):
    status: Literal["alive"] = "alive"


class Readiness(BaseModel):
    ready: bool
    models: list[str]
    workers: int
    running: int
    waiting: int
    capacity: int
    detail: str | None = Field(None, description="Why the service is not ready.")


class Mesh(BaseModel):
    vertices: list[Vec3] = Field(description="In `units`; generated meshes rounded to 1 µm.")
    faces: list[list[int]]


class GFHandMesh(Mesh):
    """The hand surface extracted from the grasping field."""

    part_labels: list[int] = Field(description="Per vertex: 0 palm, 1 thumb, 2 index, 3 middle, "
                                               "4 ring, 5 little.")


class Joint(BaseModel):
    name: str
    position: Vec3


class FittedHandOut(Mesh):
    """The hand model fitted to the GF hand surface (MANO parameterisation).

    ``transl`` is in ``units``; the MANO layer itself works in metres, so to rebuild
    ``vertices`` with it use ``transl / unit`` (m: 1, cm: 100, mm: 1000 per metre).
    """

    global_orient: Vec3 = Field(description="Axis-angle, radians.")
    hand_pose: list[float] = Field(description="45 axis-angle values, radians.")
    betas: list[float]
    transl: Vec3
    joints: list[Joint] = Field(description="21 keypoints, OpenPose order.")
    fit_error: float | None = Field(description="Mean per-part Chamfer distance, in `units`.")


class MetricsOut(BaseModel):
    in_contact: bool
    per_finger: dict[str, bool]
    fingers_in_contact: int
    penetration_depth_cm: float
    intersection_volume_cm3: float


class GraspOut(BaseModel):
    index: int
    seed: int = Field(description="Reproduces this grasp alone.")
    gf_hand: GFHandMesh
    hand: FittedHandOut
    metrics: MetricsOut | None = Field(None, description="The returned hand vs the object.")
    metrics_before_refine: MetricsOut | None = Field(
        None, description="The fitted hand before refinement: equal to `metrics` when "
                          "refine=false, else null (the server skips them to halve the "
                          "metrics' cost; `graspfield eval` reports before and after).")
    hold_cm: float | None = Field(
        None, description="Hold test: simulated object displacement (cm) against the "
                          "surface reconstructed from the points; null when it did not run.")
    attempts: int = Field(1, description="Draws this grasp took (> 1: earlier draws "
                                         "failed the hold test).")


class ObjectOut(BaseModel):
    source: Literal["mesh", "points"]
    num_points_received: int = Field(description="Points uploaded or sampled from the mesh.")
    num_points_used: int = Field(description="After subsampling to GF_MAX_POINTS.")
    centre: Vec3 = Field(description="Bounding-box centre, in `units`.")
    largest_extent: float = Field(description="Width along the widest direction, in `units`.")
    mesh: Mesh | None = None
    points: list[Vec3] | None = None


class GraspResponse(BaseModel):
    """Response of ``POST /grasps`` (JSON). Lengths in ``units``, caller's frame."""

    model: ModelRef
    units: Units
    seed: int
    num_grasps: int = Field(description="Grasps requested.")
    failed: int = Field(description="Draws that gave no usable hand surface.")
    object: ObjectOut
    grasps: list[GraspOut]
    part_names: list[str] = Field(default_factory=lambda: list(PART_NAMES))
    timings_s: dict[str, float] = Field(description="Seconds per stage.")


JOINT_NAMES = list(KEYPOINT_NAMES)


RECONSTRUCTION_TASK = "hand_object_reconstruction"


class ReconstructParams(BaseModel):
    """Form fields of ``POST /reconstruct`` (besides the ``image`` and ``object`` files)."""

    model_config = ConfigDict(extra="forbid", protected_namespaces=())

    fit_hand: bool = Field(True, description="Fit the hand model (parameters, 21 joints).")
    refine: bool = Field(True, description="Refine the fitted hand against the reconstructed "
                                           "object (out of it, finger pads onto it).")
    units: Units = Field("m", description="Units of the response and of an uploaded object.")
    seed: int = Field(0, ge=0, le=MAX_SEED, description="Seeds the fit's initialisations and "
                                                          "the refinement's object samples.")
    model: str | None = Field(None, description="Reconstruction model from GET /models "
                                                "(default: the first one).")


class ImageOut(BaseModel):
    width: int
    height: int
    format: str = Field(description="png, jpeg or webp.")
    mode: str = Field(description="Colour mode of the upload (converted to RGB).")
    crop_box: list[float] = Field(description="(x0, y0, x1, y1) pixels the network saw.")


class ReconstructResponse(BaseModel):
    """Response of ``POST /reconstruct`` (JSON).

    Every length is in ``units`` in the frame named by ``frame``: camera axes (OpenCV:
    x right, y down, z forward) with the origin at the hand root (wrist joint) — a single
    image fixes neither the distance to the camera nor, exactly, the scale.
    """

    model: ModelRef
    units: Units
    frame: str
    image: ImageOut
    gf_hand: GFHandMesh = Field(description="Hand surface extracted from the field.")
    object: Mesh = Field(description="Object surface extracted from the field.")
    hand: FittedHandOut | None = Field(None, description="Hand model fitted to the field's "
                                                         "hand surface (fit_hand), or null.")
    metrics: MetricsOut | None = Field(None, description="Field hand vs field object.")
    fitted_metrics: MetricsOut | None = Field(None, description="Fitted hand vs field object.")
    known_object: bool = Field(description="An uploaded object conditioned the network.")
    part_names: list[str] = Field(default_factory=lambda: list(PART_NAMES))
    timings_s: dict[str, float] = Field(description="Seconds per stage.")
