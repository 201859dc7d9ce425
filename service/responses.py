"""Pipeline results (metres) -> the caller's units: JSON body or one GLB scene.

``GenerationResult`` for ``POST /grasps``, ``ReconstructionResult`` for ``POST /reconstruct``.
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np

from model.geometry.units import from_metres
from model.hand import KEYPOINT_NAMES
from model.pipeline.results import GenerationResult, Grasp, GraspMetrics, ReconstructionResult
from service.io import ImageInput, ObjectInput, ObjectSummary
from service.schemas import (
    FittedHandOut,
    GFHandMesh,
    GraspOut,
    GraspResponse,
    HandModelInfo,
    ImageOut,
    Joint,
    Mesh,
    MetricsOut,
    ModelRef,
    ObjectOut,
    ReconstructResponse,
)

GLB_MEDIA_TYPE = "model/gltf-binary"


def _length(x: np.ndarray, units: str) -> list[Any]:
    return np.asarray(from_metres(np.asarray(x, dtype=np.float64), units)).tolist()


# Mesh vertices are rounded to 1 µm: shortest float reprs halve the JSON (a 128³ GF hand
# mesh has ~40k vertices), far below any mesh's accuracy.
_MICROMETRE_DECIMALS = {"m": 6, "cm": 4, "mm": 3}


def _vertices(x: np.ndarray, units: str) -> list[Any]:
    values = from_metres(np.asarray(x, dtype=np.float64), units)
    return np.round(values, _MICROMETRE_DECIMALS.get(units, 6)).tolist()


def _metrics(metrics: GraspMetrics | None) -> MetricsOut | None:
    return None if metrics is None else MetricsOut(**metrics.as_dict())


def model_ref(info: dict[str, Any]) -> ModelRef:
    hand = info.get("hand_model") or {}
    return ModelRef(name=str(info.get("name")), version=_opt_str(info.get("version")),
                    hand_model=HandModelInfo(name=hand.get("name"), sha256=hand.get("sha256")))


def _opt_str(value: Any) -> str | None:
    return None if value is None else str(value)


def _fitted_out(hand: Any, units: str) -> FittedHandOut:
    """A fitted hand (:class:`~model.pipeline.results.FittedHand`, metres) in ``units``."""
    params = hand.params
    joints = from_metres(np.asarray(hand.joints, dtype=np.float64), units)
    fit_error = float(from_metres(float(hand.fit_error_m), units))
    return FittedHandOut.model_construct(
        global_orient=np.asarray(params.global_orient, dtype=float).ravel().tolist(),
        hand_pose=np.asarray(params.hand_pose, dtype=float).ravel().tolist(),
        betas=np.asarray(params.betas, dtype=float).ravel().tolist(),
        transl=np.asarray(_length(params.transl, units), dtype=float).ravel().tolist(),
        vertices=_vertices(hand.vertices, units),
        faces=np.asarray(hand.faces, dtype=np.int64).tolist(),
        joints=[Joint(name=name, position=position.tolist())
                for name, position in zip(KEYPOINT_NAMES, joints, strict=True)],
        fit_error=fit_error if np.isfinite(fit_error) else None)


# The mesh models of both responses are built without validation (``model_construct``):
# their arrays come from the pipeline, not from a client, and validating the nested lists
# cost more than the rest of the response (a reconstruction's, two ~11k-vertex meshes and
# the fitted hand, built and serialised: 0.23 s validated, 0.09 s not; session 24).

def grasp_out(index: int, grasp: Grasp, units: str) -> GraspOut:
    """One grasp in ``units`` (vertices, joints, ``transl``, fit error)."""
    return GraspOut(
        index=index,
        seed=int(grasp.seed),
        gf_hand=GFHandMesh.model_construct(
            vertices=_vertices(grasp.gf_hand_vertices, units),
            faces=np.asarray(grasp.gf_hand_faces, dtype=np.int64).tolist(),
            part_labels=np.asarray(grasp.gf_hand_parts, dtype=np.int64).tolist()),
        hand=_fitted_out(grasp.hand, units),
        metrics=_metrics(grasp.metrics),
        metrics_before_refine=_metrics(grasp.metrics_before_refine),
        hold_cm=getattr(grasp, "hold_cm", None),
        attempts=int(getattr(grasp, "attempts", 1)),
    )


def grasp_response(result: GenerationResult, info: dict[str, Any], units: str, seed: int,
                   num_grasps: int, obj: ObjectInput, summary: ObjectSummary,
                   used_points_m: np.ndarray, include_object: bool,
                   timings: dict[str, float]) -> GraspResponse:
    """The JSON body (see :class:`service.schemas.GraspResponse`)."""
    mesh = points = None
    if include_object:
        if obj.mesh_vertices is not None and obj.mesh_faces is not None:
            mesh = Mesh(vertices=obj.mesh_vertices.tolist(), faces=obj.mesh_faces.tolist())
        else:
            points = _length(used_points_m, units)
    return GraspResponse(
        model=model_ref(info), units=units, seed=seed, num_grasps=num_grasps,
        failed=int(result.failed),
        object=ObjectOut(source="mesh" if obj.source == "mesh" else "points",
                         num_points_received=summary.num_points,
                         num_points_used=len(used_points_m), centre=summary.centre.tolist(),
                         largest_extent=summary.extent, mesh=mesh, points=points),
        grasps=[grasp_out(i, g, units) for i, g in enumerate(result.grasps)],
        timings_s=timings,
    )


def grasp_glb(response: GraspResponse, obj: ObjectInput, used_points_m: np.ndarray) -> bytes:
    """One GLB scene: node ``object`` (mesh, else points) and one node ``grasp_<i>`` per
    grasp (the fitted hand; child ``grasp_<i>_gf_hand`` is the field's hand surface).

    Grasp parameters, joints and metrics are the grasp node's ``extras``; the model, units,
    seed and timings are the scene's ``extras``. Coordinates are in ``response.units``.
    """
    import trimesh

    units = response.units
    scene = trimesh.Scene()
    if obj.mesh_vertices is not None and obj.mesh_faces is not None:
        geometry: Any = trimesh.Trimesh(obj.mesh_vertices, obj.mesh_faces, process=False)
    else:
        geometry = trimesh.PointCloud(np.asarray(from_metres(used_points_m, units)))
    scene.add_geometry(geometry, node_name="object", geom_name="object")
    for grasp in response.grasps:
        name = f"grasp_{grasp.index}"
        hand = grasp.hand
        extras = {
            "index": grasp.index, "seed": grasp.seed, "units": units,
            "global_orient": hand.global_orient, "hand_pose": hand.hand_pose,
            "betas": hand.betas, "transl": hand.transl, "fit_error": hand.fit_error,
            "joints": {joint.name: joint.position for joint in hand.joints},
            "metrics": None if grasp.metrics is None else grasp.metrics.model_dump(),
        }
        scene.add_geometry(
            trimesh.Trimesh(np.asarray(hand.vertices), np.asarray(hand.faces), process=False),
            node_name=name, geom_name=f"{name}_hand", metadata=extras)
        gf = grasp.gf_hand
        scene.add_geometry(
            trimesh.Trimesh(np.asarray(gf.vertices), np.asarray(gf.faces), process=False),
            node_name=f"{name}_gf_hand", geom_name=f"{name}_gf_hand", parent_node_name=name,
            metadata={"part_labels": gf.part_labels})
    scene.metadata.update({
        "model": response.model.model_dump(), "units": units, "seed": response.seed,
        "num_grasps": response.num_grasps, "failed": response.failed,
        "part_names": response.part_names, "timings_s": response.timings_s,
    })
    buffer = io.BytesIO()
    scene.export(buffer, file_type="glb")
    return buffer.getvalue()


def reconstruct_response(result: ReconstructionResult, info: dict[str, Any], units: str,
                         image: ImageInput, known_object: bool,
                         timings: dict[str, float]) -> ReconstructResponse:
    """The JSON body of ``POST /reconstruct`` (lengths in ``units``, hand-root camera frame)."""
    return ReconstructResponse(
        model=model_ref(info), units=units, frame=result.frame.replace("metres", units),
        image=ImageOut(width=int(image.rgb.shape[1]), height=int(image.rgb.shape[0]),
                       format=image.format, mode=image.mode,
                       crop_box=[float(v) for v in result.crop_box]),
        gf_hand=GFHandMesh.model_construct(
            vertices=_vertices(result.hand_vertices, units),
            faces=np.asarray(result.hand_faces, dtype=np.int64).tolist(),
            part_labels=np.asarray(result.hand_parts, dtype=np.int64).tolist()),
        object=Mesh.model_construct(
            vertices=_vertices(result.object_vertices, units),
            faces=np.asarray(result.object_faces, dtype=np.int64).tolist()),
        hand=None if result.hand is None else _fitted_out(result.hand, units),
        metrics=_metrics(result.metrics), fitted_metrics=_metrics(result.fitted_metrics),
        known_object=known_object, timings_s=timings)


def reconstruct_glb(response: ReconstructResponse) -> bytes:
    """One GLB scene: nodes ``object``, ``gf_hand`` and (when fitted) ``hand``; the hand
    parameters, joints and metrics are ``hand``'s ``extras``, the model, units, frame and
    timings the scene's. Coordinates in ``response.units``, hand-root camera frame."""
    import trimesh

    scene = trimesh.Scene()
    for name, mesh, extras in (
            ("object", response.object, {}),
            ("gf_hand", response.gf_hand, {"part_labels": response.gf_hand.part_labels})):
        if mesh.faces:
            scene.add_geometry(trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces),
                                               process=False),
                               node_name=name, geom_name=name, metadata=extras)
    if response.hand is not None:
        hand = response.hand
        scene.add_geometry(
            trimesh.Trimesh(np.asarray(hand.vertices), np.asarray(hand.faces), process=False),
            node_name="hand", geom_name="hand", metadata={
                "global_orient": hand.global_orient, "hand_pose": hand.hand_pose,
                "betas": hand.betas, "transl": hand.transl, "fit_error": hand.fit_error,
                "joints": {joint.name: joint.position for joint in hand.joints},
                "metrics": None if response.fitted_metrics is None
                else response.fitted_metrics.model_dump()})
    scene.metadata.update({
        "model": response.model.model_dump(), "units": response.units, "frame": response.frame,
        "metrics": None if response.metrics is None else response.metrics.model_dump(),
        "part_names": response.part_names, "timings_s": response.timings_s})
    buffer = io.BytesIO()
    scene.export(buffer, file_type="glb")
    return buffer.getvalue()
