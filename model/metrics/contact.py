"""Hand-object contact: per-sample report and the dataset-level contact ratio.

A hand vertex is *in contact* when its signed distance to the object
surface (negative inside the object) is at most ``threshold_m``: it touches
the object or penetrates it. A sample is in contact when any hand vertex is.

Threshold choice: the paper counts a sample as in contact when "any point on
the surface of the hand is on or inside the surface of the object" and
computes the contact ratio as the share of samples with penetration depth
above zero, i.e. ``threshold_m = 0`` on exact surfaces. Meshes fitted to a
field, or posed by an optimiser that stops at a contact margin, end a hair
short of the surface, so obman / GraspTTA-style evaluation uses a small
positive tolerance; we default to 2 mm (about a fifth of a finger's
thickness, and below what is visible as a gap in renders). Pass
``threshold_m=0.0`` for the strict paper definition.

The sign uses the (fast) generalised winding number of the object, so slightly
non-watertight objects still work.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from model.geometry.sdf import as_mesh, as_points
from model.metrics.solid import Solid

__all__ = [
    "FINGER_NAMES",
    "PART_NAMES",
    "ContactReport",
    "contact_ratio",
    "contact_report",
]

#: Hand part labels, index = label (0 palm, 1 thumb, ..., 5 little).
PART_NAMES: tuple[str, ...] = ("palm", "thumb", "index", "middle", "ring", "little")
FINGER_NAMES: tuple[str, ...] = PART_NAMES[1:]


@dataclass(frozen=True)
class ContactReport:
    """Contact between one hand and one object.

    Attributes
    ----------
    in_contact : bool
        Any hand vertex within ``threshold_m`` of the object surface or inside it.
    per_part : dict of str to bool
        Contact per hand part (keys :data:`PART_NAMES`); empty when no
        ``vertex_parts`` were given.
    fingers_in_contact : int
        How many of the five fingers (thumb..little) are in contact; 0 when
        no ``vertex_parts`` were given.
    min_distance_m : float
        Smallest signed distance of a hand vertex to the object, metres
        (negative: the deepest vertex penetration).
    contact_vertex_ids : (k,) int64
        Hand vertices in contact.
    threshold_m : float
        Threshold used, metres.
    """

    in_contact: bool
    per_part: dict[str, bool]
    fingers_in_contact: int
    min_distance_m: float
    contact_vertex_ids: np.ndarray
    threshold_m: float


def contact_report(
    hand_vertices: ArrayLike,
    hand_faces: ArrayLike,
    vertex_parts: ArrayLike | None,
    object_vertices: ArrayLike,
    object_faces: ArrayLike,
    threshold_m: float = 0.002,
    object_solid: Solid | None = None,
) -> ContactReport:
    """Which hand vertices and parts touch or penetrate the object.

    Parameters
    ----------
    hand_vertices : (V, 3) float, metres
    hand_faces : (F, 3) int
        Unused by the test itself (vertices decide); validated for shape.
    vertex_parts : (V,) int in 0..5, optional
        Part label of each hand vertex (0 palm, 1 thumb, 2 index, 3 middle,
        4 ring, 5 little).
    object_vertices : (n, 3) float, metres
    object_faces : (m, 3) int
    threshold_m : float, metres
        Vertices with signed distance ``<= threshold_m`` are in contact.
    object_solid : Solid, optional
        The object mesh already prepared (same vertices and faces), shared across calls.

    Returns
    -------
    ContactReport
    """
    hand_v, _ = as_mesh(hand_vertices, hand_faces)
    obj_v, obj_f = as_mesh(object_vertices, object_faces)
    sdf = (object_solid or Solid(obj_v, obj_f)).signed_distance(as_points(hand_v))
    touching = sdf <= float(threshold_m)
    per_part: dict[str, bool] = {}
    fingers = 0
    if vertex_parts is not None:
        parts = np.asarray(vertex_parts).astype(np.int64, copy=False)
        if parts.shape != (len(hand_v),):
            raise ValueError(f"vertex_parts must be ({len(hand_v)},), got {parts.shape}")
        if parts.size and (parts.min() < 0 or parts.max() >= len(PART_NAMES)):
            raise ValueError("vertex_parts labels must lie in 0..5")
        touched = np.zeros(len(PART_NAMES), dtype=bool)
        touched[np.unique(parts[touching])] = True
        per_part = {name: bool(touched[i]) for i, name in enumerate(PART_NAMES)}
        fingers = int(touched[1:].sum())
    return ContactReport(
        in_contact=bool(touching.any()),
        per_part=per_part,
        fingers_in_contact=fingers,
        min_distance_m=float(sdf.min()),
        contact_vertex_ids=np.flatnonzero(touching).astype(np.int64),
        threshold_m=float(threshold_m),
    )


def contact_ratio(reports: Iterable[ContactReport | bool]) -> float:
    """Share of samples in contact, percent.

    Parameters
    ----------
    reports : iterable of ContactReport or bool
        One entry per sample.

    Returns
    -------
    float
        ``100 * (# in contact) / (# samples)``; NaN for no samples.
    """
    flags = [r.in_contact if isinstance(r, ContactReport) else bool(r) for r in reports]
    if not flags:
        return float("nan")
    return 100.0 * float(np.mean(flags))
