"""The reconstruction model's image input: where to crop, and how.

Training (``training/image_dataset.py``) and inference (:mod:`model.pipeline.reconstruct`)
share these functions so that the network sees the same kind of crop in both:

- a **square box** around hand and object, in pixels ``(x0, y0, x1, y1)`` (x right,
  y down, corners of the box, not pixel centres), ``crop_scale`` × the larger side of
  their tight box (training jitters scale and centre);
- the box **cropped and resized** to ``size`` × ``size`` with bilinear resampling; parts
  of the box outside the image are filled with the background colour (the image's
  border median), so a box near the edge looks like more background, not black;
- RGB as float in [0, 1], ``(3, S, S)``.

At training time the tight box comes from the projected ground-truth surface points; at
inference from :func:`foreground_box` (pixels that differ from the border colour — right
for renders and photos on a plain background) or from a box the caller gives.
"""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from PIL import Image

DEFAULT_CROP_SCALE = 1.3
"""Side of the crop / larger side of the tight hand+object box (training's mean)."""

Box = tuple[float, float, float, float]


def project_points(points: ArrayLike, cam_K: ArrayLike, cam_T: ArrayLike) -> NDArray[np.float64]:
    """Pixel coordinates (n, 2) of world points (n, 3) m under ``cam_T`` (4, 4, world→OpenCV
    camera) and ``cam_K`` (3, 3); points behind the camera are dropped."""
    pts = np.asarray(points, dtype=np.float64)
    T = np.asarray(cam_T, dtype=np.float64)
    cam = pts @ T[:3, :3].T + T[:3, 3]
    cam = cam[cam[:, 2] > 1e-6]
    uv = cam @ np.asarray(cam_K, dtype=np.float64).T
    return uv[:, :2] / uv[:, 2:3]


def tight_box(uv: ArrayLike) -> Box:
    """Bounding box ``(x0, y0, x1, y1)`` of pixel coordinates (n, 2)."""
    p = np.asarray(uv, dtype=np.float64)
    if p.ndim != 2 or len(p) == 0:
        raise ValueError("tight_box needs at least one pixel coordinate")
    lo, hi = p.min(axis=0), p.max(axis=0)
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def square_box(box: Box, scale: float = DEFAULT_CROP_SCALE,
               shift: tuple[float, float] = (0.0, 0.0), min_side: float = 8.0) -> Box:
    """Square box ``scale`` × the larger side of ``box``, centred on it, moved by ``shift``
    (fractions of the new side)."""
    x0, y0, x1, y1 = box
    side = max(x1 - x0, y1 - y0, min_side) * float(scale)
    cx = 0.5 * (x0 + x1) + shift[0] * side
    cy = 0.5 * (y0 + y1) + shift[1] * side
    return cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2


def border_colour(image: NDArray[np.uint8]) -> tuple[int, int, int]:
    """Median RGB of the outermost pixel ring of an (H, W, 3) uint8 image."""
    ring = np.concatenate([image[0], image[-1], image[:, 0], image[:, -1]])
    return tuple(int(v) for v in np.median(ring, axis=0))  # type: ignore[return-value]


def foreground_box(image: NDArray[np.uint8], threshold: int = 24) -> Box | None:
    """Tight box of pixels whose colour differs from :func:`border_colour` by more than
    ``threshold`` (max over channels); None when no pixel does (a blank image)."""
    bg = np.asarray(border_colour(image), dtype=np.int16)
    diff = np.abs(image.astype(np.int16) - bg).max(axis=2) > threshold
    ys, xs = np.nonzero(diff)
    if len(xs) == 0:
        return None
    return float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)


def crop_resize(image: NDArray[np.uint8] | Image.Image, box: Box, size: int,
                fill: tuple[int, int, int] | None = None) -> Image.Image:
    """The ``box`` of ``image`` resampled to ``size`` × ``size`` (bilinear); outside the
    image is ``fill`` (default: :func:`border_colour`)."""
    pil = image if isinstance(image, Image.Image) else Image.fromarray(np.asarray(image))
    if fill is None:
        fill = border_colour(np.asarray(pil))
    # Shrinking by more than 2x: resize first (with antialiasing) so the crop is not aliased.
    side = max(box[2] - box[0], 1e-6)
    factor = int(side // (2 * size))
    if factor >= 2:
        pil = pil.reduce(factor)
        box = tuple(v / factor for v in box)  # type: ignore[assignment]
    return pil.transform((size, size), Image.Transform.EXTENT, data=tuple(box),
                         resample=Image.Resampling.BILINEAR, fillcolor=fill)


def to_tensor(image: Image.Image | NDArray[np.uint8]) -> torch.Tensor:
    """RGB (H, W, 3) uint8 -> (3, H, W) float32 in [0, 1]."""
    arr = np.asarray(image, dtype=np.float32) / 255.0
    return torch.from_numpy(np.ascontiguousarray(arr.transpose(2, 0, 1)))
