"""Import user mesh files (OBJ, PLY, STL, OFF, GLB/glTF, URDF) as dataset objects.

``import_mesh`` turns one file into an ``ObjectMesh`` that satisfies the same
invariants as the procedural objects (one watertight, winding-consistent
component with positive volume, metres, +z as stored in the file, centred on
its area-weighted surface centroid, at most ``MAX_FACES`` faces), or raises
``MeshImportError`` with a message that names the file and the reason.
``import_folder`` applies it to every mesh file under a folder and never
raises for a bad file: it lists it in ``ImportResult.rejected``.

Repair, cheapest first:

1. merge vertices closer than ``1e-6 x`` the largest extent, drop degenerate
   and duplicate faces and unreferenced vertices;
2. make the winding consistent and outward, fill small holes (trimesh);
3. if the mesh is still not one closed component (open, self-overlapping
   parts, several shells), **remesh**: signed distance on a grid with the sign
   from the fast generalised winding number (libigl, robust to holes and
   overlaps), marching cubes at level 0, keep the largest component;
4. decimate to the face budget (quadric edge collapse, verified; falls back to
   ``manifold3d``'s tolerance-bounded simplification, which keeps it manifold).

URDF files are parsed with ``xml.etree.ElementTree`` (the bundled expat
refuses entity-expansion bombs); each link's ``<visual>`` geometry (else its
``<collision>`` geometry) is placed with the link's fixed-joint transform and
the element's ``<origin xyz rpy>``; ``<mesh filename scale>`` paths are
resolved relative to the URDF (``package://name/`` and ``file://`` prefixes
are stripped); ``<box>``, ``<cylinder>`` and ``<sphere>`` primitives are
supported.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import manifold3d as mf
import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from training.data.objects import (
    MAX_EXTENT_M,
    MAX_FACES,
    MIN_EXTENT_M,
    MIN_FACES,
    ObjectMesh,
    centre_on_surface_centroid,
    mesh_problems,
)

__all__ = [
    "MESH_SUFFIXES",
    "UNITS",
    "ImportResult",
    "MeshImportError",
    "import_folder",
    "import_mesh",
    "load_urdf",
]

UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
"""Metres per file unit."""

MESH_SUFFIXES: tuple[str, ...] = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
"""Mesh file suffixes (lower case) handled by trimesh; ``.urdf`` is handled here."""

MAX_FILE_BYTES = 512 * 2**20
MAX_INPUT_FACES = 2_000_000
REMESH_RESOLUTION = 72  # grid cells along the largest extent


class MeshImportError(ValueError):
    """A file could not be turned into a valid object.

    Attributes
    ----------
    path : str
        The offending file.
    reason : str
        Human-readable reason (the message is ``f"{path}: {reason}"``).
    """

    def __init__(self, path: str | Path, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


@dataclass
class ImportResult:
    """Outcome of ``import_folder``.

    Attributes
    ----------
    accepted : list of ObjectMesh
        Imported objects, in sorted path order.
    rejected : list of (str, str)
        ``(path, reason)`` for each mesh file that was not imported.
    """

    accepted: list[ObjectMesh] = field(default_factory=list)
    rejected: list[tuple[str, str]] = field(default_factory=list)


# ---------------------------------------------------------------------- loading


def _load_mesh_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Triangles of one mesh file in file units; a scene is flattened with its transforms."""
    if not path.is_file():
        raise MeshImportError(path, "file not found")
    size = path.stat().st_size
    if size == 0:
        raise MeshImportError(path, "empty file (0 bytes)")
    if size > MAX_FILE_BYTES:
        raise MeshImportError(path, f"file too large ({size / 2**20:.0f} MiB)")
    file_type = path.suffix.lower().lstrip(".")
    try:
        geometry = trimesh.load(str(path), file_type=file_type, process=False)
        if isinstance(geometry, trimesh.Scene):
            geometry = geometry.to_mesh()
    except Exception as error:  # trimesh raises many types on malformed files
        raise MeshImportError(
            path, f"cannot parse as {file_type.upper()} ({type(error).__name__}: {error})"
        ) from error
    if not isinstance(geometry, trimesh.Trimesh):
        raise MeshImportError(path, f"not a triangle mesh (loaded {type(geometry).__name__})")
    vertices = np.asarray(geometry.vertices, dtype=np.float64)
    faces = np.asarray(geometry.faces, dtype=np.int64)
    if len(faces) == 0:
        raise MeshImportError(path, "contains no triangles (empty or not a mesh file)")
    return vertices, faces


def _origin_matrix(element: ET.Element | None) -> np.ndarray:
    """4x4 transform of a URDF ``<origin xyz rpy>`` (fixed-axis roll-pitch-yaw)."""
    transform = np.eye(4)
    if element is None:
        return transform
    xyz = [float(x) for x in element.get("xyz", "0 0 0").split()]
    rpy = [float(x) for x in element.get("rpy", "0 0 0").split()]
    transform[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
    transform[:3, 3] = xyz
    return transform


def _resolve_urdf_path(urdf: Path, filename: str) -> Path:
    base = urdf.parent
    if filename.startswith("file://"):
        candidate = Path(filename[len("file://") :])
        return candidate if candidate.is_absolute() else base / candidate
    if filename.startswith("package://"):
        rest = filename[len("package://") :]
        package, _, inner = rest.partition("/")
        for candidate in (base / inner, base / rest, base.parent / rest):
            if candidate.is_file():
                return candidate
        return base / inner
    candidate = Path(filename)
    return candidate if candidate.is_absolute() else base / candidate


def _urdf_geometry_elements(urdf: Path) -> list[tuple[np.ndarray, ET.Element]]:
    """``(link_to_root @ origin, <geometry> child)`` for each shape of a URDF."""
    try:
        root = ET.parse(urdf).getroot()
    except ET.ParseError as error:
        raise MeshImportError(urdf, f"malformed URDF XML ({error})") from error
    if root.tag != "robot":
        raise MeshImportError(urdf, f"URDF root element is <{root.tag}>, expected <robot>")
    links = {link.get("name"): link for link in root.findall("link")}
    if not links:
        raise MeshImportError(urdf, "URDF has no <link>")
    parent_of: dict[str, tuple[str, np.ndarray]] = {}
    for joint in root.findall("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None:
            continue
        parent_of[child.get("link", "")] = (
            parent.get("link", ""),
            _origin_matrix(joint.find("origin")),
        )

    def link_pose(name: str, depth: int = 0) -> np.ndarray:
        if name not in parent_of or depth > len(links):
            return np.eye(4)
        parent, joint_origin = parent_of[name]
        return link_pose(parent, depth + 1) @ joint_origin

    shapes = []
    for name, link in links.items():
        elements = link.findall("visual") or link.findall("collision")
        pose = link_pose(name)
        for element in elements:
            geometry = element.find("geometry")
            if geometry is None or len(geometry) == 0:
                continue
            shapes.append((pose @ _origin_matrix(element.find("origin")), geometry[0]))
    if not shapes:
        raise MeshImportError(urdf, "URDF has no <visual> or <collision> geometry")
    return shapes


def urdf_mesh_references(urdf: str | Path) -> list[Path]:
    """Mesh files a URDF references (resolved paths); empty if it cannot be parsed."""
    urdf = Path(urdf)
    try:
        shapes = _urdf_geometry_elements(urdf)
    except MeshImportError:
        return []
    return [
        _resolve_urdf_path(urdf, shape.get("filename", ""))
        for _, shape in shapes
        if shape.tag == "mesh"
    ]


def load_urdf(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Concatenated triangles of a URDF's geometry, in the URDF's frame and units.

    Parameters
    ----------
    path : str or Path
        ``.urdf`` file.

    Returns
    -------
    vertices : (V, 3) float64
    faces : (F, 3) int64

    Raises
    ------
    MeshImportError
        Malformed XML, missing or unreadable mesh files, unsupported geometry.
    """
    path = Path(path)
    all_vertices, all_faces, offset = [], [], 0
    for transform, shape in _urdf_geometry_elements(path):
        if shape.tag == "mesh":
            filename = shape.get("filename")
            if not filename:
                raise MeshImportError(path, "<mesh> without a filename")
            mesh_path = _resolve_urdf_path(path, filename)
            if not mesh_path.is_file():
                raise MeshImportError(path, f"referenced mesh {filename!r} not found")
            try:
                vertices, faces = _load_mesh_file(mesh_path)
            except MeshImportError as error:
                raise MeshImportError(path, f"referenced mesh: {error}") from error
            scale = [float(s) for s in shape.get("scale", "1 1 1").split()]
            vertices = vertices * np.broadcast_to(np.asarray(scale), 3)
        elif shape.tag == "box":
            size = [float(s) for s in shape.get("size", "0 0 0").split()]
            box = trimesh.creation.box(extents=size)
            vertices, faces = box.vertices, box.faces
        elif shape.tag == "cylinder":
            cylinder = trimesh.creation.cylinder(
                radius=float(shape.get("radius", 0)),
                height=float(shape.get("length", 0)),
                sections=48,
            )
            vertices, faces = cylinder.vertices, cylinder.faces
        elif shape.tag == "sphere":
            sphere = trimesh.creation.icosphere(
                subdivisions=3, radius=float(shape.get("radius", 0))
            )
            vertices, faces = sphere.vertices, sphere.faces
        else:
            raise MeshImportError(path, f"unsupported URDF geometry <{shape.tag}>")
        vertices = vertices @ transform[:3, :3].T + transform[:3, 3]
        all_vertices.append(vertices)
        all_faces.append(np.asarray(faces, dtype=np.int64) + offset)
        offset += len(vertices)
    return np.vstack(all_vertices), np.vstack(all_faces)


# ----------------------------------------------------------------------- repair


def _clean(
    vertices: np.ndarray, faces: np.ndarray, merge_distance: float, repairs: list[str]
) -> trimesh.Trimesh:
    """Merge close vertices, drop bad faces, orient outward, fill small holes."""
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    digits = max(0, int(math.ceil(-math.log10(merge_distance))))
    mesh.merge_vertices(digits_vertex=digits)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) < len(faces):
        repairs.append(f"removed {len(faces) - len(mesh.faces)} degenerate/duplicate faces")
    if len(mesh.faces) == 0:
        return mesh
    trimesh.repair.fix_winding(mesh)
    if not mesh.is_watertight:
        n_faces = len(mesh.faces)
        mesh = _fill_small_holes(mesh, max_loop=max(8, len(mesh.vertices) // 20))
        trimesh.repair.fix_winding(mesh)
        if len(mesh.faces) > n_faces:
            repairs.append(f"filled holes with {len(mesh.faces) - n_faces} faces")
    if mesh.is_watertight and mesh.is_winding_consistent and mesh.volume < 0:
        mesh.invert()
        repairs.append("flipped inward normals")
    return mesh


def _fill_small_holes(mesh: trimesh.Trimesh, max_loop: int) -> trimesh.Trimesh:
    """Close each boundary loop of at most ``max_loop`` edges with a fan around its centroid.

    Assumes consistent winding: a boundary edge ``a -> b`` of a face gets the
    new triangle ``(b, a, centre)``, so the patch inherits the orientation.
    Leaves the mesh unchanged where the boundary is not a set of simple loops.
    """
    faces = np.asarray(mesh.faces)
    edges = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    key = np.sort(edges, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = edges[counts[inverse.reshape(-1)] == 1]
    if len(boundary) == 0:
        return mesh
    successor: dict[int, int] = {}
    for a, b in boundary.tolist():
        if a in successor:  # a vertex on two boundary edges: not simple loops
            return mesh
        successor[a] = b
    vertices = [np.asarray(mesh.vertices)]
    new_faces = [faces]
    n_vertices = len(mesh.vertices)
    while successor:
        start = next(iter(successor))
        loop = [start]
        current = successor.pop(start)
        while current != start:
            if current not in successor:  # open chain: not a loop
                return mesh
            loop.append(current)
            current = successor.pop(current)
        if len(loop) > max_loop or len(loop) < 3:
            continue
        centre = mesh.vertices[loop].mean(axis=0)
        vertices.append(centre[None])
        ring = np.asarray(loop)
        fan = np.c_[np.roll(ring, -1), ring, np.full(len(ring), n_vertices)]
        new_faces.append(fan)
        n_vertices += 1
    return trimesh.Trimesh(np.vstack(vertices), np.vstack(new_faces), process=False)


def _is_closed_single(mesh: trimesh.Trimesh) -> bool:
    return (
        len(mesh.faces) > 0
        and mesh.is_watertight
        and mesh.is_winding_consistent
        and mesh.body_count == 1
        and mesh.volume > 0
    )


def remesh_winding_number(
    vertices: np.ndarray, faces: np.ndarray, resolution: int = REMESH_RESOLUTION
) -> tuple[np.ndarray, np.ndarray]:
    """Closed remesh of a triangle soup via winding-number signed distance.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    faces : (F, 3) int
    resolution : int
        Grid cells along the largest extent (cell size = extent / resolution).

    Returns
    -------
    vertices : (V', 3) float64
    faces : (F', 3) int64
        Largest connected component of the zero level set, outward normals;
        empty arrays if the soup encloses no volume.
    """
    import igl
    from scipy.ndimage import binary_dilation, binary_erosion
    from skimage.measure import marching_cubes

    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    cell = float((hi - lo).max()) / resolution
    lo, hi = lo - 2.5 * cell, hi + 2.5 * cell
    shape = tuple(int(n) for n in np.maximum(np.ceil((hi - lo) / cell).astype(int) + 1, 3))
    axes = [lo[i] + cell * np.arange(shape[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    # Inside/outside from the generalised winding number everywhere (cheap),
    # exact distances only in the narrow band where marching cubes looks.
    inside = (igl.fast_winding_number(vertices, faces, grid) > 0.5).reshape(shape)
    if not inside.any():
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    band = binary_dilation(inside) & ~binary_erosion(inside, border_value=0)
    sdf = np.where(inside, -2.0 * cell, 2.0 * cell)
    distance, *_ = igl.signed_distance(
        grid[band.reshape(-1)], vertices, faces, sign_type=igl.SIGNED_DISTANCE_TYPE_UNSIGNED
    )
    sdf[band] = np.where(inside[band], -1.0, 1.0) * np.maximum(np.abs(distance), 1e-6 * cell)
    verts, tris, _, _ = marching_cubes(sdf, level=0.0, spacing=(cell, cell, cell))
    mesh = trimesh.Trimesh(vertices=verts + lo, faces=tris, process=True)
    parts = mesh.split(only_watertight=False)
    if len(parts) > 1:
        mesh = max(parts, key=lambda part: abs(part.volume) if part.is_watertight else 0.0)
    if mesh.is_watertight and mesh.volume < 0:
        mesh.invert()
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def _to_manifold(vertices: np.ndarray, faces: np.ndarray) -> mf.Manifold | None:
    solid = mf.Manifold(
        mf.Mesh(
            vert_properties=np.ascontiguousarray(vertices, dtype=np.float32),
            tri_verts=np.ascontiguousarray(faces, dtype=np.uint32),
        )
    )
    return None if solid.status() != mf.Error.NoError or solid.is_empty() else solid


def _manifold_arrays(solid: mf.Manifold) -> tuple[np.ndarray, np.ndarray]:
    mesh = solid.to_mesh()
    return np.asarray(mesh.vert_properties[:, :3], np.float64), np.asarray(mesh.tri_verts, np.int64)


def decimate(
    vertices: np.ndarray, faces: np.ndarray, max_faces: int = MAX_FACES
) -> tuple[np.ndarray, np.ndarray] | None:
    """Reduce a closed mesh to at most ``max_faces`` faces, keeping it closed.

    Tries quadric decimation (``fast_simplification``) and checks the result;
    otherwise bisects a ``manifold3d`` simplification tolerance (always
    manifold). Returns ``None`` if neither meets the budget.
    """
    if len(faces) <= max_faces:
        return vertices, faces
    try:
        import fast_simplification

        reduction = 1.0 - 0.95 * max_faces / len(faces)
        v, f = fast_simplification.simplify(
            np.asarray(vertices, np.float32), np.asarray(faces, np.int32), reduction
        )
        mesh = trimesh.Trimesh(v, f, process=True)
        if len(mesh.faces) <= max_faces and _is_closed_single(mesh):
            return np.asarray(mesh.vertices), np.asarray(mesh.faces)
    except ImportError:
        pass
    solid = _to_manifold(vertices, faces)
    if solid is None:
        return None
    extent = float(np.ptp(vertices, axis=0).max())
    tolerance = 1e-4 * extent
    for _ in range(12):
        simplified = solid.simplify(tolerance)
        if simplified.num_tri() <= max_faces:
            return _manifold_arrays(simplified)
        tolerance *= 2.0
    return None


def _refine_to(
    vertices: np.ndarray, faces: np.ndarray, min_faces: int, max_faces: int
) -> tuple[np.ndarray, np.ndarray]:
    """Subdivide edges (shape unchanged) until ``min_faces``, never past ``max_faces``."""
    solid = _to_manifold(vertices, faces)
    if solid is None:
        return vertices, faces
    while solid.num_tri() < min_faces and 4 * solid.num_tri() <= max_faces:
        solid = solid.refine(2)
    return _manifold_arrays(solid)


# ------------------------------------------------------------------------ public


def import_mesh(
    path: str | Path,
    units: str = "m",
    target_extent: float | None = None,
    *,
    category: str = "imported",
    object_id: str | None = None,
    min_extent: float = MIN_EXTENT_M,
    max_extent: float = MAX_EXTENT_M,
    max_faces: int = MAX_FACES,
    remesh_resolution: int = REMESH_RESOLUTION,
) -> ObjectMesh:
    """Load, scale, repair and verify one mesh or URDF file.

    Parameters
    ----------
    path : str or Path
        ``.obj .ply .stl .off .glb .gltf`` or ``.urdf`` file.
    units : {'m', 'cm', 'mm'}
        Unit of the file's coordinates (after any URDF ``scale``).
    target_extent : float or None
        If given, rescale uniformly so the largest bounding-box extent is this
        many metres (overrides ``units``).
    category, object_id : str
        Stored on the result; ``object_id`` defaults to the file name.
    min_extent, max_extent : float
        Allowed largest extent in metres after scaling.
    max_faces : int
        Face budget; larger meshes are decimated.
    remesh_resolution : int
        Grid cells along the largest extent for the winding-number remesh.

    Returns
    -------
    ObjectMesh
        Centred on its area-weighted surface centroid; ``params`` records the
        source, the applied scale and the repairs.

    Raises
    ------
    MeshImportError
        With a message ``"<path>: <reason>"``.
    """
    path = Path(path)
    if units not in UNITS:
        raise ValueError(f"units must be one of {sorted(UNITS)}, got {units!r}")
    suffix = path.suffix.lower()
    if suffix == ".urdf":
        vertices, faces = load_urdf(path)
    elif suffix in MESH_SUFFIXES:
        vertices, faces = _load_mesh_file(path)
    else:
        raise MeshImportError(path, f"unsupported file type {suffix!r}")
    if len(faces) > MAX_INPUT_FACES:
        raise MeshImportError(path, f"too many faces ({len(faces)} > {MAX_INPUT_FACES})")
    if not np.isfinite(vertices).all():
        raise MeshImportError(path, "non-finite vertex coordinates")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshImportError(path, "face indices out of range")

    scale = UNITS[units]
    extents = np.ptp(vertices[np.unique(faces)], axis=0) * scale
    largest = float(extents.max())
    if largest <= 0:
        raise MeshImportError(path, "all vertices coincide (zero size)")
    if target_extent is not None:
        scale *= target_extent / largest
        extents, largest = extents * target_extent / largest, float(target_extent)
    if largest < min_extent or largest > max_extent:
        raise MeshImportError(
            path,
            f"largest extent {largest:.4g} m is outside [{min_extent}, {max_extent}] m "
            f"(file read in {units!r}; wrong units? pass units= or target_extent=)",
        )
    if extents.min() < 1e-4 * largest:
        raise MeshImportError(path, "flat mesh (zero thickness, zero volume)")
    vertices = vertices * scale

    repairs: list[str] = []
    mesh = _clean(vertices, faces, 1e-6 * largest, repairs)
    if not _is_closed_single(mesh):
        state = (
            ("open" if not mesh.is_watertight else f"{mesh.body_count} components")
            if len(mesh.faces)
            else "no valid faces"
        )
        v, f = remesh_winding_number(vertices, faces, remesh_resolution)
        mesh = trimesh.Trimesh(v, f, process=True)
        repairs.append(f"remeshed ({state}) at {remesh_resolution} cells")
        if not _is_closed_single(mesh):
            raise MeshImportError(path, f"cannot repair: mesh is {state} and remeshing failed")
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if mesh.volume < 1e-9 * largest**3:
        raise MeshImportError(path, f"zero volume ({mesh.volume:.2e} m^3)")
    reduced = decimate(v, f, max_faces)
    if reduced is None:
        raise MeshImportError(path, f"cannot decimate {len(f)} faces to {max_faces}")
    if len(reduced[1]) < len(f):
        repairs.append(f"decimated {len(f)} -> {len(reduced[1])} faces")
    v, f = _refine_to(*reduced, MIN_FACES, max_faces)
    v = centre_on_surface_centroid(v, f).astype(np.float32)
    f = np.asarray(f, dtype=np.int32)
    problems = mesh_problems(v, f, min_extent=None, max_extent=None, max_faces=max_faces)
    if problems:
        raise MeshImportError(path, "invalid after repair: " + "; ".join(problems))
    params = {
        "source": str(path),
        "units": units,
        "scale": float(scale),
        "repairs": repairs,
    }
    return ObjectMesh(v, f, category, params, object_id or path.name)


def import_folder(
    path: str | Path,
    units: str = "m",
    target_extent: float | None = None,
    *,
    recursive: bool = True,
    **options,
) -> ImportResult:
    """Import every mesh and URDF file under a folder.

    Meshes referenced by a URDF in the folder are imported through that URDF
    only (with its scale and origin), not again on their own. Other files
    (textures, ``.mtl``, hidden files) are ignored.

    Parameters
    ----------
    path : str or Path
        Folder to scan.
    units, target_extent
        As in ``import_mesh``.
    recursive : bool
        Scan sub-folders too.
    **options
        Passed to ``import_mesh`` (``category``, ``max_faces``, ...).

    Returns
    -------
    ImportResult
        ``object_id`` of each accepted object is its path relative to ``path``.
    """
    root = Path(path)
    if not root.is_dir():
        raise NotADirectoryError(f"{root}: not a folder")
    candidates = root.rglob("*") if recursive else root.iterdir()
    wanted = {*MESH_SUFFIXES, ".urdf"}
    files = sorted(
        p
        for p in candidates
        if p.is_file()
        and p.suffix.lower() in wanted
        and not any(part.startswith(".") for part in p.relative_to(root).parts)
    )
    referenced = {
        ref.resolve()
        for urdf in files
        if urdf.suffix.lower() == ".urdf"
        for ref in urdf_mesh_references(urdf)
    }
    result = ImportResult()
    for file in files:
        if file.suffix.lower() != ".urdf" and file.resolve() in referenced:
            continue
        object_id = file.relative_to(root).as_posix()
        try:
            result.accepted.append(
                import_mesh(file, units, target_extent, object_id=object_id, **options)
            )
        except MeshImportError as error:
            result.rejected.append((str(file), error.reason))
        except Exception as error:  # a bad file must never stop the folder
            result.rejected.append((str(file), f"unexpected {type(error).__name__}: {error}"))
    return result
