"""``POST /reconstruct``: one RGB image (and optionally the known object) -> hand and object.

Same rules as ``POST /grasps``: the handler admits the request to the worker pool (503 when
full), streams the multipart body under the size limit (413), validates the form fields
(422), and runs everything CPU-bound — image and object decoding, reconstruction,
serialisation — in one worker job under the request's time limit (504). Image rules
(:func:`service.io.decode_image`): PNG, JPEG or WebP (415 otherwise), corrupt or truncated
400, decompression bombs and images over ``GF_MAX_IMAGE_PIXELS`` 413, sides below 16 px or
aspect ratios above 10 422; any colour mode is converted to RGB.

The response is in the hand-root-relative camera frame (OpenCV camera axes, origin at the
wrist joint), in ``units`` — the paper's reconstruction frame; it says so in ``frame``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from fastapi import APIRouter, HTTPException, Request, Response
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

from model.geometry.sampling import random_subsample
from service.api.deps import AppState, app_state
from service.api.routes.grasps import wants_glb
from service.io import (
    ImageInput,
    decode_image,
    decode_object_file,
    form_fields,
    form_upload,
    mesh_sample_count,
    object_extension,
    read_form,
    validate_object_points,
)
from service.responses import GLB_MEDIA_TYPE, reconstruct_glb, reconstruct_response
from service.schemas import RECONSTRUCTION_TASK, ErrorResponse, ReconstructParams
from service.workers import raise_if_cancelled

router = APIRouter(tags=["reconstruct"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorResponse, "description": "Corrupt image or object file, malformed form",
          "content": {"application/json": {"example": {
              "detail": "corrupt or truncated png image: image file is truncated"}}}},
    413: {"model": ErrorResponse, "description": "Body over GF_MAX_UPLOAD_MB, image over "
                                                 "GF_MAX_IMAGE_PIXELS or a decompression bomb",
          "content": {"application/json": {"example": {
              "detail": "image of 20000×20000 = 400000000 pixels exceeds the limit of "
                        "16777216 (GF_MAX_IMAGE_PIXELS)"}}}},
    415: {"model": ErrorResponse, "description": "Not multipart, or not PNG/JPEG/WebP",
          "content": {"application/json": {"example": {
              "detail": "the uploaded image is a GIF image; send PNG, JPEG or WebP"}}}},
    422: {"model": ErrorResponse, "description": "Invalid parameters, image size or object",
          "content": {"application/json": {"example": {
              "detail": "image of 8×8 pixels is too small: both sides must be at least 16 px"}}}},
    503: {"model": ErrorResponse, "description": "Busy (Retry-After), not ready, or no "
                                                 "reconstruction model loaded",
          "content": {"application/json": {"example": {"detail": "server busy, retry after 3 s"}}}},
    504: {"model": ErrorResponse, "description": "Past GF_TIMEOUT_S",
          "content": {"application/json": {"example": {
              "detail": "request exceeded the 120 s time limit"}}}},
}
_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"description": "Hand and object as JSON, or one GLB scene with "
                         "`Accept: model/gltf-binary`",
          "content": {"application/json": {
              "schema": {"$ref": "#/components/schemas/ReconstructResponse"}},
              GLB_MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"}}}},
    **_ERRORS,
}
_FORM_SCHEMA = {
    "type": "object", "required": ["image"],
    "properties": {
        "image": {"type": "string", "format": "binary",
                  "description": "RGB photo or render of one right hand holding an object: "
                                 "PNG, JPEG or WebP."},
        "object": {"type": "string", "format": "binary",
                   "description": "Known-object models only: the object (.ply .obj .off .stl "
                                  ".glb mesh or points, .xyz/.txt/.csv, .npy) in its own frame, "
                                  "in `units`."},
        "fit_hand": {"type": "boolean", "default": True},
        "refine": {"type": "boolean", "default": True},
        "units": {"type": "string", "enum": ["m", "cm", "mm"], "default": "m"},
        "seed": {"type": "integer", "minimum": 0, "default": 0},
        "model": {"type": "string"},
    },
}
_OPENAPI_EXTRA = {"requestBody": {"required": True, "content": {
    "multipart/form-data": {"schema": _FORM_SCHEMA, "example": {"fit_hand": True, "units": "mm"}},
}}}


@dataclass
class ReconstructJob:
    """What a worker needs to answer one request."""

    state: AppState
    want_glb: bool
    read_s: float
    queue_s: float = 0.0


@router.post("/reconstruct", summary="Reconstruct hand and object from one RGB image",
             responses=_RESPONSES, openapi_extra=_OPENAPI_EXTRA, response_class=Response)
async def post_reconstruct(request: Request) -> Response:
    """Reconstruct the hand (field surface and fitted hand model with 21 joints) and the
    object from one RGB image of a right hand holding an object.

    Send multipart ``image`` (PNG, JPEG or WebP); for a known-object model also ``object``
    (mesh or point cloud in its own frame). Lengths in the response are in ``units``, in the
    hand-root-relative camera frame (OpenCV axes; origin at the wrist). Send
    ``Accept: model/gltf-binary`` for one GLB scene instead of JSON.
    """
    state = app_state(request)
    settings = state.settings
    want_glb = wants_glb(request.headers.get("accept"))
    media = (request.headers.get("content-type") or "").split(";")[0].strip().lower()
    if media != "multipart/form-data":
        raise HTTPException(415, f"unsupported request body type {media or '(none)'!r}: send "
                                 "multipart/form-data with an 'image' file field")
    state.require_model(None, RECONSTRUCTION_TASK)  # 503 before admitting anything
    async with state.pool.reserve() as ticket:
        start = time.perf_counter()
        form = await read_form(request, settings.max_upload_bytes, max_files=2)
        try:
            fields = form_fields(form, exclude=("image", "object"))
            params = validate_params(fields)
            image_upload = form_upload(form, "image")
            if image_upload is None:
                raise HTTPException(422, "missing the image file (multipart field 'image')")
            object_upload = form_upload(form, "object")
            extension = None
            if object_upload is not None:
                extension = object_extension(object_upload.filename, object_upload.content_type)
            state.require_model(params.model, RECONSTRUCTION_TASK)
            image_data = await image_upload.read()
            object_data = await object_upload.read() if object_upload is not None else None
        finally:
            await form.close()
        job = ReconstructJob(state, want_glb, read_s=time.perf_counter() - start)
        content, timings = await ticket.run(_job, job, image_data, object_data, extension,
                                            params, ticket)
    state.metrics.observe_stages(timings)
    media_type = GLB_MEDIA_TYPE if want_glb else "application/json"
    headers = ({"Content-Disposition": 'attachment; filename="reconstruction.glb"'}
               if want_glb else None)
    return Response(content, media_type=media_type, headers=headers)


def validate_params(fields: dict[str, Any]) -> ReconstructParams:
    """Form fields checked against :class:`ReconstructParams` (422 with pydantic's errors)."""
    try:
        return ReconstructParams.model_validate(fields)
    except ValidationError as exc:
        errors = exc.errors(include_url=False, include_context=False)
        for error in errors:
            error["loc"] = ("body", *error["loc"])
        raise RequestValidationError(errors) from None


# -- worker side (runs in a worker thread) -----------------------------------------------------

def _job(job: ReconstructJob, image_data: bytes, object_data: bytes | None,
         extension: str | None, params: ReconstructParams,
         ticket: Any) -> tuple[bytes, dict[str, float]]:
    job.queue_s = ticket.queue_s
    state = job.state
    model = state.require_model(params.model, RECONSTRUCTION_TASK)
    reconstructor = model.generator
    start = time.perf_counter()
    image: ImageInput = decode_image(image_data, state.settings.max_image_pixels)
    object_points = None
    if object_data is not None:
        if not getattr(reconstructor, "needs_object", False):
            raise HTTPException(422, f"model {model.name!r} reconstructs the object from the "
                                     "image and takes no 'object'; use a known-object model")
        assert extension is not None
        obj = decode_object_file(object_data, extension,
                                 mesh_sample_count(state.settings.max_points), params.seed)
        object_points, _ = validate_object_points(obj.points, params.units)
        if len(object_points) > state.settings.max_points:
            object_points = random_subsample(object_points, state.settings.max_points,
                                              params.seed)[0]
    elif getattr(reconstructor, "needs_object", False):
        raise HTTPException(422, f"model {model.name!r} is a known-object model: upload the "
                                 "object (multipart field 'object')")
    decode_s = time.perf_counter() - start
    raise_if_cancelled()
    result = reconstructor.reconstruct(  # type: ignore[attr-defined]
        image.rgb, object_points=object_points, fit_hand=params.fit_hand, seed=params.seed,
        refine=params.refine)
    raise_if_cancelled()
    timings = {"read": job.read_s, "queue": job.queue_s, "decode": decode_s}
    timings.update({stage if stage != "total" else "reconstruct": float(seconds)
                    for stage, seconds in result.timings.items()})
    timings["total"] = job.read_s + job.queue_s + (time.perf_counter() - start)
    start = time.perf_counter()
    response = reconstruct_response(result, model.info, params.units, image,
                                    object_points is not None, timings)
    content = reconstruct_glb(response) if job.want_glb else response.model_dump_json().encode()
    timings["serialize"] = time.perf_counter() - start  # reported in /metrics only
    return content, timings
