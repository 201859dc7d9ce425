"""Request bodies in, validated geometry out: the one place uploads are read and checked.

Reading (async, on the event loop, bounded):

* :func:`read_body` — the raw body (JSON requests), at most ``max_bytes``;
* :func:`read_form` — a multipart form; files spool to disk above 1 MiB.

Both check ``Content-Length`` first (413 without reading anything) and count bytes while
streaming (413 as soon as the limit is passed, for chunked bodies or lying headers), so a
60 MB upload against a 50 MiB limit is never buffered.

Decoding and validation (CPU-bound: call them inside a worker job):

* :func:`decode_object_file` — .ply .obj .off .stl .glb (trimesh), .xyz/.txt/.csv
  (``x y z`` per line), .npy (N×3, ``allow_pickle=False``); meshes are sampled to points;
* :func:`points_from_json` — ``[[x, y, z], ...]``;
* :func:`validate_object_points` — finite, ≥ :data:`MIN_POINTS`, not degenerate, and a
  hand-sized object (:data:`MIN_OBJECT_SIZE_M` … :data:`MAX_OBJECT_SIZE_M`).

Every failure is an :class:`fastapi.HTTPException` with an honest status code: 400
unreadable/malformed, 413 too large, 415 unsupported type, 422 invalid content.
"""

from __future__ import annotations

import io
from collections.abc import Awaitable, Callable, MutableMapping
from dataclasses import dataclass
from pathlib import PurePath
from typing import Any

import numpy as np
from fastapi import HTTPException, Request
from starlette.datastructures import FormData, UploadFile
from starlette.formparsers import MultiPartException

from model.geometry.units import UNITS, from_metres, to_metres

MIN_POINTS = 100
MIN_OBJECT_SIZE_M = 0.02
MAX_OBJECT_SIZE_M = 0.40
MESH_TYPES = {".ply": "ply", ".obj": "obj", ".off": "off", ".stl": "stl", ".glb": "glb"}
TEXT_TYPES = (".xyz", ".txt", ".csv")
OBJECT_EXTENSIONS = (*MESH_TYPES, *TEXT_TYPES, ".npy")
# Part content types some clients send instead of a file name extension.
_CONTENT_TYPE_EXTENSIONS = {"model/gltf-binary": ".glb", "model/stl": ".stl", "model/obj": ".obj",
                            "application/x-npy": ".npy", "text/csv": ".csv"}
# Formats that are certainly not geometry: recognised so the caller hears what they sent.
_SIGNATURES = ((b"\x89PNG\r\n\x1a\n", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"),
               (b"GIF87a", "a GIF image"), (b"GIF89a", "a GIF image"), (b"%PDF", "a PDF document"),
               (b"PK\x03\x04", "a ZIP archive"), (b"\x1f\x8b", "a gzip archive"))

Receive = Callable[[], Awaitable[MutableMapping[str, Any]]]


# -- reading --------------------------------------------------------------------------------

def _too_large(max_bytes: int) -> HTTPException:
    return HTTPException(413, f"request body exceeds the {max_bytes / 2**20:g} MiB limit "
                              "(GF_MAX_UPLOAD_MB)")


def _check_content_length(request: Request, max_bytes: int) -> None:
    raw = request.headers.get("content-length")
    if raw is None:
        return
    try:
        length = int(raw)
    except ValueError:
        raise HTTPException(400, f"invalid Content-Length header {raw!r}") from None
    if length > max_bytes:
        raise _too_large(max_bytes)


def limited_request(request: Request, max_bytes: int) -> Request:
    """A view of ``request`` whose body stream raises 413 past ``max_bytes``."""
    _check_content_length(request, max_bytes)
    receive: Receive = request.receive
    received = 0

    async def limited_receive() -> MutableMapping[str, Any]:
        nonlocal received
        message = await receive()
        if message["type"] == "http.request":
            received += len(message.get("body", b""))
            if received > max_bytes:
                raise _too_large(max_bytes)
        return message

    return Request(request.scope, receive=limited_receive)


async def read_body(request: Request, max_bytes: int) -> bytes:
    """The whole body, at most ``max_bytes`` (413 otherwise, without reading the rest)."""
    chunks = []
    async for chunk in limited_request(request, max_bytes).stream():
        chunks.append(chunk)
    return b"".join(chunks)


async def read_form(request: Request, max_bytes: int, max_fields: int = 32,
                    max_files: int = 1) -> FormData:
    """A multipart (or urlencoded) form, at most ``max_bytes``, at most ``max_files`` files.

    The caller must ``await form.close()`` (spooled files).
    """
    try:
        return await limited_request(request, max_bytes).form(max_files=max_files,
                                                              max_fields=max_fields)
    except MultiPartException as exc:
        raise HTTPException(400, f"malformed multipart body: {exc.message}") from None


def form_upload(form: FormData, name: str = "file") -> UploadFile | None:
    """The uploaded file of field ``name`` (400 if the field is text, not a file)."""
    value = form.get(name)
    if value is None:
        return None
    if not isinstance(value, UploadFile):
        raise HTTPException(400, f"form field '{name}' must be a file upload")
    return value


def form_fields(form: FormData, exclude: tuple[str, ...] = ("file",)) -> dict[str, str]:
    """Text fields of ``form`` (files excluded; 422 if a field is repeated)."""
    fields: dict[str, str] = {}
    for key, value in form.multi_items():
        if key in exclude or isinstance(value, UploadFile):
            continue
        if key in fields:
            raise HTTPException(422, f"form field '{key}' given more than once")
        fields[key] = value
    return fields


def sniff(data: bytes) -> str | None:
    """A human name for ``data``'s format if it is a known non-geometry format."""
    head = data[:16]
    for magic, name in _SIGNATURES:
        if head.startswith(magic):
            return name
    if head[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "a WebP image"
    return None


# -- decoding -------------------------------------------------------------------------------

@dataclass
class ObjectInput:
    """An object as uploaded, in the caller's units and frame.

    Attributes
    ----------
    points : (N, 3) float64 surface points (sampled when the upload was a mesh)
    mesh_vertices, mesh_faces : the uploaded mesh, or None for a point cloud
    source : "mesh" or "points"
    """

    points: np.ndarray
    mesh_vertices: np.ndarray | None = None
    mesh_faces: np.ndarray | None = None
    source: str = "points"


def object_extension(filename: str | None, content_type: str | None) -> str:
    """The lower-case extension that selects the decoder (415 if unsupported)."""
    suffix = PurePath(filename or "").suffix.lower()
    if not suffix and content_type:
        suffix = _CONTENT_TYPE_EXTENSIONS.get(content_type.split(";")[0].strip().lower(), "")
    if suffix not in OBJECT_EXTENSIONS:
        shown = suffix or f"no extension (content type {content_type or 'unknown'})"
        raise HTTPException(415, f"unsupported object file type: {shown}; accepted: "
                                 f"{', '.join(OBJECT_EXTENSIONS)}")
    return suffix


# Surface samples drawn from an uploaded mesh (at most GF_MAX_POINTS). The pipeline reads
# 1,024 of them (the encoder) and 3,000 (the refinement's object SDF); sampling 30,000 cost
# 0.3-0.5 s of a one-grasp request for nothing (mesh sampling, validation, the reach test).
MESH_SAMPLE_POINTS = 5000


def mesh_sample_count(max_points: int) -> int:
    """Points sampled from an uploaded mesh: ``min(GF_MAX_POINTS, MESH_SAMPLE_POINTS)``."""
    return min(int(max_points), MESH_SAMPLE_POINTS)


def decode_object_file(data: bytes, extension: str, sample_count: int, seed: int) -> ObjectInput:
    """Decode an uploaded object (see module docstring) into points in the caller's units.

    Parameters
    ----------
    data : file bytes
    extension : from :func:`object_extension`
    sample_count : surface samples drawn from a mesh
    seed : seed of the surface sampling
    """
    if not data:
        raise HTTPException(400, "the uploaded file is empty")
    other = sniff(data)
    if other is not None:
        raise HTTPException(415, f"the uploaded '{extension}' file is {other}, not a point "
                                 "cloud or mesh")
    if extension == ".npy":
        return ObjectInput(points=_points_array(_load_npy(data), "the .npy array"))
    if extension in TEXT_TYPES:
        return ObjectInput(points=_points_array(_load_text(data, extension), "the point list"))
    return _load_mesh(data, MESH_TYPES[extension], sample_count, seed)


def _load_npy(data: bytes) -> np.ndarray:
    try:
        array = np.load(io.BytesIO(data), allow_pickle=False)
    except ValueError as exc:  # pickled object arrays, bad header, truncated data
        raise HTTPException(400, f"unreadable .npy file: {_short(exc)}") from None
    except Exception as exc:  # EOFError, OSError, ... from np.load's format reader
        raise HTTPException(400, f"unreadable .npy file: {_short(exc)}") from None
    if not isinstance(array, np.ndarray):  # .npz archive
        raise HTTPException(400, "expected a .npy array, got an .npz archive")
    if not np.issubdtype(array.dtype, np.number) or np.iscomplexobj(array):
        raise HTTPException(422, f".npy array must be real numbers, got dtype {array.dtype}")
    return array


def _load_text(data: bytes, extension: str) -> np.ndarray:
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise HTTPException(400, f"{extension} file is not UTF-8 text") from None
    lines = [line for line in text.replace(",", " ").replace(";", " ").splitlines()
             if line.strip() and not line.lstrip().startswith("#")]
    if lines and not _is_numeric(lines[0]):
        lines = lines[1:]  # a header such as "x,y,z"
    if not lines:
        raise HTTPException(400, f"{extension} file has no points")
    try:
        array = np.loadtxt(lines, dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise HTTPException(400, f"malformed {extension} file (expected 'x y z' per line): "
                                 f"{_short(exc)}") from None
    return array


def _is_numeric(line: str) -> bool:
    try:
        [float(token) for token in line.split()]
    except ValueError:
        return False
    return True


def _load_mesh(data: bytes, file_type: str, sample_count: int, seed: int) -> ObjectInput:
    import trimesh

    from model.geometry.sampling import sample_surface

    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=file_type, process=False)
    except Exception as exc:  # trimesh raises many types for malformed files
        raise HTTPException(400, f"unreadable .{file_type} file: {_short(exc)}") from None
    if file_type == "ply":
        _check_ply_counts(data, loaded)
    meshes, clouds = _split_geometry(loaded)
    if meshes:
        vertices = np.concatenate([np.asarray(m.vertices, np.float64) for m in meshes])
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        faces = np.concatenate([np.asarray(m.faces, np.int64) + o for m, o in zip(meshes, offsets,
                                                                                  strict=True)])
        if not np.isfinite(vertices).all():
            raise HTTPException(422, "mesh vertices contain NaN or infinite coordinates")
        try:
            points = sample_surface(vertices, faces, sample_count, seed)[0]
        except ValueError as exc:  # zero area, bad face indices
            raise HTTPException(422, f"cannot sample the mesh surface: {_short(exc)}") from None
        return ObjectInput(points=points, mesh_vertices=vertices, mesh_faces=faces, source="mesh")
    if clouds:
        points = np.concatenate([np.asarray(c.vertices, np.float64) for c in clouds])
        if points.ndim != 2 or points.shape[1] != 3:
            raise HTTPException(400, f"malformed .{file_type} file: vertices of shape "
                                     f"{tuple(points.shape)}")
        return ObjectInput(points=points)
    raise HTTPException(400, f"the .{file_type} file contains no mesh or points")


def _split_geometry(loaded: Any) -> tuple[list[Any], list[Any]]:
    import trimesh

    if isinstance(loaded, trimesh.Scene):
        geometries = []
        for node in loaded.graph.nodes_geometry:
            transform, name = loaded.graph[node]
            geometry = loaded.geometry[name].copy()
            geometry.apply_transform(transform)
            geometries.append(geometry)
    else:
        geometries = [loaded]
    meshes = [g for g in geometries if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0]
    clouds = [g for g in geometries if isinstance(g, trimesh.PointCloud | trimesh.Trimesh)
              and len(g.vertices) > 0 and not (isinstance(g, trimesh.Trimesh) and len(g.faces))]
    return meshes, clouds


def _check_ply_counts(data: bytes, loaded: Any) -> None:
    # trimesh silently returns fewer faces for a truncated ASCII PLY; compare with the header.
    end = data.find(b"end_header")
    if end < 0:
        raise HTTPException(400, "unreadable .ply file: no end_header")
    declared: dict[str, int] = {}
    for line in data[:end].decode("ascii", errors="replace").splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == "element" and parts[2].isdigit():
            declared[parts[1]] = int(parts[2])
    got = {"vertex": len(getattr(loaded, "vertices", ())), "face": len(getattr(loaded, "faces", ()))}
    for element, count in got.items():
        if element in declared and declared[element] != count:
            raise HTTPException(400, f"truncated or malformed .ply file: header declares "
                                     f"{declared[element]} {element} elements, file holds {count}")


def points_from_json(points: Any) -> np.ndarray:
    """``[[x, y, z], ...]`` -> (N, 3) float64 (422 if it is not that)."""
    if not isinstance(points, list):
        raise HTTPException(422, "'points' must be a list of [x, y, z] triples")
    try:
        array = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise HTTPException(422, "'points' must be a list of [x, y, z] number triples") from None
    return _points_array(array, "'points'")


def _points_array(array: np.ndarray, what: str) -> np.ndarray:
    array = np.asarray(array, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3:
        raise HTTPException(422, f"{what} must have shape (N, 3), got {tuple(array.shape)}")
    return array


def _short(exc: BaseException, limit: int = 200) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return text[:limit]


# -- validation -----------------------------------------------------------------------------

@dataclass
class ObjectSummary:
    """What the service measured about the object (caller's units unless named ``_m``).

    Attributes
    ----------
    num_points : points received (after mesh sampling)
    centre : (3,) centre of the bounding box
    extent : largest extent (width along the widest direction, :func:`largest_extent`)
    extent_m : the same in metres
    """

    num_points: int
    centre: np.ndarray
    extent: float
    extent_m: float


def validate_object_points(points: np.ndarray, units: str) -> tuple[np.ndarray, ObjectSummary]:
    """Check an object cloud and convert it to metres.

    Parameters
    ----------
    points : (N, 3) float, in ``units``
    units : "m", "cm" or "mm"

    Returns
    -------
    points_m : (N, 3) float64, metres, caller's frame
    summary : ObjectSummary

    Raises
    ------
    HTTPException
        422 for NaN/inf coordinates, fewer than :data:`MIN_POINTS` points, a cloud on a
        point, line or plane, or an object outside 2-40 cm.
    """
    if units not in UNITS:
        raise HTTPException(422, f"units must be one of {', '.join(UNITS)}, got {units!r}")
    points = np.asarray(points, dtype=np.float64)
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise HTTPException(422, f"{int(bad.sum())} of {len(points)} points have NaN or "
                                 "infinite coordinates")
    if len(points) < MIN_POINTS:
        raise HTTPException(422, f"the object has {len(points)} points; at least {MIN_POINTS} "
                                 "are needed")
    points_m = to_metres(points, units)
    centre_m = 0.5 * (points_m.min(axis=0) + points_m.max(axis=0))
    extents_m = principal_extents(points_m)
    largest = largest_extent(points_m)
    tolerance = max(1e-9, 1e-6 * largest)
    if extents_m[1] <= tolerance:
        shape = "one point" if largest <= 1e-9 else "a line"
        raise HTTPException(422, f"degenerate object: all points lie on {shape}")
    if extents_m[2] <= tolerance:
        raise HTTPException(422, "degenerate object: all points lie on a plane (zero thickness)")
    if not MIN_OBJECT_SIZE_M <= largest <= MAX_OBJECT_SIZE_M:
        verdict = "too large" if largest > MAX_OBJECT_SIZE_M else "too small"
        raise HTTPException(
            422, f"object {verdict} for a hand: its largest extent is "
                 f"{from_metres(largest, units):.4g} {units} = {largest * 100:.4g} cm, assuming "
                 f"units='{units}'; a hand grasps objects of {MIN_OBJECT_SIZE_M * 100:g}-"
                 f"{MAX_OBJECT_SIZE_M * 100:g} cm (set 'units' to the units of your coordinates)")
    summary = ObjectSummary(num_points=len(points), centre=from_metres(centre_m, units),
                            extent=float(from_metres(largest, units)), extent_m=largest)
    return points_m, summary


def _sphere_directions(n: int = 256) -> np.ndarray:
    # Fibonacci sphere (one hemisphere suffices: a width is the same both ways).
    k = np.arange(n) + 0.5
    z = k / n
    radius = np.sqrt(1.0 - z**2)
    angle = np.pi * (1.0 + 5.0**0.5) * k
    return np.stack([radius * np.cos(angle), radius * np.sin(angle), z], axis=1)


_DIRECTIONS = _sphere_directions()


def largest_extent(points: np.ndarray) -> float:
    """Width of ``points`` along the direction where it is widest (same units).

    Checked over the principal axes and 256 fixed directions: a few percent below the
    cloud's diameter at worst, and (almost) independent of how the object is rotated.
    """
    centred = points - points.mean(axis=0)
    _, axes = np.linalg.eigh(centred.T @ centred)
    directions = np.concatenate([axes.T, _DIRECTIONS])
    low = np.full(len(directions), np.inf)
    high = np.full(len(directions), -np.inf)
    for start in range(0, len(centred), 65536):  # bounded temporary memory
        projected = centred[start:start + 65536] @ directions.T
        low = np.minimum(low, projected.min(axis=0))
        high = np.maximum(high, projected.max(axis=0))
    return float((high - low).max())


def principal_extents(points: np.ndarray) -> np.ndarray:
    """(3,) extents of ``points`` along its principal axes, largest first (same units)."""
    centred = points - points.mean(axis=0)
    # Principal axes from the 3×3 covariance: cheap for any N.
    _, axes = np.linalg.eigh(centred.T @ centred)
    projected = centred @ axes
    extents = projected.max(axis=0) - projected.min(axis=0)
    return np.sort(extents)[::-1]


# -- images (POST /reconstruct) -------------------------------------------------------------

IMAGE_FORMATS = {"PNG": "png", "JPEG": "jpeg", "WEBP": "webp"}
MIN_IMAGE_SIDE = 16
MAX_IMAGE_ASPECT = 10.0


@dataclass
class ImageInput:
    """A decoded upload: ``rgb`` (H, W, 3) uint8, the file's ``format`` and original ``mode``."""

    rgb: np.ndarray
    format: str
    mode: str


def decode_image(data: bytes, max_pixels: int) -> ImageInput:
    """Decode an uploaded PNG, JPEG or WebP image to RGB (CPU-bound: call in a worker job).

    Rules: empty or corrupt/truncated → 400; another known format (GIF, PDF, BMP, TIFF, …)
    → 415; more than ``max_pixels`` pixels, or a decompression bomb by PIL's limit
    (``PIL.Image.MAX_IMAGE_PIXELS``) → 413, refused from the header before any pixel is
    decoded; a side below :data:`MIN_IMAGE_SIDE` px or an aspect ratio above
    :data:`MAX_IMAGE_ASPECT` → 422. Any mode (grey, palette, RGBA, CMYK, 16-bit) is
    converted to RGB (alpha dropped); the EXIF orientation is applied; an animated image
    uses its first frame.
    """
    import warnings

    from PIL import Image, ImageOps, UnidentifiedImageError

    if not data:
        raise HTTPException(400, "the uploaded image is empty")
    other = sniff(data)
    if other is not None and other not in ("a PNG image", "a JPEG image", "a WebP image"):
        raise HTTPException(415, f"the uploaded image is {other}; send PNG, JPEG or WebP")
    try:
        with warnings.catch_warnings():
            # PIL warns above MAX_IMAGE_PIXELS and raises above twice that: refuse both.
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            image = Image.open(io.BytesIO(data), formats=list(IMAGE_FORMATS))
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as exc:
        raise HTTPException(413, f"image refused as a decompression bomb: {_short(exc)}") from None
    except UnidentifiedImageError:
        if other is None and _image_signature(data) is not None:
            raise HTTPException(415, f"the uploaded image is {_image_signature(data)}; send "
                                     "PNG, JPEG or WebP") from None
        raise HTTPException(400, "unreadable image: not a valid PNG, JPEG or WebP file") from None
    except Exception as exc:  # truncated headers raise assorted errors
        raise HTTPException(400, f"unreadable image: {_short(exc)}") from None
    width, height = image.size
    if width * height > max_pixels:
        raise HTTPException(413, f"image of {width}×{height} = {width * height} pixels exceeds "
                                 f"the limit of {max_pixels} (GF_MAX_IMAGE_PIXELS)")
    if min(width, height) < MIN_IMAGE_SIDE:
        raise HTTPException(422, f"image of {width}×{height} pixels is too small: both sides "
                                 f"must be at least {MIN_IMAGE_SIDE} px")
    if max(width, height) > MAX_IMAGE_ASPECT * min(width, height):
        raise HTTPException(422, f"image of {width}×{height} pixels: aspect ratio above "
                                 f"{MAX_IMAGE_ASPECT:g} is not a photo of a hand")
    fmt, mode = str(image.format), str(image.mode)
    try:
        image.seek(0)
        image.load()
        image = ImageOps.exif_transpose(image)
        rgb = np.asarray(image.convert("RGB"), dtype=np.uint8)
    except Exception as exc:  # truncated or corrupt pixel data
        raise HTTPException(400, f"corrupt or truncated {fmt} image: {_short(exc)}") from None
    return ImageInput(rgb=np.ascontiguousarray(rgb), format=IMAGE_FORMATS.get(fmt, fmt), mode=mode)


_OTHER_IMAGE_SIGNATURES = ((b"BM", "a BMP image"), (b"II*\x00", "a TIFF image"),
                           (b"MM\x00*", "a TIFF image"), (b"\x00\x00\x01\x00", "an ICO image"))


def _image_signature(data: bytes) -> str | None:
    for magic, name in _OTHER_IMAGE_SIGNATURES:
        if data.startswith(magic):
            return name
    return None
