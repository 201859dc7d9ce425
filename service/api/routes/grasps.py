"""``POST /grasps``: an object (file upload or JSON points) -> sampled human grasps.

The handler only does I/O: it admits the request to the worker pool (503 when full),
streams the body under the size limit (413), validates form parameters (422), and runs
everything CPU-bound — decoding, validation, generation, serialisation — in one worker job
(:func:`grasp_job`) under the request's time limit (504).
"""

from __future__ import annotations

import json
import secrets
import time
from dataclasses import dataclass
from typing import Any

from fastapi import APIRouter, HTTPException, Request, Response
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

from model.geometry.sampling import random_subsample
from model.geometry.units import to_metres
from service.api.deps import AppState, app_state
from service.io import (
    ObjectInput,
    decode_object_file,
    form_fields,
    form_upload,
    mesh_sample_count,
    object_extension,
    points_from_json,
    read_body,
    read_form,
    validate_object_points,
)
from service.responses import GLB_MEDIA_TYPE, grasp_glb, grasp_response
from service.schemas import MAX_SEED, ErrorResponse, GraspParams, GraspResponse
from service.workers import raise_if_cancelled

router = APIRouter(tags=["grasps"])
TASK = "grasp_synthesis"

_JSON_EXAMPLE = {"points": [[0.03, 0.0, 0.01], [0.0, 0.03, -0.02], ["… at least 100 points"]],
                 "num_grasps": 4, "seed": 7, "units": "m", "refine": True}
_ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorResponse, "description": "Unreadable or malformed file or body",
          "content": {"application/json": {"example": {
              "detail": "truncated or malformed .ply file: header declares 8 vertex elements, "
                        "file holds 5"}}}},
    413: {"model": ErrorResponse, "description": "Body over GF_MAX_UPLOAD_MB",
          "content": {"application/json": {"example": {
              "detail": "request body exceeds the 50 MiB limit (GF_MAX_UPLOAD_MB)"}}}},
    415: {"model": ErrorResponse, "description": "Unsupported file or body type",
          "content": {"application/json": {"example": {
              "detail": "the uploaded '.ply' file is a PNG image, not a point cloud or mesh"}}}},
    422: {"model": ErrorResponse, "description": "Invalid parameters or object",
          "content": {"application/json": {"example": {
              "detail": "object too large for a hand: its largest extent is 250 mm = 25 cm, "
                        "assuming units='m' …"}}}},
    503: {"model": ErrorResponse, "description": "Busy (Retry-After) or not ready",
          "content": {"application/json": {"example": {
              "detail": "server busy, retry after 3 s"}}}},
    504: {"model": ErrorResponse, "description": "Past GF_TIMEOUT_S",
          "content": {"application/json": {"example": {
              "detail": "request exceeded the 120 s time limit"}}}},
}
_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"description": "Grasps as JSON, or one GLB scene with `Accept: model/gltf-binary`",
          "content": {"application/json": {"schema": {"$ref": "#/components/schemas/GraspResponse"}},
                      GLB_MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"}}}},
    **_ERRORS,
}
_FORM_SCHEMA = {
    "type": "object", "required": ["file"],
    "properties": {
        "file": {"type": "string", "format": "binary",
                 "description": "Object: .ply .obj .off .stl .glb (mesh or points), "
                                ".xyz/.txt/.csv (x y z per line) or .npy (N×3)."},
        "num_grasps": {"type": "integer", "minimum": 1, "maximum": 16, "default": 4},
        "seed": {"type": "integer", "minimum": 0, "maximum": MAX_SEED},
        "units": {"type": "string", "enum": ["m", "cm", "mm"], "default": "m"},
        "refine": {"type": "boolean", "default": True},
        "include_object_mesh": {"type": "boolean", "default": False},
        "model": {"type": "string"},
    },
}
_OPENAPI_EXTRA = {"requestBody": {"required": True, "content": {
    "multipart/form-data": {"schema": _FORM_SCHEMA,
                            "example": {"num_grasps": 4, "seed": 7, "units": "mm"}},
    "application/json": {"schema": {"$ref": "#/components/schemas/GraspJSONRequest"},
                         "example": _JSON_EXAMPLE},
}}}


@dataclass
class GraspJob:
    """What a worker needs to answer one request."""

    state: AppState
    want_glb: bool
    read_s: float
    queue_s: float = 0.0


@router.post("/grasps", summary="Sample grasps for an object", responses=_RESPONSES,
             openapi_extra=_OPENAPI_EXTRA, response_class=Response)
async def post_grasps(request: Request) -> Response:
    """Sample ``num_grasps`` right-hand grasps for an object.

    Send the object as a multipart ``file`` (.ply, .obj, .off, .stl, .glb, .xyz/.txt/.csv,
    .npy; meshes are sampled to points) with the parameters as form fields, or as JSON
    ``{"points": [[x, y, z], ...], ...}``. Coordinates are in ``units`` and any frame; the
    response (hand meshes, parameters, joints) is in the same units and frame. Send
    ``Accept: model/gltf-binary`` for one GLB scene instead of JSON.
    """
    state = app_state(request)
    settings = state.settings
    want_glb = wants_glb(request.headers.get("accept"))
    media = (request.headers.get("content-type") or "").split(";")[0].strip().lower()
    if media not in ("application/json", "multipart/form-data"):
        raise HTTPException(415, f"unsupported request body type {media or '(none)'!r}: send "
                                 "multipart/form-data with a 'file' field, or application/json "
                                 "with 'points'")
    state.require_model(None, TASK)  # 503 before admitting anything when not ready
    async with state.pool.reserve() as ticket:
        start = time.perf_counter()
        if media == "application/json":
            body = await read_body(request, settings.max_upload_bytes)
            job = GraspJob(state, want_glb, read_s=time.perf_counter() - start)
            content, timings = await ticket.run(_json_job, job, body, ticket)
        else:
            form = await read_form(request, settings.max_upload_bytes)
            try:
                params = validate_params(form_fields(form), ("body",))
                upload = form_upload(form)
                if upload is None:
                    raise HTTPException(422, "missing the object file (multipart field 'file')")
                extension = object_extension(upload.filename, upload.content_type)
                state.require_model(params.model, TASK)
                data = await upload.read()
            finally:
                await form.close()
            job = GraspJob(state, want_glb, read_s=time.perf_counter() - start)
            content, timings = await ticket.run(_file_job, job, data, extension, params, ticket)
    state.metrics.observe_stages(timings)
    media_type = GLB_MEDIA_TYPE if want_glb else "application/json"
    headers = {"Content-Disposition": 'attachment; filename="grasps.glb"'} if want_glb else None
    return Response(content, media_type=media_type, headers=headers)


def wants_glb(accept: str | None) -> bool:
    """True if ``Accept`` prefers ``model/gltf-binary``; 406 if it allows neither format."""
    if not accept:
        return False
    quality: dict[str, float] = {}
    for item in accept.split(","):
        media, *options = [part.strip() for part in item.split(";")]
        q = 1.0
        for option in options:
            if option.startswith("q="):
                try:
                    q = float(option[2:])
                except ValueError:
                    q = 0.0
        quality[media.lower()] = max(q, quality.get(media.lower(), 0.0))
    glb = quality.get(GLB_MEDIA_TYPE, quality.get("model/*", 0.0))
    json_q = max(quality.get("application/json", 0.0), quality.get("application/*", 0.0),
                 quality.get("*/*", 0.0))
    if glb <= 0 and json_q <= 0:
        raise HTTPException(406, f"cannot answer with {accept!r}: available application/json "
                                 f"and {GLB_MEDIA_TYPE}")
    return glb > 0 and glb >= json_q and GLB_MEDIA_TYPE in quality


def validate_params(fields: dict[str, Any], loc: tuple[str, ...]) -> GraspParams:
    """``GraspParams`` from form fields or JSON keys (422 with pydantic's error list)."""
    try:
        return GraspParams.model_validate(fields)
    except ValidationError as exc:
        errors = exc.errors(include_url=False, include_context=False)
        for error in errors:
            error["loc"] = (*loc, *error["loc"])
        raise RequestValidationError(errors) from None


# -- worker side (runs in a worker thread) -----------------------------------------------------

def _json_job(job: GraspJob, body: bytes, ticket: Any) -> tuple[bytes, dict[str, float]]:
    job.queue_s = ticket.queue_s
    start = time.perf_counter()
    try:
        payload = json.loads(body)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise HTTPException(400, f"malformed JSON body: {exc}") from None
    if not isinstance(payload, dict):
        raise HTTPException(422, "the JSON body must be an object with 'points' and parameters")
    if "points" not in payload:
        raise HTTPException(422, "missing 'points' (a list of [x, y, z])")
    points = payload.pop("points")
    params = validate_params(payload, ("body",))
    job.state.require_model(params.model, TASK)
    obj = ObjectInput(points=points_from_json(points))
    return _generate(job, obj, params, _resolve_seed(params), time.perf_counter() - start)


def _file_job(job: GraspJob, data: bytes, extension: str, params: GraspParams,
              ticket: Any) -> tuple[bytes, dict[str, float]]:
    job.queue_s = ticket.queue_s
    start = time.perf_counter()
    seed = _resolve_seed(params)
    obj = decode_object_file(data, extension,
                             mesh_sample_count(job.state.settings.max_points), seed)
    return _generate(job, obj, params, seed, time.perf_counter() - start)


def _resolve_seed(params: GraspParams) -> int:
    return params.seed if params.seed is not None else secrets.randbelow(MAX_SEED + 1)


def _generate(job: GraspJob, obj: ObjectInput, params: GraspParams, seed: int,
              decode_s: float) -> tuple[bytes, dict[str, float]]:
    """Validate, subsample, generate, serialise; returns the body and the stage timings."""
    state = job.state
    model = state.require_model(params.model, TASK)
    start = time.perf_counter()
    points_m, summary = validate_object_points(obj.points, params.units)
    if len(points_m) > state.settings.max_points:
        points_m = random_subsample(points_m, state.settings.max_points, seed)[0]
    validate_s = time.perf_counter() - start
    raise_if_cancelled()
    object_mesh = None
    if obj.mesh_vertices is not None and obj.mesh_faces is not None:
        # The real surface makes the metrics exact (else they use the cloud's surface).
        object_mesh = (to_metres(obj.mesh_vertices, params.units), obj.mesh_faces)
    result = model.generator.generate(points_m, num_grasps=params.num_grasps, seed=seed,
                                      refine=params.refine, object_mesh=object_mesh,
                                      hold_test=params.hold_test, gravity=params.gravity)
    raise_if_cancelled()
    timings = {"read": job.read_s, "queue": job.queue_s, "decode": decode_s,
               "validate": validate_s}
    # Generator stages in seconds; its counters (``num_queries``) are not timings.
    timings.update({stage if stage != "total" else "generate": float(seconds)
                    for stage, seconds in result.timings.items()
                    if not stage.startswith("num_")})
    timings["total"] = job.read_s + job.queue_s + (time.perf_counter() - start) + decode_s
    start = time.perf_counter()
    response: GraspResponse = grasp_response(
        result, model.info, params.units, seed, params.num_grasps, obj, summary, points_m,
        include_object=params.include_object_mesh, timings=timings)
    if job.want_glb:
        content = grasp_glb(response, obj, points_m)
    else:
        content = response.model_dump_json().encode()
    timings["serialize"] = time.perf_counter() - start  # reported in /metrics only
    return content, timings

