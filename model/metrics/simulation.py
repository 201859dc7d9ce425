"""Grasp stability by physics simulation (obman_train protocol).

The hand is held fixed, gravity is applied to the object, and the metric is
how far the object's centre of mass moves in a short, fixed time window
(Hasson et al., CVPR 2019; reported by Grasping Field as "simulation
displacement", cm). Protocol, as in obman_train's ``simulate.py``:

- pybullet in DIRECT mode, a private physics client per call (or per
  object with :class:`ObjectSimulation`), always disconnected (also on error);
- hand: static (mass 0) concave triangle mesh
  (``GEOM_FORCE_CONCAVE_TRIMESH``), lateral friction 3, restitution 0;
- object: dynamic, mass 1 kg, collision shape from a V-HACD convex
  decomposition (pybullet's built-in ``pybullet.vhacd``), lateral friction 3,
  restitution 0.5; the body frame sits at the mean of the object vertices
  (obman's "centre of mass");
- time step 1/240 s, 150 solver iterations, 35 steps (0.146 s), gravity
  9.8 m/s².

An unsupported object therefore falls by about ½·g·t² ≈ 10.4 cm (the
semi-implicit integrator gives g·dt²·n(n+1)/2 ≈ 10.7 cm), which is the
scale against which the paper's numbers (GT 1.66 cm, GF 2.07 cm) are read.

A caller with its own convex parts (``ObjectSimulation(convex_parts=...)``) skips
V-HACD: :func:`cluster_hulls` makes such parts from a surface and the points inside
it in tens of milliseconds (the Generator's hold test on reconstructed clouds, where
V-HACD took up to 2.5 s per concave object).

V-HACD takes about a second per object at the default resolution and the
dataset reuses each object for many grasps, so decompositions are cached on
disk, keyed by the SHA-256 of the (centred) mesh and the V-HACD parameters.
The cache directory is, in order: the ``cache_dir`` argument,
``$GF_CACHE_DIR/vhacd``, ``~/.cache/graspfield/vhacd``.

pybullet is imported lazily: it is only needed here. V-HACD writes its
progress to the process's stdout (fd 1); it is muted for the duration of the
call, so output from other threads during that second is lost too.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import os
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "ObjectSimulation",
    "SimulationResult",
    "VhacdParams",
    "cluster_hulls",
    "convex_decomposition",
    "convex_decomposition_path",
    "default_cache_dir",
    "simulation_displacement_cm",
]

GRAVITY_M_S2 = (0.0, 0.0, -9.8)


@dataclass(frozen=True)
class VhacdParams:
    """Parameters of pybullet's V-HACD (names as in ``pybullet.vhacd``).

    The defaults are pybullet's own. ``resolution`` (maximum number of voxels)
    dominates the run time: 1e5 decomposes a 2,000-face mug into about a dozen
    hulls in about a second and keeps the cavity empty; 1e6 (obman's setting
    for the external ``testVHACD``) takes about ten times longer for two more
    hulls.
    """

    resolution: int = 100_000
    concavity: float = 0.001
    depth: int = 20
    alpha: float = 0.05
    beta: float = 0.05
    gamma: float = 0.0005
    max_vertices_per_hull: int = 64
    min_volume_per_hull: float = 0.0001

    def as_kwargs(self) -> dict[str, float | int]:
        """Keyword arguments for ``pybullet.vhacd``."""
        return {
            "resolution": int(self.resolution),
            "concavity": float(self.concavity),
            "depth": int(self.depth),
            "alpha": float(self.alpha),
            "beta": float(self.beta),
            "gamma": float(self.gamma),
            "maxNumVerticesPerCH": int(self.max_vertices_per_hull),
            "minVolumePerCH": float(self.min_volume_per_hull),
        }


@dataclass(frozen=True)
class SimulationResult:
    """Outcome of one stability simulation.

    Attributes
    ----------
    displacement_cm : float
        Distance travelled by the object's centre of mass, centimetres.
    start_position_m, end_position_m : (3,) float
        Centre of mass before and after the simulation, metres, caller's frame.
    n_convex_parts : int
        Number of convex hulls in the object's collision shape.
    simulation_time_s : float
        Wall time of the simulation itself (client setup, shape creation and
        stepping), excluding the V-HACD decomposition.
    decomposition_time_s : float
        Wall time spent obtaining the decomposition (≈ 0 on a cache hit).
    decomposition_cached : bool
        Whether the decomposition came from the on-disk cache.
    trajectory_m : (steps + 1, 3) float
        Centre of mass after each step (row 0: start), metres.
    """

    displacement_cm: float
    start_position_m: np.ndarray
    end_position_m: np.ndarray
    n_convex_parts: int
    simulation_time_s: float
    decomposition_time_s: float
    decomposition_cached: bool
    trajectory_m: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))


def default_cache_dir() -> Path:
    """Directory for cached V-HACD decompositions.

    Returns
    -------
    Path
        ``$GF_CACHE_DIR/vhacd`` if the environment variable is set, otherwise
        ``~/.cache/graspfield/vhacd``.
    """
    root = os.environ.get("GF_CACHE_DIR")
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "graspfield"
    return base / "vhacd"


def _as_mesh(vertices: ArrayLike, faces: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"expected (n,3) vertices and (m,3) faces, got {v.shape}, {f.shape}")
    if len(f) == 0 or f.min() < 0 or f.max() >= len(v):
        raise ValueError("faces must be non-empty and index into vertices")
    return v, f


def _write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def _read_obj_parts(path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """Split a multi-object OBJ (``o`` groups, global 1-based indices) into parts."""
    vertices: list[list[float]] = []
    parts_faces: list[list[list[int]]] = []
    for line in path.read_text().splitlines():
        if line.startswith("o ") or (line.startswith("f ") and not parts_faces):
            parts_faces.append([])
        if line.startswith("v "):
            vertices.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            parts_faces[-1].append([int(tok.split("/")[0]) - 1 for tok in line.split()[1:4]])
    all_v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    parts = []
    for faces in parts_faces:
        if not faces:
            continue
        f = np.asarray(faces, dtype=np.int64)
        used, local = np.unique(f, return_inverse=True)
        parts.append((all_v[used], local.reshape(-1, 3)))
    return parts


_MUTE_LOCK = threading.Lock()
_MUTE_STATE: dict[str, int] = {"depth": 0, "saved": -1}


@contextlib.contextmanager
def _silence_stdout() -> Iterator[None]:
    """Silence C-level writes to fd 1 (V-HACD logs its progress to stdout).

    Thread-safe: fd 1 is process-wide, so the first of overlapping callers (the service's
    worker threads) redirects it and the last one restores it; a plain save/restore per
    call would let an inner caller "restore" the muted fd and leave stdout muted."""
    sys.stdout.flush()
    with _MUTE_LOCK:
        if _MUTE_STATE["depth"] == 0:
            try:
                saved = os.dup(1)
            except OSError:  # no real fd 1 (e.g. some embedded interpreters)
                saved = -1
            if saved >= 0:
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, 1)
                os.close(devnull)
            _MUTE_STATE["saved"] = saved
        _MUTE_STATE["depth"] += 1
    try:
        yield
    finally:
        with _MUTE_LOCK:
            _MUTE_STATE["depth"] -= 1
            if _MUTE_STATE["depth"] == 0 and _MUTE_STATE["saved"] >= 0:
                os.dup2(_MUTE_STATE["saved"], 1)
                os.close(_MUTE_STATE["saved"])
                _MUTE_STATE["saved"] = -1


def _mesh_key(centred_vertices: np.ndarray, faces: np.ndarray, params: VhacdParams) -> str:
    digest = hashlib.sha256()
    # Rounded to 0.1 µm so float noise from centring does not defeat the cache.
    digest.update(np.round(centred_vertices, 7).astype("<f8").tobytes())
    digest.update(faces.astype("<i8").tobytes())
    digest.update(repr(sorted(params.as_kwargs().items())).encode())
    return digest.hexdigest()


def convex_decomposition_path(
    object_vertices: ArrayLike,
    object_faces: ArrayLike,
    cache_dir: str | os.PathLike[str] | None = None,
    params: VhacdParams | None = None,
) -> tuple[Path, np.ndarray, bool]:
    """V-HACD decomposition of an object as a cached multi-object OBJ file.

    The decomposition is computed for the object *centred at its vertex mean*
    (so translated copies of one object share one cache entry).

    Parameters
    ----------
    object_vertices : (n, 3) float, metres
    object_faces : (m, 3) int
    cache_dir : path, optional
        Cache directory; see :func:`default_cache_dir`.
    params : VhacdParams, optional

    Returns
    -------
    path : Path
        OBJ file, one ``o`` group per convex hull, in the centred frame.
    centre_m : (3,) float
        Vertex mean that was subtracted, metres.
    cached : bool
        True if the file already existed.
    """
    import pybullet

    v, f = _as_mesh(object_vertices, object_faces)
    params = params or VhacdParams()
    centre = v.mean(axis=0)
    centred = v - centre
    directory = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    out_path = directory / f"{_mesh_key(centred, f, params)}.obj"
    if out_path.is_file() and out_path.stat().st_size > 0:
        return out_path, centre, True
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        tmp_dir = Path(tmp)
        in_obj = tmp_dir / "input.obj"
        tmp_out = tmp_dir / "output.obj"
        _write_obj(in_obj, centred, f)
        with _silence_stdout():
            pybullet.vhacd(
                str(in_obj), str(tmp_out), str(tmp_dir / "vhacd.log"), **params.as_kwargs()
            )
        if not tmp_out.is_file() or not _read_obj_parts(tmp_out):
            raise RuntimeError("V-HACD produced no convex hulls (is the object mesh degenerate?)")
        # Atomic publish: concurrent dataset workers may decompose the same object.
        os.replace(tmp_out, out_path)
    return out_path, centre, False


def _mesh_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume of a closed triangle mesh (divergence theorem), m³, unsigned."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return abs(float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum()) / 6.0)


def _thin_hull(points: np.ndarray, max_vertices: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Convex hull (vertices, outward triangles) of ``points`` with at most ``max_vertices``
    corners (farthest-point subset of the hull's own corners); None when degenerate."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        corners = points[ConvexHull(points).vertices]
        if len(corners) > max_vertices:
            chosen = [0]
            dist = np.linalg.norm(corners - corners[0], axis=1)
            for _ in range(max_vertices - 1):
                chosen.append(int(dist.argmax()))
                dist = np.minimum(dist, np.linalg.norm(corners - corners[chosen[-1]], axis=1))
            corners = corners[chosen]
            corners = corners[ConvexHull(corners).vertices]
        hull = ConvexHull(corners)  # simplices index ``corners``: every point a corner
    except (QhullError, ValueError):
        return None
    tris = hull.simplices.copy()
    # Qhull's facets are unordered: orient each outward (away from the centroid).
    centre = corners.mean(0)
    a, b, c = (corners[tris[:, i]] for i in range(3))
    inward = np.einsum("ij,ij->i", np.cross(b - a, c - a), a - centre) < 0
    tris[inward] = tris[inward][:, ::-1]
    return corners, tris


def cluster_hulls(
    surface_vertices: ArrayLike,
    surface_faces: ArrayLike,
    inside_points: ArrayLike | None = None,
    spacing_m: float | None = None,
    max_hulls: int = 32,
    excess_m3: float = 1e-6,
    max_vertices_per_hull: int = 64,
    seed: int = 0,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """A fast convex decomposition: the solid split in two until each piece's hull fits it.

    Meant for surfaces rebuilt on a grid (the Generator's cloud SDF), where V-HACD takes
    0.3-2.5 s on concave objects (40-85 hulls of a bumpy surface) against tens of
    milliseconds here. The solid is the surface vertices together with ``inside_points``;
    its volume per piece is measured as the piece's occupied cells of a ``spacing_m`` grid
    (a thin wall occupies one layer). The piece whose convex hull exceeds that volume most
    is split by 2-means, and so on, until no hull exceeds its piece by more than
    ``excess_m3`` or there are ``max_hulls``: a hull spans a thin wall's two faces but not
    the cavity between two walls, which the split separates first.

    Parameters
    ----------
    surface_vertices : (n, 3) float, metres
    surface_faces : (m, 3) int
        Closed surface.
    inside_points : (k, 3) float, metres, optional
        Points inside the solid (e.g. the grid's negative samples).
    spacing_m : float, optional
        Cell size of the occupancy count; default the median edge length of the surface.
    max_hulls : int
        At most this many hulls (>= 1).
    excess_m3 : float
        A hull may enclose this much more than its piece's occupied cells.
    max_vertices_per_hull : int
        Corners kept per hull (farthest-point subset), as V-HACD's ``maxNumVerticesPerCH``.
    seed : int
        Seeds the 2-means starts.

    Returns
    -------
    list of (vertices (k, 3) float metres, faces (j, 3) int)
        One entry per convex hull, outward-oriented triangles.
    """
    import heapq

    from scipy.cluster.vq import kmeans2

    v, f = _as_mesh(surface_vertices, surface_faces)
    if int(max_hulls) < 1:
        raise ValueError(f"max_hulls must be >= 1, got {max_hulls}")
    corners = max(4, int(max_vertices_per_hull))
    points = v if inside_points is None else np.concatenate(
        [v, np.asarray(inside_points, np.float64).reshape(-1, 3)])
    if spacing_m is None:
        spacing_m = float(np.median(np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)))
    spacing = max(float(spacing_m), 1e-6)
    # Each point's occupancy cell as one integer (a 1-D unique per piece sorts far faster
    # than the rows of an (n, 3) index array).
    cell = np.floor((points - points.min(0)) / spacing).astype(np.int64)
    dims = cell.max(0) + 1
    keys = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    rng = np.random.default_rng(int(seed))

    def piece(index: np.ndarray) -> tuple[float, np.ndarray, tuple | None]:
        member = points[index]
        hull = _thin_hull(member, corners) if len(member) >= 4 else None
        if hull is None:
            return 0.0, index, None
        cells = len(np.unique(keys[index]))
        return _mesh_volume(*hull) - cells * spacing ** 3, index, hull

    first = piece(np.arange(len(points)))
    if first[2] is None:
        raise ValueError("the surface is degenerate (no convex hull)")
    heap = [(-first[0], 0, first)]
    done: list[tuple] = []
    serial = 1
    while heap and len(heap) + len(done) < int(max_hulls):
        excess, _, (_, index, hull) = heapq.heappop(heap)
        if -excess <= float(excess_m3) or len(index) < 8:
            done.append(hull)
            continue
        _, label = kmeans2(points[index], 2, iter=10, minit="++", seed=rng)
        halves = [index[label == c] for c in (0, 1)]
        if min(len(h) for h in halves) < 4:
            done.append(hull)
            continue
        for half in halves:
            part = piece(half)
            if part[2] is not None:
                heapq.heappush(heap, (-part[0], serial, part))
                serial += 1
    hulls = [h for h in done if h is not None] + [item[2][2] for item in heap]
    return hulls or [first[2]]


def _parts_path(parts: Sequence[tuple[np.ndarray, np.ndarray]], centre: np.ndarray,
                directory: Path) -> Path:
    """Convex ``parts`` (object frame, metres) as a multi-object OBJ centred at ``centre``,
    in ``directory`` (content-keyed, so repeated parts share one file)."""
    lines: list[str] = []
    base = 1
    digest = hashlib.sha256()
    for i, (pv, pf) in enumerate(parts):
        pv = np.asarray(pv, np.float64) - centre
        pf = np.asarray(pf, np.int64)
        digest.update(np.round(pv, 7).astype("<f8").tobytes() + pf.astype("<i8").tobytes())
        lines.append(f"o hull{i}")
        lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in pv]
        lines += [f"f {a + base} {b + base} {c + base}" for a, b, c in pf]
        base += len(pv)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"parts-{digest.hexdigest()}.obj"
    if not path.is_file():
        tmp = directory / f".{path.name}.{os.getpid()}.{threading.get_ident()}"
        tmp.write_text("\n".join(lines) + "\n")
        os.replace(tmp, path)
    return path


def convex_decomposition(
    object_vertices: ArrayLike,
    object_faces: ArrayLike,
    cache_dir: str | os.PathLike[str] | None = None,
    params: VhacdParams | None = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Convex parts of an object (V-HACD, cached), in the caller's frame.

    Parameters
    ----------
    object_vertices : (n, 3) float, metres
    object_faces : (m, 3) int
    cache_dir : path, optional
        Cache directory; see :func:`default_cache_dir`.
    params : VhacdParams, optional

    Returns
    -------
    list of (vertices (k, 3) float metres, faces (j, 3) int)
        One entry per convex hull.
    """
    path, centre, _ = convex_decomposition_path(object_vertices, object_faces, cache_dir, params)
    return [(pv + centre, pf) for pv, pf in _read_obj_parts(path)]


class ObjectSimulation:
    """A pybullet world holding one object, for the stability test of many hands.

    Connecting a client, loading the decomposition and building its collision
    shape is about half the cost of one simulation, and the dataset tests
    dozens of candidate grasps per object; this keeps them for the object's
    lifetime. Each :meth:`displacement` adds the hand as a static body,
    resets the object to rest at its start pose, steps, and removes the hand
    again, so a result does not depend on the hands simulated before it
    (tested bit for bit against a fresh world).

    Parameters
    ----------
    object_vertices : (n, 3) float, metres
    object_faces : (m, 3) int
        Closed object surface (decomposed with V-HACD, cached).
    gravity, time_step_s, solver_iterations, object_mass_kg, object_friction, object_restitution
        See :func:`simulation_displacement_cm`.
    cache_dir : path, optional
        V-HACD cache directory; see :func:`default_cache_dir`.
    vhacd_params : VhacdParams, optional
    convex_parts : list of (vertices (k, 3), faces (j, 3)), optional
        The object's convex parts (metres, the frame of ``object_vertices``), e.g. from
        :func:`cluster_hulls`, instead of its V-HACD decomposition; the body frame still
        sits at the mean of ``object_vertices``.

    Examples
    --------
    >>> with ObjectSimulation(object_vertices, object_faces) as world:
    ...     held = [world.displacement(v, hand_faces).displacement_cm for v in candidates]
    """

    def __init__(
        self,
        object_vertices: ArrayLike,
        object_faces: ArrayLike,
        gravity: Sequence[float] = GRAVITY_M_S2,
        time_step_s: float = 1.0 / 240.0,
        solver_iterations: int = 150,
        object_mass_kg: float = 1.0,
        object_friction: float = 3.0,
        object_restitution: float = 0.5,
        cache_dir: str | os.PathLike[str] | None = None,
        vhacd_params: VhacdParams | None = None,
        convex_parts: Sequence[tuple[np.ndarray, np.ndarray]] | None = None,
    ) -> None:
        import pybullet

        self._pb = pybullet
        t0 = time.perf_counter()
        if convex_parts is not None:
            if not len(convex_parts):
                raise ValueError("convex_parts is empty")
            v, _ = _as_mesh(object_vertices, object_faces)
            centre = v.mean(axis=0)
            directory = (Path(cache_dir).expanduser() if cache_dir is not None
                         else default_cache_dir())
            obj_path, cached = _parts_path(convex_parts, centre, directory), False
        else:
            obj_path, centre, cached = convex_decomposition_path(
                object_vertices, object_faces, cache_dir, vhacd_params
            )
        self.decomposition_time_s = time.perf_counter() - t0
        self.decomposition_cached = cached
        self.n_convex_parts = len(_read_obj_parts(obj_path))
        self.centre_m = np.asarray(centre, dtype=np.float64)
        self.client = pybullet.connect(pybullet.DIRECT)
        if self.client < 0:
            raise RuntimeError("could not start a pybullet DIRECT client")
        try:
            pybullet.resetSimulation(physicsClientId=self.client)
            pybullet.setPhysicsEngineParameter(
                enableFileCaching=0,
                numSolverIterations=int(solver_iterations),
                fixedTimeStep=float(time_step_s),
                physicsClientId=self.client,
            )
            pybullet.setGravity(*[float(g) for g in gravity], physicsClientId=self.client)
            obj_shape = pybullet.createCollisionShape(
                pybullet.GEOM_MESH, fileName=str(obj_path), physicsClientId=self.client
            )
            if obj_shape < 0:
                raise RuntimeError(f"pybullet could not load the decomposition {obj_path}")
            self.object_body = pybullet.createMultiBody(
                baseMass=float(object_mass_kg),
                baseCollisionShapeIndex=obj_shape,
                basePosition=self.centre_m.tolist(),
                physicsClientId=self.client,
            )
            pybullet.changeDynamics(
                self.object_body,
                -1,
                lateralFriction=float(object_friction),
                restitution=float(object_restitution),
                physicsClientId=self.client,
            )
        except BaseException:
            self.close()
            raise

    def displacement(
        self,
        hand_vertices: ArrayLike,
        hand_faces: ArrayLike,
        steps: int = 35,
        hand_friction: float = 3.0,
        hand_restitution: float = 0.0,
    ) -> SimulationResult:
        """Simulate the object against one static hand; see :func:`simulation_displacement_cm`.

        Parameters
        ----------
        hand_vertices : (V, 3) float, metres
        hand_faces : (F, 3) int
        steps : int
            Number of simulation steps (35 in obman).
        hand_friction, hand_restitution : float

        Returns
        -------
        SimulationResult
        """
        pb, client = self._pb, self.client
        if client < 0:
            raise RuntimeError("this ObjectSimulation is closed")
        hand_v, hand_f = _as_mesh(hand_vertices, hand_faces)
        t0 = time.perf_counter()
        pb.resetBasePositionAndOrientation(
            self.object_body, self.centre_m.tolist(), [0.0, 0.0, 0.0, 1.0], physicsClientId=client
        )
        pb.resetBaseVelocity(self.object_body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0],
                             physicsClientId=client)
        hand_shape = pb.createCollisionShape(
            pb.GEOM_MESH,
            vertices=hand_v.tolist(),
            indices=hand_f.ravel().tolist(),
            flags=pb.GEOM_FORCE_CONCAVE_TRIMESH,
            physicsClientId=client,
        )
        hand_body = pb.createMultiBody(
            baseMass=0, baseCollisionShapeIndex=hand_shape, physicsClientId=client
        )
        try:
            pb.changeDynamics(
                hand_body,
                -1,
                lateralFriction=float(hand_friction),
                restitution=float(hand_restitution),
                physicsClientId=client,
            )
            trajectory = np.empty((int(steps) + 1, 3))
            trajectory[0] = pb.getBasePositionAndOrientation(self.object_body,
                                                             physicsClientId=client)[0]
            for i in range(int(steps)):
                pb.stepSimulation(physicsClientId=client)
                trajectory[i + 1] = pb.getBasePositionAndOrientation(
                    self.object_body, physicsClientId=client
                )[0]
        finally:
            # The hand's shape cannot be removed while pybullet still holds it; it is
            # freed with the client (a few dozen hands per object).
            pb.removeBody(hand_body, physicsClientId=client)
        start, end = trajectory[0], trajectory[-1]
        return SimulationResult(
            displacement_cm=float(np.linalg.norm(end - start) * 100.0),
            start_position_m=start,
            end_position_m=end,
            n_convex_parts=self.n_convex_parts,
            simulation_time_s=time.perf_counter() - t0,
            decomposition_time_s=self.decomposition_time_s,
            decomposition_cached=self.decomposition_cached,
            trajectory_m=trajectory,
        )

    def close(self) -> None:
        """Disconnect the physics client (idempotent)."""
        if self.client >= 0:
            self._pb.disconnect(physicsClientId=self.client)
            self.client = -1

    def __enter__(self) -> ObjectSimulation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def simulation_displacement_cm(
    hand_vertices: ArrayLike,
    hand_faces: ArrayLike,
    object_vertices: ArrayLike,
    object_faces: ArrayLike,
    gravity: Sequence[float] = GRAVITY_M_S2,
    steps: int = 35,
    time_step_s: float = 1.0 / 240.0,
    solver_iterations: int = 150,
    object_mass_kg: float = 1.0,
    hand_friction: float = 3.0,
    object_friction: float = 3.0,
    hand_restitution: float = 0.0,
    object_restitution: float = 0.5,
    cache_dir: str | os.PathLike[str] | None = None,
    vhacd_params: VhacdParams | None = None,
) -> SimulationResult:
    """Displacement of the object under gravity while the hand is held fixed.

    One fresh physics client per call; to test many hands against one object,
    keep an :class:`ObjectSimulation` (same result, half the time).

    Parameters
    ----------
    hand_vertices : (V, 3) float, metres
    hand_faces : (F, 3) int
        The hand surface; used as a static concave triangle mesh, so it may
        be open (MANO's wrist) and needs no particular orientation.
    object_vertices : (n, 3) float, metres
    object_faces : (m, 3) int
        Closed object surface (decomposed with V-HACD).
    gravity : (3,) float, m/s²
        In the frame of the meshes; default ``(0, 0, -9.8)``. obman's camera
        frame uses ``(0, 9.8, 0)``.
    steps : int
        Number of simulation steps (35 in obman).
    time_step_s : float
        Fixed time step, seconds (1/240).
    solver_iterations : int
        Constraint solver iterations per step (150).
    object_mass_kg, hand_friction, object_friction, hand_restitution, object_restitution
        Physical parameters; defaults follow obman.
    cache_dir : path, optional
        V-HACD cache directory; see :func:`default_cache_dir`.
    vhacd_params : VhacdParams, optional

    Returns
    -------
    SimulationResult
        ``displacement_cm`` plus positions, timings and the trajectory
        ``(steps + 1, 3)`` of the centre of mass in metres; ``simulation_time_s``
        includes setting up the client.
    """
    t0 = time.perf_counter()
    with ObjectSimulation(object_vertices, object_faces, gravity, time_step_s, solver_iterations,
                          object_mass_kg, object_friction, object_restitution, cache_dir,
                          vhacd_params) as world:
        setup_s = time.perf_counter() - t0 - world.decomposition_time_s
        result = world.displacement(hand_vertices, hand_faces, steps, hand_friction,
                                    hand_restitution)
    return dataclasses.replace(result, simulation_time_s=result.simulation_time_s + setup_s)
