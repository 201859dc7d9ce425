"""Procedural everyday objects at real scale for the synthetic ObMan-like dataset.

Each category is a small constructive-solid-geometry program (revolved 2D
profiles, extrusions, convex hulls of spheres and tori, Boolean unions and
differences) evaluated with ``manifold3d``. Manifold's kernel guarantees a
closed, oriented 2-manifold for every result, so objects need no repair and no
marching cubes: they are exact, fast (a few milliseconds each) and
bit-reproducible for a given seed.

Conventions (shared with the rest of the project, see ``DESIGN.md``):

- units are metres, vertices are ``float32``, faces ``int32`` with outward
  (counter-clockwise seen from outside) winding;
- the canonical up axis is +z: objects stand (bottle, mug, ...) or lie
  (knife, phone, remote) in their resting pose on a table;
- every object is centred so that its **area-weighted surface centroid** (the
  expected centroid of uniformly sampled surface points, i.e. of the encoder's
  object point cloud) is at the origin;
- every object is one connected, watertight, winding-consistent mesh with
  positive volume, largest extent 3-25 cm and 500-5,000 faces. Mugs have genus
  1 (the handle hole), every other category genus 0.

Builders work internally in millimetres (readable constants) and record their
shape parameters in ``ObjectMesh.params`` in metres (keys ending ``_m``) or as
unitless numbers.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import manifold3d as mf
import numpy as np
import trimesh

__all__ = [
    "CATEGORIES",
    "EXPECTED_GENUS",
    "MAX_EXTENT_M",
    "MAX_FACES",
    "MIN_EXTENT_M",
    "MIN_FACES",
    "ObjectMesh",
    "centre_on_surface_centroid",
    "make_object",
    "make_objects",
    "manifold_to_object",
    "mesh_problems",
    "object_seeds",
]

CATEGORIES: tuple[str, ...] = (
    "bottle",
    "bowl",
    "can",
    "mug",
    "jar",
    "knife",
    "phone",
    "camera",
    "remote",
    "box",
)
"""The procedural categories, in the order ``make_objects`` emits them."""

MIN_EXTENT_M = 0.03
MAX_EXTENT_M = 0.25
MIN_FACES = 500
MAX_FACES = 5000

EXPECTED_GENUS: dict[str, int] = {c: (1 if c == "mug" else 0) for c in CATEGORIES}
"""Topological genus of each category (number of through-holes)."""

_MM = 1e-3  # metres per millimetre
_SEGMENT_TRIES = (48, 40, 32, 24, 20)  # circular resolution, reduced to meet MAX_FACES


@dataclass
class ObjectMesh:
    """A closed triangle mesh of one object.

    Attributes
    ----------
    vertices : (V, 3) float32
        Vertex positions in metres, object frame (+z up, centred).
    faces : (F, 3) int32
        Triangle vertex indices, counter-clockwise seen from outside.
    category : str
        One of ``CATEGORIES``, or e.g. ``"imported"`` / ``"novel"``.
    params : dict
        Shape parameters (metres for keys ending ``_m``) and provenance.
    object_id : str
        Stable identifier, e.g. ``"mug-1234"``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    category: str
    params: dict = field(default_factory=dict)
    object_id: str = ""

    def to_trimesh(self) -> trimesh.Trimesh:
        """Return a ``trimesh.Trimesh`` view (no processing, float64 copy)."""
        return trimesh.Trimesh(
            vertices=self.vertices.astype(np.float64), faces=self.faces, process=False
        )

    @property
    def extents(self) -> np.ndarray:
        """(3,) float64, axis-aligned bounding-box size in metres."""
        return np.ptp(self.vertices.astype(np.float64), axis=0)


# --------------------------------------------------------------------------- checks


def mesh_problems(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    min_extent: float | None = MIN_EXTENT_M,
    max_extent: float | None = MAX_EXTENT_M,
    min_faces: int | None = None,
    max_faces: int | None = MAX_FACES,
    genus: int | None = None,
) -> list[str]:
    """List what keeps a mesh from being a valid dataset object.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    faces : (F, 3) int
    min_extent, max_extent : float or None
        Allowed range of the largest bounding-box extent in metres.
    min_faces, max_faces : int or None
        Allowed face-count range.
    genus : int or None
        Required genus (Euler characteristic ``2 - 2 * genus``).

    Returns
    -------
    list of str
        Human-readable problems; empty when the mesh is valid.
    """
    problems: list[str] = []
    if len(faces) == 0 or len(vertices) == 0:
        return ["empty mesh (no faces)"]
    mesh = trimesh.Trimesh(vertices=np.asarray(vertices, np.float64), faces=faces, process=False)
    if not mesh.is_watertight:
        problems.append("not watertight")
    if not mesh.is_winding_consistent:
        problems.append("inconsistent winding")
    if mesh.is_watertight and mesh.is_winding_consistent:
        volume = mesh.volume
        if not volume > 0:
            problems.append(f"non-positive volume {volume:.3e} m^3 (inward normals?)")
        if genus is not None and mesh.euler_number != 2 - 2 * genus:
            problems.append(f"Euler characteristic {mesh.euler_number}, expected {2 - 2 * genus}")
    n_bodies = int(mesh.body_count)
    if n_bodies != 1:
        problems.append(f"{n_bodies} connected components")
    extent = float(np.ptp(mesh.vertices, axis=0).max())
    if min_extent is not None and extent < min_extent:
        problems.append(f"largest extent {extent:.4f} m < {min_extent} m")
    if max_extent is not None and extent > max_extent:
        problems.append(f"largest extent {extent:.4f} m > {max_extent} m")
    if min_faces is not None and len(faces) < min_faces:
        problems.append(f"{len(faces)} faces < {min_faces}")
    if max_faces is not None and len(faces) > max_faces:
        problems.append(f"{len(faces)} faces > {max_faces}")
    return problems


def centre_on_surface_centroid(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Translate vertices so the area-weighted surface centroid is at the origin.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    faces : (F, 3) int

    Returns
    -------
    (V, 3) float64
        Translated copy of ``vertices``.
    """
    v = np.asarray(vertices, np.float64)
    tri = v[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    centroid = (tri.mean(axis=1) * area[:, None]).sum(axis=0) / area.sum()
    return v - centroid


# ------------------------------------------------------------------ primitives (mm)


class _Params:
    """Draws shape parameters from a seeded generator and records them."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.values: dict[str, float | int | str] = {}

    def mm(self, name: str, low: float, high: float) -> float:
        """Uniform length in millimetres, recorded in metres as ``name + '_m'``."""
        value = float(self.rng.uniform(low, high))
        self.values[f"{name}_m"] = value * _MM
        return value

    def set_mm(self, name: str, value: float) -> float:
        """Record a derived or clamped length (millimetres in, metres stored)."""
        self.values[f"{name}_m"] = float(value) * _MM
        return float(value)

    def ratio(self, name: str, low: float, high: float) -> float:
        """Uniform unitless number."""
        value = float(self.rng.uniform(low, high))
        self.values[name] = value
        return value

    def integer(self, name: str, low: int, high: int) -> int:
        """Uniform integer in ``[low, high]``."""
        value = int(self.rng.integers(low, high + 1))
        self.values[name] = value
        return value

    def choice(self, name: str, options: tuple[str, ...]) -> str:
        """Uniform choice among ``options``."""
        value = options[int(self.rng.integers(len(options)))]
        self.values[name] = value
        return value


def _cross_section(points: np.ndarray | list) -> mf.CrossSection:
    return mf.CrossSection([np.asarray(points, dtype=np.float64)])


def _rect(x0: float, x1: float, y0: float, y1: float) -> mf.CrossSection:
    return _cross_section([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def _mirror_profile(right: np.ndarray) -> mf.CrossSection:
    """Full symmetric section from a half profile.

    ``right`` is (N, 2) ``(r, z)`` from the bottom axis point ``(0, z0)``
    counter-clockwise to the top axis point ``(0, z1)``. Mirroring lets 2D
    offsets (fillets, wall thickness) treat the axis as interior, not a border.
    """
    right = np.asarray(right, dtype=np.float64)
    left = right[-2:0:-1] * np.array([-1.0, 1.0])
    return _cross_section(np.vstack([right, left]))


def _round(section: mf.CrossSection, convex: float = 0.0, concave: float = 0.0) -> mf.CrossSection:
    """Fillet convex corners with radius ``convex`` and concave ones with ``concave`` (mm)."""
    if convex > 0:
        section = section.offset(-convex, circular_segments=32).offset(convex, circular_segments=32)
    if concave > 0:
        section = section.offset(concave, circular_segments=32).offset(
            -concave, circular_segments=32
        )
    return section


def _revolve(full_section: mf.CrossSection, segments: int) -> mf.Manifold:
    """Revolve the x >= 0 half of a (symmetric) section about the z axis."""
    lo_x, lo_y, hi_x, hi_y = full_section.bounds()
    half = full_section ^ _rect(0.0, hi_x + 1.0, lo_y - 1.0, hi_y + 1.0)
    return mf.Manifold.revolve(half.simplify(1e-3), segments)


def _torus(major: float, minor: float, segments: int) -> mf.Manifold:
    """Torus about the z axis (mm); ``major`` may be 0 (sphere)."""
    if major <= 1e-6:
        return mf.Manifold.sphere(minor, segments)
    ring = mf.CrossSection.circle(minor, max(8, segments // 3)).translate((major, 0.0))
    return mf.Manifold.revolve(ring, segments)


def _rounded_slab(
    size: tuple[float, float, float], corner: float, edge: float, segments: int
) -> mf.Manifold:
    """Box centred at the origin with xy-corner radius ``corner`` and edge radius ``edge``.

    The convex hull of four (or eight) corner tori: a phone/remote-like slab
    whose vertical edges have radius ``corner`` and whose top/bottom rims have
    radius ``edge``. All arguments in millimetres.
    """
    sx, sy, sz = size
    edge = min(edge, sz / 2, sx / 2, sy / 2)
    corner = min(max(corner, edge), sx / 2, sy / 2)
    dz = sz / 2 - edge
    dx, dy = sx / 2 - corner, sy / 2 - corner
    unit = _torus(corner - edge, edge, segments)
    zs = (-dz, dz) if dz > 1e-6 else (0.0,)
    parts = [unit.translate((x, y, z)) for x in (-dx, dx) for y in (-dy, dy) for z in zs]
    return mf.Manifold.batch_hull(parts)


def _rounded_box(size: tuple[float, float, float], radius: float, segments: int) -> mf.Manifold:
    """Box centred at the origin with all edges filleted by ``radius`` (mm)."""
    return _rounded_slab(size, radius, radius, segments)


def _capsule(p0: tuple, p1: tuple, radius: float, segments: int) -> mf.Manifold:
    """Convex hull of two spheres (mm)."""
    ball = mf.Manifold.sphere(radius, segments)
    return mf.Manifold.batch_hull([ball.translate(p0), ball.translate(p1)])


def _cylinder_z(radius: float, z0: float, z1: float, segments: int) -> mf.Manifold:
    return mf.Manifold.cylinder(z1 - z0, radius, radius, segments).translate((0.0, 0.0, z0))


def _smoothstep(t: np.ndarray) -> np.ndarray:
    return t * t * (3.0 - 2.0 * t)


# ------------------------------------------------------------------------- builders
# Each builder draws its parameters once (``_Params``) and returns a function of
# the circular resolution so ``make_object`` can lower the resolution to meet
# the face budget without redrawing the shape.

_Builder = Callable[[int], mf.Manifold]


def _bottle(p: _Params) -> _Builder:
    radius = p.mm("body_radius", 24.0, 42.0)
    fillet = p.mm("base_fillet", 2.0, 8.0)
    shoulder = p.mm("shoulder_height", 15.0, 50.0)
    neck_r = p.set_mm("neck_radius", max(p.ratio("neck_ratio", 0.25, 0.5) * radius, 8.0))
    neck_h = p.mm("neck_height", 8.0, 35.0)
    cap_r = p.set_mm("cap_radius", neck_r + p.mm("cap_overhang", 0.8, 3.0))
    cap_h = p.mm("cap_height", 10.0, 24.0)
    waist = p.ratio("waist_depth_ratio", 0.0, 0.12) * radius
    waist_z = p.ratio("waist_position", 0.35, 0.65)
    total_budget = 240.0 - (shoulder + neck_h + cap_h)
    body_h = p.set_mm("body_height", min(p.mm("body_height", 70.0, 170.0), total_budget))

    arc = np.linspace(-np.pi / 2, 0.0, 6)
    base = np.c_[radius - fillet + fillet * np.cos(arc), fillet + fillet * np.sin(arc)]
    z_body = np.linspace(fillet, body_h, 12)[1:]
    r_body = radius - waist * np.exp(-((((z_body / body_h) - waist_z) / 0.12) ** 2))
    t = np.linspace(0.0, 1.0, 11)[1:]
    z_sh = body_h + shoulder * t
    r_sh = neck_r + (radius - neck_r) * (1.0 - _smoothstep(t))
    z_neck = body_h + shoulder + neck_h
    cap_top = z_neck + cap_h
    cap_round = min(2.0, cap_h / 3)
    right = np.vstack(
        [
            [[0.0, 0.0]],
            base,
            np.c_[r_body, z_body],
            np.c_[r_sh, z_sh],
            [[neck_r, z_neck - cap_h * 0.6], [cap_r, z_neck - cap_h * 0.6]],
            [[cap_r, cap_top - cap_round], [cap_r - cap_round, cap_top], [0.0, cap_top]],
        ]
    )
    section = _round(_mirror_profile(right), convex=0.8, concave=0.6)
    return lambda seg: _revolve(section, seg)


def _bowl(p: _Params) -> _Builder:
    radius = p.mm("rim_radius", 50.0, 105.0)
    depth = p.set_mm("depth", p.ratio("depth_ratio", 0.4, 0.85) * radius)
    power = p.ratio("profile_exponent", 2.0, 3.2)
    wall = p.mm("wall_thickness", 3.2, 6.0)
    foot_h = p.mm("foot_height", 3.0, 9.0)
    foot_r = p.set_mm("foot_radius", p.ratio("foot_ratio", 0.3, 0.5) * radius)
    foot_w = p.mm("foot_width", 3.0, 7.0)

    theta = np.linspace(np.pi / 2, 0.0, 18)
    r = radius * np.cos(theta) ** (2.0 / power)
    z = foot_h + depth - depth * np.sin(theta) ** (2.0 / power)
    top = foot_h + depth + 2 * wall
    outer_ext = _mirror_profile(np.vstack([np.c_[r, z], [[radius, top], [0.0, top]]]))
    outer = outer_ext ^ _rect(-radius - 1, radius + 1, -1.0, foot_h + depth)
    cavity = outer_ext.offset(-wall, circular_segments=24)
    foot = _rect(foot_r - foot_w, foot_r, 0.0, foot_h + depth)
    foot = foot + foot.mirror((1.0, 0.0))
    rim = mf.CrossSection.circle(wall / 2, 12).translate((radius - wall / 2, foot_h + depth))
    section = (outer + foot - cavity) + rim + rim.mirror((1.0, 0.0))
    section = _round(section, convex=0.0, concave=1.0)
    return lambda seg: _revolve(section, seg)


def _can(p: _Params) -> _Builder:
    radius = p.mm("radius", 26.0, 42.0)
    height = p.set_mm("height", min(p.ratio("aspect", 1.0, 2.8) * radius * 2, 200.0))
    neck_in = p.mm("neck_in", 1.5, 4.5)
    neck_h = p.mm("neck_height", 5.0, 10.0)
    recess = p.mm("top_recess", 2.5, 6.0)
    dome = p.mm("bottom_dome", 3.0, 8.0)
    taper_h = p.mm("bottom_taper_height", 4.0, 10.0)
    foot_r = p.set_mm("foot_radius", p.ratio("foot_ratio", 0.78, 0.88) * radius)
    lip_r = radius - neck_in
    right = np.array(
        [
            [0.0, dome],
            [foot_r - 3.0, 1.0],
            [foot_r - 1.0, 0.0],
            [foot_r + 1.0, 0.0],
            [radius, taper_h],
            [radius, height - neck_h],
            [lip_r, height - 1.5],
            [lip_r + 0.3, height],
            [lip_r - 1.8, height],
            [lip_r - 2.3, height - recess],
            [0.0, height - recess],
        ]
    )
    section = _round(_mirror_profile(right), convex=0.6, concave=0.6)
    return lambda seg: _revolve(section, seg)


def _mug(p: _Params) -> _Builder:
    r_bottom = p.mm("bottom_radius", 30.0, 45.0)
    r_top = p.set_mm("top_radius", r_bottom * p.ratio("taper", 0.92, 1.18))
    height = p.mm("height", 75.0, 115.0)
    wall = p.mm("wall_thickness", 3.0, 5.5)
    bottom_t = p.mm("bottom_thickness", 4.0, 9.0)
    fillet = p.mm("base_fillet", 1.5, 6.0)
    tube = p.mm("handle_tube_radius", 4.0, 6.5)
    z_scale = p.ratio("handle_z_scale", 1.0, 1.5)
    # Fit the handle between bottom and rim with margins.
    max_major = ((height - bottom_t - 14.0) / 2) / z_scale - tube
    major = p.set_mm("handle_major_radius", min(p.mm("handle_major_radius", 17.0, 28.0), max_major))
    z_mid = (bottom_t + height) / 2 + p.ratio("handle_offset", -0.08, 0.08) * height
    z_reach = z_scale * (major + tube) + 5.0
    z_mid = p.set_mm("handle_centre_z", float(np.clip(z_mid, bottom_t + z_reach, height - z_reach)))

    slope = (r_top - r_bottom) / height
    above = height + 3 * wall
    outer_ext = _mirror_profile(
        [[0.0, 0.0], [r_bottom, 0.0], [r_bottom + slope * above, above], [0.0, above]]
    )
    outer = _round(outer_ext, convex=fillet) ^ _rect(-2 * r_top, 2 * r_top, -1.0, height)
    cavity = outer_ext.offset(-wall, circular_segments=24) ^ _rect(
        -2 * r_top, 2 * r_top, bottom_t, above + 10.0
    )
    cavity = _round(cavity, convex=min(4.0, wall))
    r_mid_rim = r_bottom + slope * height - wall / 2
    rim = mf.CrossSection.circle(wall / 2, 12).translate((r_mid_rim, height))
    section = outer - cavity + rim + rim.mirror((1.0, 0.0))
    wall_mid_x = r_bottom + slope * z_mid - wall / 2

    def build(seg: int) -> mf.Manifold:
        cup = _revolve(section, seg)
        ring = _torus(major, tube, seg)
        ring = ring.rotate((90.0, 0.0, 0.0)).scale((1.0, 1.0, z_scale))
        ring = ring.translate((wall_mid_x, 0.0, z_mid))
        inside = _revolve(cavity, seg)
        return cup + (ring - inside)

    return build


def _jar(p: _Params) -> _Builder:
    radius = p.mm("body_radius", 30.0, 60.0)
    height = p.mm("body_height", 45.0, 120.0)
    base_fillet = p.mm("base_fillet", 3.0, 10.0)
    neck_r = p.set_mm("neck_radius", radius * p.ratio("neck_ratio", 0.72, 0.95))
    shoulder = p.mm("shoulder_height", 4.0, 18.0)
    neck_h = p.mm("neck_height", 4.0, 10.0)
    lid_r = p.set_mm("lid_radius", neck_r + p.mm("lid_overhang", 1.5, 4.0))
    lid_h = p.mm("lid_height", 9.0, 24.0)
    lid_round = p.mm("lid_edge_radius", 1.0, 3.0)
    z_sh = height + shoulder
    z_lid = z_sh + neck_h
    right = np.array(
        [
            [0.0, 0.0],
            [radius, 0.0],
            [radius, height],
            [neck_r, z_sh],
            [neck_r, z_lid],
            [lid_r, z_lid],
            [lid_r, z_lid + lid_h],
            [0.0, z_lid + lid_h],
        ]
    )
    body = _round(_mirror_profile(right[:5].tolist() + [[0.0, z_lid]]), convex=base_fillet)
    lid = _round(_mirror_profile([[0.0, z_lid - 1.0], *right[4:].tolist()]), convex=lid_round)
    section = _round(body + lid, concave=0.8)
    return lambda seg: _revolve(section, seg)


def _knife(p: _Params) -> _Builder:
    blade_l = p.mm("blade_length", 75.0, 140.0)
    blade_h = p.mm("blade_height", 14.0, 40.0)
    thick = p.mm("blade_thickness", 2.0, 3.2)
    tip_h = p.ratio("tip_height_ratio", 0.35, 0.9) * blade_h
    belly = p.ratio("belly_start", 0.3, 0.7)
    belly_pow = p.ratio("belly_power", 1.5, 3.0)
    drop = p.ratio("spine_drop_start", 0.6, 0.95)
    handle_l = p.set_mm("handle_length", min(p.mm("handle_length", 80.0, 120.0), 240.0 - blade_l))
    handle_h = p.mm("handle_height", 14.0, 24.0)
    handle_t = p.mm("handle_thickness", 10.0, 18.0)
    handle_r = p.mm("handle_edge_radius", 2.5, 0.45 * min(handle_h, handle_t))
    handle_dy = p.ratio("handle_offset_ratio", -0.25, 0.25) * (blade_h - handle_h)

    x = np.linspace(0.0, blade_l, 24)
    x_belly = belly * blade_l
    edge = np.where(
        x < x_belly, 0.0, tip_h * (np.clip(x - x_belly, 0, None) / (blade_l - x_belly)) ** belly_pow
    )
    x_drop = drop * blade_l
    spine = np.where(
        x < x_drop,
        blade_h,
        blade_h
        - (blade_h - tip_h) * _smoothstep(np.clip(x - x_drop, 0, None) / (blade_l - x_drop)),
    )
    outline = np.vstack(
        [[[-12.0, 0.0]], np.c_[x, edge], np.c_[x[::-1], spine[::-1]][1:], [[-12.0, blade_h]]]
    )
    blade_2d = _round(_cross_section(outline), convex=0.8)
    handle_centre = (-handle_l / 2 + 2.0, blade_h / 2 + handle_dy, 0.0)

    def build(seg: int) -> mf.Manifold:
        blade = mf.Manifold.extrude(blade_2d, thick).translate((0.0, 0.0, -thick / 2))
        handle = _rounded_box((handle_l, handle_h, handle_t), handle_r, seg).translate(
            handle_centre
        )
        return blade + handle

    return build


def _phone(p: _Params) -> _Builder:
    length = p.mm("length", 115.0, 170.0)
    width = p.set_mm("width", length * p.ratio("width_ratio", 0.43, 0.52))
    thick = p.mm("thickness", 7.0, 11.0)
    corner = p.mm("corner_radius", 5.0, 12.0)
    edge = p.mm("edge_radius", 1.5, thick / 2 - 0.3)
    bump_w = p.set_mm("bump_size", width * p.ratio("bump_ratio", 0.25, 0.55))
    bump_h = p.mm("bump_height", 0.8, 2.2)
    n_lens = p.integer("n_lenses", 1, 3)
    lens_r = p.set_mm("lens_radius", min(p.mm("lens_radius", 3.0, 7.0), bump_w / 6))
    n_buttons = p.integer("n_side_buttons", 1, 3)
    margin = 4.0
    bump_c = (length / 2 - margin - bump_w / 2, width / 2 - margin - bump_w / 2)

    def build(seg: int) -> mf.Manifold:
        body = _rounded_slab((length, width, thick), corner, edge, seg)
        z_bump = -thick / 2 - bump_h / 2 + 0.6
        bump = _rounded_slab((bump_w, bump_w, bump_h + 1.2), min(6.0, bump_w / 3), 0.8, seg)
        parts = [body, bump.translate((*bump_c, z_bump))]
        z_back = -thick / 2 - bump_h
        for i in range(n_lens):
            angle = 2 * np.pi * i / max(n_lens, 1) + np.pi / 4
            off = 0.0 if n_lens == 1 else bump_w / 5
            cx, cy = bump_c[0] + off * np.cos(angle), bump_c[1] + off * np.sin(angle)
            lens = _cylinder_z(lens_r, z_back - 0.8, z_back + 0.5, max(16, seg // 2))
            parts.append(lens.translate((cx, cy, 0.0)))
        for i in range(n_buttons):
            # on the straight part of the +y side, clear of the rounded corners
            x0 = -length / 2 + corner + 4.0 + 16.0 * i
            side = (x0, width / 2 - 0.5, 0.0), (x0 + 12.0, width / 2 - 0.5, 0.0)
            parts.append(_capsule(*side, 1.1, 12))
        return mf.Manifold.batch_boolean(parts, mf.OpType.Add)

    return build


def _camera(p: _Params) -> _Builder:
    width = p.mm("body_width", 95.0, 140.0)
    height = p.mm("body_height", 58.0, 92.0)
    depth = p.mm("body_depth", 30.0, 55.0)
    corner = p.mm("corner_radius", 4.0, 11.0)
    lens_r = p.set_mm("lens_radius", min(p.mm("lens_radius", 18.0, 34.0), 0.45 * height))
    lens_l = p.mm("lens_length", 15.0, 65.0)
    lens_x = p.ratio("lens_offset_ratio", -0.15, 0.05) * width
    grip_r = p.mm("grip_radius", 7.0, 13.0)
    grip_depth = p.mm("grip_protrusion", 3.0, grip_r - 1.0)
    grip_x = width / 2 - grip_r - 4.0
    # keep the lens clear of the grip: touching would close a loop (genus 1)
    lens_r = p.set_mm("lens_radius", min(lens_r, (grip_x - grip_r - 3.0 + width / 2) / 2.16))
    lens_x = p.set_mm(
        "lens_offset",
        float(np.clip(lens_x, -width / 2 + 1.08 * lens_r, grip_x - grip_r - 1.08 * lens_r - 3.0)),
    )
    hump = p.ratio("viewfinder_hump", 0.0, 1.0) > 0.35
    p.values["has_viewfinder_hump"] = int(hump)
    button_r = p.mm("shutter_radius", 3.5, 6.0)
    dial_r = p.mm("dial_radius", 7.0, 11.0)

    def build(seg: int) -> mf.Manifold:
        body = _rounded_box((width, depth, height), corner, seg)
        # lens points toward -y (front), stepped barrel
        barrel = mf.Manifold.cylinder(lens_l, lens_r, lens_r, seg)
        ring = mf.Manifold.cylinder(lens_l * 0.35, lens_r * 1.08, lens_r * 1.08, seg)
        lens = (barrel + ring.translate((0.0, 0.0, lens_l * 0.55))).rotate((90.0, 0.0, 0.0))
        parts = [body, lens.translate((lens_x, -depth / 2 + 2.0, 0.0))]
        grip_y = -depth / 2 + grip_r - grip_depth  # overlaps the body by >= 1 mm
        z_lo, z_hi = -height / 2 + grip_r + 4.0, height / 2 - grip_r - 6.0
        parts.append(_capsule((grip_x, grip_y, z_lo), (grip_x, grip_y, z_hi), grip_r, seg))
        parts.append(
            _cylinder_z(button_r, height / 2 - 2, height / 2 + 4.0, max(16, seg // 2)).translate(
                (grip_x, 0.0, 0.0)
            )
        )
        parts.append(
            _cylinder_z(dial_r, height / 2 - 2, height / 2 + 6.0, seg).translate(
                (-width / 2 + dial_r + 8, 0.0, 0.0)
            )
        )
        if hump:
            top = _rounded_box((min(34.0, width / 3), depth * 0.7, 24.0), 3.0, seg)
            parts.append(top.translate((lens_x, 0.0, height / 2 + 4.0)))
        return mf.Manifold.batch_boolean(parts, mf.OpType.Add)

    return build


def _remote(p: _Params) -> _Builder:
    length = p.mm("length", 140.0, 215.0)
    width = p.mm("width", 38.0, 58.0)
    thick = p.mm("thickness", 14.0, 25.0)
    corner = p.mm("corner_radius", 6.0, width / 2 - 1.0)
    edge = p.mm("edge_radius", 3.0, thick / 2 - 1.0)
    rows = p.integer("button_rows", 3, 6)
    cols = p.integer("button_cols", 2, 4)
    button_r = p.mm("button_radius", 2.5, 4.5)
    button_h = p.mm("button_height", 1.0, 2.5)
    big = p.mm("dpad_radius", 8.0, 13.0)
    big = min(big, (width / 2 - edge) - 4.0)
    p.set_mm("dpad_radius", big)
    usable_y = width / 2 - max(edge, 4.0) - button_r - 2.0
    ys = np.linspace(-usable_y, usable_y, cols) if cols > 1 else np.zeros(1)
    x_top = length / 2 - corner - 6.0
    x_first = x_top - 2 * big - 12.0
    pitch = 2 * button_r + 6.0
    # only on the straight part of the top face
    rows = max(1, min(rows, int((x_first - (-length / 2 + corner + button_r + 2.0)) // pitch) + 1))
    p.values["button_rows"] = rows
    xs = x_first - pitch * np.arange(rows)

    def build(seg: int) -> mf.Manifold:
        parts = [_rounded_slab((length, width, thick), corner, edge, seg)]
        z0, z1 = thick / 2 - 1.0, thick / 2 + button_h
        button = _cylinder_z(button_r, z0, z1, 12)
        parts += [button.translate((float(x), float(y), 0.0)) for x in xs for y in ys]
        parts.append(_cylinder_z(big, z0, z1, max(20, seg // 2)).translate((x_top - big, 0.0, 0.0)))
        return mf.Manifold.batch_boolean(parts, mf.OpType.Add)

    return build


def _box(p: _Params) -> _Builder:
    dims = sorted(
        [p.mm("size_a", 30.0, 200.0), p.mm("size_b", 25.0, 150.0), p.mm("size_c", 15.0, 120.0)],
        reverse=True,
    )
    order = p.choice("orientation", ("flat", "upright"))
    size = (dims[0], dims[1], dims[2]) if order == "flat" else (dims[1], dims[2], dims[0])
    radius = p.mm("fillet_radius", 1.5, min(dims) / 4)
    lid = p.ratio("lid", 0.0, 1.0) > 0.5
    p.values["has_lid"] = int(lid)
    lid_h = p.set_mm("lid_height", size[2] * p.ratio("lid_height_ratio", 0.15, 0.35))
    overhang = p.mm("lid_overhang", 0.8, 2.5)

    def build(seg: int) -> mf.Manifold:
        seg_box = max(16, seg // 2)
        body = _rounded_box(size, radius, seg_box)
        if not lid:
            return body
        lid_size = (size[0] + 2 * overhang, size[1] + 2 * overhang, lid_h)
        cap = _rounded_box(lid_size, min(radius + overhang, lid_h / 2), seg_box)
        return body + cap.translate((0.0, 0.0, size[2] / 2 - lid_h / 2 + 0.01))

    return build


_BUILDERS: dict[str, Callable[[_Params], _Builder]] = {
    "bottle": _bottle,
    "bowl": _bowl,
    "can": _can,
    "mug": _mug,
    "jar": _jar,
    "knife": _knife,
    "phone": _phone,
    "camera": _camera,
    "remote": _remote,
    "box": _box,
}


# ----------------------------------------------------------------------- public API


def _manifold_arrays(solid: mf.Manifold) -> tuple[np.ndarray, np.ndarray]:
    mesh = solid.to_mesh()
    vertices = np.asarray(mesh.vert_properties[:, :3], dtype=np.float64) * _MM
    faces = np.asarray(mesh.tri_verts, dtype=np.int32)
    return vertices, faces


def manifold_to_object(
    solid_mm: mf.Manifold, category: str, params: dict, object_id: str, genus: int | None = None
) -> ObjectMesh:
    """Convert a millimetre ``manifold3d`` solid into a verified, centred ``ObjectMesh``.

    The caller controls the resolution; a too-coarse mesh is refined (edge
    subdivision, shape unchanged) up to ``MIN_FACES``. Records the centring
    translation as ``params["centroid_shift_m"]``: a build-frame point ``p``
    (metres) is at ``p - shift`` in the object frame.

    Raises
    ------
    RuntimeError
        If the result violates the object invariants (see ``mesh_problems``).
    """
    parts = solid_mm.decompose()
    if len(parts) > 1:
        # Hulls and unions can leave zero-volume slivers; drop only those.
        volumes = [part.volume() for part in parts]
        largest = int(np.argmax(volumes))
        if sum(volumes) - volumes[largest] < 1e-5 * volumes[largest]:
            solid_mm = parts[largest]
    while solid_mm.num_tri() < MIN_FACES:
        solid_mm = solid_mm.refine(2)
    vertices, faces = _manifold_arrays(solid_mm)
    centred = centre_on_surface_centroid(vertices, faces)
    # where the build frame's origin went: build-frame point p is at p - shift
    params = {**params, "centroid_shift_m": [float(x) for x in (vertices - centred)[0]]}
    vertices = centred.astype(np.float32)
    problems = mesh_problems(vertices, faces, min_faces=MIN_FACES, genus=genus)
    if problems:
        raise RuntimeError(f"{object_id}: invalid object: {'; '.join(problems)}")
    return ObjectMesh(vertices, faces, category, params, object_id)


def _seeded_rng(category: str, seed: int) -> np.random.Generator:
    # crc32 of the name (not the category index) keeps shapes stable if
    # categories are added or reordered.
    return np.random.default_rng([zlib.crc32(category.encode()), int(seed)])


def make_object(category: str, seed: int) -> ObjectMesh:
    """Build one procedural object.

    Parameters
    ----------
    category : str
        One of ``CATEGORIES``.
    seed : int
        Non-negative seed; the same ``(category, seed)`` gives bit-identical
        arrays.

    Returns
    -------
    ObjectMesh
        Watertight, single-component mesh in metres, +z up, centred on its
        area-weighted surface centroid; ``object_id = f"{category}-{seed}"``.
    """
    if category not in _BUILDERS:
        raise ValueError(f"unknown category {category!r}; expected one of {CATEGORIES}")
    if seed < 0:
        raise ValueError(f"seed must be non-negative, got {seed}")
    sampler = _Params(_seeded_rng(category, seed))
    build = _BUILDERS[category](sampler)
    object_id = f"{category}-{seed}"
    failures = []
    for segments in _SEGMENT_TRIES:
        solid = build(segments)
        if solid.num_tri() > MAX_FACES:
            if segments != _SEGMENT_TRIES[-1]:
                continue
            solid = solid.simplify(0.05)  # 0.05 mm: invisible at object scale
        params = {**sampler.values, "circular_segments": segments}
        try:
            return manifold_to_object(
                solid, category, params, object_id, genus=EXPECTED_GENUS[category]
            )
        except RuntimeError as error:
            # Rare Boolean slivers depend on the tessellation: retry coarser.
            failures.append(f"{segments} segments: {error}")
    raise RuntimeError(f"{object_id}: no valid tessellation ({'; '.join(failures)})")


def object_seeds(counts: int | Mapping[str, int], seed: int = 0) -> list[tuple[str, int]]:
    """The ``(category, object_seed)`` pairs that ``make_objects`` builds, in order.

    Object seeds are 32-bit values derived from ``(seed, category, index)``
    with ``numpy.random.SeedSequence``, so datasets with different ``seed``
    do not share objects, and each object can be rebuilt alone with
    ``make_object(category, object_seed)``.
    """
    if isinstance(counts, int):
        counts = {c: counts for c in CATEGORIES}
    unknown = set(counts) - set(CATEGORIES)
    if unknown:
        raise ValueError(f"unknown categories {sorted(unknown)}")
    pairs = []
    for category in CATEGORIES:
        for index in range(int(counts.get(category, 0))):
            state = np.random.SeedSequence([int(seed), zlib.crc32(category.encode()), index])
            pairs.append((category, int(state.generate_state(1)[0])))
    return pairs


def make_objects(counts: int | Mapping[str, int], seed: int = 0) -> list[ObjectMesh]:
    """Build a set of procedural objects.

    Parameters
    ----------
    counts : int or mapping of str to int
        Objects per category (an int applies to every category), or
        ``{category: count}``.
    seed : int
        Dataset seed.

    Returns
    -------
    list of ObjectMesh
        Ordered by ``CATEGORIES`` then index; see ``object_seeds``.
    """
    return [make_object(category, s) for category, s in object_seeds(counts, seed)]
