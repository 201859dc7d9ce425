"""Mesh extraction from a signed-distance field.

The network of the Grasping Field maps GF-frame points to signed distances
(negative inside).  :func:`extract_mesh` turns any such field into a triangle
mesh, either exactly as the paper does (``mode="dense"``: a 128³ grid over the
scene box, a second 128³ grid in the cube covering its negative points,
marching cubes, largest component) or coarse-to-fine (``mode="adaptive"``:
Occupancy Networks' MISE made SDF-aware, finished by tracing the surface
through the finest cells), which evaluates the same grids only near the
surface and so gives the same mesh with 15-70x fewer field queries.

Grid conventions
----------------
``resolution`` counts grid *points* per axis, as the paper and DeepSDF do: a
128-point axis over ``[lo, hi]`` has spacing ``(hi - lo) / 127``.
``initial_resolution`` counts *cells* per axis of the coarsest adaptive grid,
as Occupancy Networks' ``resolution_0`` does.  The adaptive grid keeps the
paper's spacing exactly and refines by two, so it has ``initial_resolution ·
2**k ≥ resolution − 1`` cells and may run a few cells past ``hi``; its points
coincide with the paper's grid points, which is why both modes produce the
same vertices wherever both see the surface.

Fields
------
A field is a callable taking an ``(n, 3)`` float32 numpy array and returning
``n`` values (numpy array, or anything ``np.asarray`` accepts, e.g. a CPU
tensor without grad).  Wrap a torch callable with :func:`torch_field`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Field",
    "MeshResult",
    "extract_mesh",
    "largest_component",
    "mesh_is_watertight",
    "torch_field",
]

Field = Callable[[NDArray[np.float32]], ArrayLike]
"""A field: ``(n, 3)`` float32 points -> ``(n,)`` values, negative inside."""

MIN_INITIAL_RESOLUTION = 32
"""Coarsest allowed adaptive start grid (cells per axis); coarser grids lose thin parts."""

UNFILLED = 1.0e3
"""Value above ``level`` given to never-evaluated grid points of the last stage (see
``_adaptive_grid``'s ``fill``)."""

# Lower-corner offsets of a cell's 8 corners and of the 27 points of its 2×2×2 split.
_CORNERS = np.array(
    [[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=np.int64
)
_SPLIT_POINTS = np.array(
    [[i, j, k] for i in (0, 1, 2) for j in (0, 1, 2) for k in (0, 1, 2)], dtype=np.int64
)
# The 12 edges of a cell as pairs of corner numbers (corners differing in one bit).
_FACE_STEPS = np.concatenate([np.eye(3, dtype=np.int64), -np.eye(3, dtype=np.int64)])
_CUBE_EDGES = [(a, a | bit) for bit in (4, 2, 1) for a in range(8) if not a & bit]


def _edge_ring() -> NDArray[np.int64]:
    """(3, 4, 3): the 4 unit cells around a unit edge along axis d, as offsets of the
    edge's lower end (0 or -1 on each of the two other axes)."""
    ring = np.zeros((3, 4, 3), dtype=np.int64)
    for d in range(3):
        others = [e for e in range(3) if e != d]
        for k, (da, db) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1))):
            ring[d, k, others[0]] = -da
            ring[d, k, others[1]] = -db
    return ring


_EDGE_RING = _edge_ring()


@dataclass
class MeshResult:
    """A mesh extracted from a field.

    Attributes
    ----------
    vertices : (V, 3) float32
        Vertex positions in the field's frame and units (GF frame for the network).
    faces : (F, 3) int32
        Triangles, counter-clockwise seen from outside (normals point to
        positive field values).
    num_queries : int
        Number of points the field was evaluated at.
    timings : dict[str, float]
        Seconds per phase: ``stage1``, ``stage2`` (0 without two stages),
        ``field`` (time inside the field callable, included in the stages),
        ``marching_cubes``, ``components`` and ``total``.
    """

    vertices: NDArray[np.float32]
    faces: NDArray[np.int32]
    num_queries: int
    timings: dict[str, float] = dataclass_field(default_factory=dict)


class _CountingField:
    """Evaluate a field in chunks, counting queries and time spent in the field."""

    def __init__(self, field: Field, chunk_size: int) -> None:
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be positive, got {chunk_size}")
        self.field = field
        self.chunk_size = chunk_size
        self.num_queries = 0
        self.seconds = 0.0

    def __call__(self, points: NDArray[np.float32]) -> NDArray[np.float32]:
        n = len(points)
        out = np.empty(n, dtype=np.float32)
        start = time.perf_counter()
        for begin in range(0, n, self.chunk_size):
            chunk = np.ascontiguousarray(points[begin : begin + self.chunk_size])
            values = np.asarray(self.field(chunk), dtype=np.float32).reshape(-1)
            if len(values) != len(chunk):
                raise ValueError(
                    f"field returned {len(values)} values for {len(chunk)} points"
                )
            out[begin : begin + len(chunk)] = values
        self.seconds += time.perf_counter() - start
        self.num_queries += n
        return out


def _grid_points(
    indices: NDArray[np.int64], origin: NDArray[np.float64], spacing: NDArray[np.float64]
) -> NDArray[np.float32]:
    """Points of integer grid ``indices`` (n, 3); the same formula in both modes."""
    return (origin + indices * spacing).astype(np.float32)


def _dense_grid(
    evaluate: _CountingField,
    origin: NDArray[np.float64],
    spacing: NDArray[np.float64],
    resolution: int,
) -> NDArray[np.float32]:
    """Evaluate the full ``resolution``³ grid; returns (R, R, R) values."""
    axis = np.arange(resolution, dtype=np.int64)
    indices = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    values = evaluate(_grid_points(indices, origin, spacing))
    return values.reshape(resolution, resolution, resolution)


def _upsample(coarse: NDArray[np.float32]) -> NDArray[np.float32]:
    """Trilinear upsampling by two: (n+1)³ grid values -> (2n+1)³."""
    out = coarse
    for axis in range(3):
        n = out.shape[axis]
        shape = list(out.shape)
        shape[axis] = 2 * n - 1
        fine = np.empty(shape, dtype=np.float32)
        even = [slice(None)] * 3
        odd = [slice(None)] * 3
        even[axis] = slice(0, None, 2)
        odd[axis] = slice(1, None, 2)
        lower = [slice(None)] * 3
        upper = [slice(None)] * 3
        lower[axis] = slice(0, n - 1)
        upper[axis] = slice(1, n)
        fine[tuple(even)] = out
        fine[tuple(odd)] = 0.5 * (out[tuple(lower)] + out[tuple(upper)])
        out = fine
    return out


def _evaluate_new(
    evaluate: _CountingField,
    indices: NDArray[np.int64],
    values: NDArray[np.float32],
    known: NDArray[np.bool_],
    origin: NDArray[np.float64],
    spacing: NDArray[np.float64],
) -> None:
    """Evaluate the not yet known grid points among ``indices`` (n, 3), in place."""
    if len(indices) == 0:
        return
    flat = np.ravel_multi_index(indices.T, known.shape)
    flat = flat[~known.reshape(-1)[flat]]  # drop known points before sorting (most are)
    if len(flat) == 0:
        return
    flat = _sorted_unique(flat)
    new = np.stack(np.unravel_index(flat, known.shape), axis=1).astype(np.int64)
    values.reshape(-1)[flat] = evaluate(_grid_points(new, origin, spacing))
    known.reshape(-1)[flat] = True


def _sorted_unique(flat: NDArray[np.int64]) -> NDArray[np.int64]:
    """``np.unique`` of a 1-D integer array by sort and neighbour compare: the same sorted
    result, 7-14x faster than numpy 2.4's hash-based ``np.unique`` on 3k-200k indices
    (measured on this CPU; meshing calls it ~45 times per grasp)."""
    if len(flat) < 2:
        return np.array(flat, copy=True)
    ordered = np.sort(flat)
    keep = np.empty(len(ordered), dtype=bool)
    keep[0] = True
    np.not_equal(ordered[1:], ordered[:-1], out=keep[1:])
    return ordered[keep]


def _corner_values(
    values: NDArray[np.float32], cells: NDArray[np.int64], stride: int, level: float
) -> NDArray[np.float32]:
    """(M, 8) values minus ``level`` at the corners of cells (lower corners, (M, 3))."""
    corners = cells[:, None, :] + _CORNERS * stride
    return values[corners[..., 0], corners[..., 1], corners[..., 2]] - level


def _straddles(corner_values: NDArray[np.float32]) -> NDArray[np.bool_]:
    inside = corner_values < 0
    return inside.any(axis=1) & ~inside.all(axis=1)


def _centre_test(
    evaluate: _CountingField,
    values: NDArray[np.float32],
    known: NDArray[np.bool_],
    origin: NDArray[np.float64],
    spacing: NDArray[np.float64],
    cells: NDArray[np.int64],
    stride: int,
    level: float,
    band: float,
) -> NDArray[np.int64]:
    """Cells (M, 3) among ``cells`` the surface may cross, judged by their centre values.

    Every point of a cube lies within half its diagonal of the centre, so a
    centre value farther than ``band`` (Lipschitz × half diagonal) from the
    level clears the cell for one query instead of a full split.
    """
    if len(cells) == 0:
        return cells
    centres = cells + stride // 2
    _evaluate_new(evaluate, centres, values, known, origin, spacing)
    centre_values = values[centres[:, 0], centres[:, 1], centres[:, 2]] - level
    return cells[np.abs(centre_values) < band]


def _unique_rows(cells: NDArray[np.int64], n: int) -> NDArray[np.int64]:
    """``np.unique(cells, axis=0)`` for cell indices in ``[0, n)³`` (same sorted order),
    through a 1-D unique of their ravelled indices: several times faster."""
    flat = _sorted_unique(np.ravel_multi_index(cells.T, (n, n, n)))
    return np.stack(np.unravel_index(flat, (n, n, n)), axis=1).astype(np.int64)


def _trace_surface(
    evaluate: _CountingField,
    values: NDArray[np.float32],
    known: NDArray[np.bool_],
    origin: NDArray[np.float64],
    spacing: NDArray[np.float64],
    seeds: NDArray[np.int64],
    level: float,
    visited: NDArray[np.bool_],
) -> None:
    """Follow the iso-surface through unit cells from ``seeds`` (M, 3) lower corners.

    The marching-cubes surface of a cell leaves it only through faces whose
    four corners change sign, so visiting the face neighbours across such
    faces, until none is new, finds every surface cell of each component a
    seed touches -- evaluating only their corners.

    ``visited`` (N, N, N) bool, cells by lower corner whose 8 corners are
    evaluated, is updated in place; seeds already visited are skipped.
    """
    n_cells = known.shape[0] - 1
    frontier = _unique_rows(seeds, n_cells) if len(seeds) else seeds
    if len(frontier):
        frontier = frontier[~visited[frontier[:, 0], frontier[:, 1], frontier[:, 2]]]
    while len(frontier):
        visited[frontier[:, 0], frontier[:, 1], frontier[:, 2]] = True
        corners = (frontier[:, None, :] + _CORNERS).reshape(-1, 3)
        _evaluate_new(evaluate, corners, values, known, origin, spacing)
        inside = _corner_values(values, frontier, 1, level) < 0
        neighbours = []
        for axis in range(3):
            bit = 1 << (2 - axis)  # corner c has offset ((c >> 2) & 1, (c >> 1) & 1, c & 1)
            for side in (0, 1):
                face = [c for c in range(8) if bool(c & bit) == bool(side)]
                on_face = inside[:, face]
                crossing = on_face.any(axis=1) & ~on_face.all(axis=1)
                step = np.zeros(3, dtype=np.int64)
                step[axis] = 1 if side else -1
                neighbours.append(frontier[crossing] + step)
        candidates = np.concatenate(neighbours)
        in_grid = np.all((candidates >= 0) & (candidates < n_cells), axis=1)
        candidates = candidates[in_grid]
        candidates = candidates[~visited[candidates[:, 0], candidates[:, 1], candidates[:, 2]]]
        frontier = _unique_rows(candidates, n_cells) if len(candidates) else candidates


def _edge_seeds(
    evaluate: _CountingField,
    values: NDArray[np.float32],
    known: NDArray[np.bool_],
    origin: NDArray[np.float64],
    spacing: NDArray[np.float64],
    cells: NDArray[np.int64],
    corner_values: NDArray[np.float32],
    stride: int,
    level: float,
) -> list[NDArray[np.int64]]:
    """Unit cells (lower corners) around the surface's crossings of the sign-changing
    edges of ``cells`` (M, 3; ``stride`` a power of two, ``corner_values`` (M, 8) their
    corner values minus ``level``): each such edge is bisected, keeping the half whose ends
    differ in sign, down to a unit edge, whose 4 surrounding unit cells are returned. All
    edges are bisected together (one field call per halving)."""
    inside = corner_values < 0
    starts, ends, axes = [], [], []
    for a, b in _CUBE_EDGES:
        changes = inside[:, a] != inside[:, b]
        starts.append(cells[changes] + _CORNERS[a] * stride)
        ends.append(cells[changes] + _CORNERS[b] * stride)
        axes.append(np.full(int(changes.sum()), int(np.flatnonzero(_CORNERS[a] != _CORNERS[b])[0])))
    start, end, edge_axis = np.concatenate(starts), np.concatenate(ends), np.concatenate(axes)
    length = stride
    while length > 1:
        middle = (start + end) // 2
        _evaluate_new(evaluate, middle, values, known, origin, spacing)
        start_inside = values[start[:, 0], start[:, 1], start[:, 2]] < level
        middle_inside = values[middle[:, 0], middle[:, 1], middle[:, 2]] < level
        first = (start_inside != middle_inside)[:, None]
        start, end = np.where(first, start, middle), np.where(first, middle, end)
        length //= 2
    lower = np.minimum(start, end)
    return [lower + _EDGE_RING[edge_axis, k] for k in range(4)]


def _adaptive_grid(
    evaluate: _CountingField,
    origin: NDArray[np.float64],
    spacing: NDArray[np.float64],
    n_cells: int,
    initial_stride: int,
    level: float,
    lipschitz: float,
    fill: bool = True,
    trace_stride: int = 2,
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """Coarse-to-fine evaluation of an ``(N+1)³`` grid, ``N = n_cells``.

    The coarsest level takes every ``initial_stride``-th point (a power of
    two dividing ``N``).

    Levels coarser than the last are MISE with an SDF band: a cell is split
    when its corner values straddle ``level`` or when the smallest
    ``|value − level|`` at a corner is below ``lipschitz`` × half the cell
    diagonal -- every point of a cube lies within half a diagonal of some
    corner, so for a field with that Lipschitz constant no surface hides in a
    cell that passes neither test (band-only cells first get the same test
    on their centre value, one query instead of a split).  The last level
    does not split whole cells: it bisects the sign-changing edges of the
    straddling cells and follows the surface from the unit cells found there
    (:func:`_trace_surface`), evaluating about half the points a full split
    does.  Band-only cells more than one cell away from the traced surface
    are then searched unit cell by unit cell for detached parts; a separate
    part within one cell (two final spacings) of the traced surface that
    crosses no coarse edge can be missed.

    ``trace_stride`` 4 (and a coarsest stride of at least 4): the stride-4 cells that
    straddle are not split; their sign-changing edges are bisected down to unit edges,
    whose surrounding unit cells seed the trace, and only the band-only cells go on to
    stride 2. Whatever surface is connected to a traced cell is traced all the same, so
    the largest component comes out identical (tested) for ~9-13 % fewer queries (the
    bundled checkpoint at 64-128 points); a detached part that crosses no stride-4 edge
    inside a straddling cell can be missed, hence :func:`extract_mesh` uses it only for
    the stage whose mesh keeps just its largest component.

    With ``fill`` false the never-evaluated points are not interpolated: they hold
    ``level + UNFILLED`` (outside). Marching cubes restricted to ``surface_cells``
    reads only evaluated corners, so the mesh is the same (tested); the last stage
    skips the fill (3 trilinear passes over up to 129³ points), the first keeps it
    (its negative box reads every point's sign).

    Returns
    -------
    values : (N+1, N+1, N+1) float32
        Field values; points never evaluated hold trilinear interpolations of
        the coarser grid, which have the right sign (``fill``).
    surface_cells : (N, N, N) bool
        Finest cells (by lower corner) whose 8 corners were all evaluated;
        every cell the surface crosses is among them.
    """
    n_points = n_cells + 1
    values = np.zeros((n_points,) * 3, dtype=np.float32)
    known = np.zeros((n_points,) * 3, dtype=bool)

    stride = initial_stride
    axis = np.arange(0, n_points, stride, dtype=np.int64)
    points = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    _evaluate_new(evaluate, points, values, known, origin, spacing)
    if stride == 1:
        return values, np.ones((n_cells,) * 3, dtype=bool)
    cells = points[np.all(points < n_cells, axis=1)]

    cell_diagonal = float(np.linalg.norm(spacing))
    seeds: list[NDArray[np.int64]] = []
    while True:
        corner_values = _corner_values(values, cells, stride, level)
        straddles = _straddles(corner_values)
        band = lipschitz * 0.5 * stride * cell_diagonal
        near = np.abs(corner_values).min(axis=1) < band
        half = stride // 2
        if stride == 2:
            break
        band_cells = _centre_test(
            evaluate, values, known, origin, spacing, cells[near & ~straddles], stride,
            level, band,
        )
        if stride == trace_stride:
            # Seed the trace from the straddling cells' sign-changing edges, bisected down
            # to unit edges, instead of splitting those cells; only the band-only cells
            # go on to the last level (for detached parts).
            seeds += _edge_seeds(evaluate, values, known, origin, spacing,
                                 cells[straddles], corner_values[straddles], stride, level)
            cells = band_cells
        else:
            cells = np.concatenate([cells[straddles], band_cells])
        split = (cells[:, None, :] + _SPLIT_POINTS * half).reshape(-1, 3)
        _evaluate_new(evaluate, split, values, known, origin, spacing)
        cells = (cells[:, None, :] + _CORNERS * half).reshape(-1, 3)
        stride = half

    # Last level.  Seeds 1: the bisected sign-changing edges of straddling cells (with the
    # stride-4 ones gathered above when trace_stride is 4).
    seeds += _edge_seeds(evaluate, values, known, origin, spacing, cells[straddles],
                         corner_values[straddles], 2, level)
    seeds_array = np.concatenate(seeds) if seeds else np.zeros((0, 3), dtype=np.int64)
    seeds_array = seeds_array[np.all((seeds_array >= 0) & (seeds_array < n_cells), axis=1)]
    surface_cells = np.zeros((n_cells,) * 3, dtype=bool)
    _trace_surface(evaluate, values, known, origin, spacing, seeds_array, level, surface_cells)

    # Seeds 2: band-only cells the surface may cross between their corners.  Near
    # the traced surface (within one of these cells) tracing already followed
    # whatever is connected; elsewhere look for detached parts in the cell's
    # eight unit cells.
    band = cells[near & ~straddles]
    band_corner_far = np.abs(corner_values[near & ~straddles])
    if len(band):
        from scipy.ndimage import binary_dilation

        pairs = surface_cells.reshape(n_cells // 2, 2, n_cells // 2, 2, n_cells // 2, 2)
        traced = binary_dilation(pairs.any(axis=(1, 3, 5)), structure=np.ones((3, 3, 3), bool))
        untraced = ~traced[band[:, 0] // 2, band[:, 1] // 2, band[:, 2] // 2]
        band, band_corner_far = band[untraced], band_corner_far[untraced]
    if len(band):
        band_cells = band
        centres = band_cells + 1
        _evaluate_new(evaluate, centres, values, known, origin, spacing)
        centre_far = np.abs(values[centres[:, 0], centres[:, 1], centres[:, 2]] - level)
        # Each point of a unit cell lies within sqrt(5)/2 spacings of the cell's
        # parent corner or of the parent centre (its two opposite known corners).
        reach = lipschitz * math.sqrt(1.25) * float(spacing.max())
        keep = (centre_far[:, None] < reach) | (band_corner_far < reach)
        units = (band_cells[:, None, :] + _CORNERS)[keep]
        units = units[~surface_cells[units[:, 0], units[:, 1], units[:, 2]]]
        corners = (units[:, None, :] + _CORNERS).reshape(-1, 3)
        _evaluate_new(evaluate, corners, values, known, origin, spacing)
        surface_cells[units[:, 0], units[:, 1], units[:, 2]] = True
        crossing = units[_straddles(_corner_values(values, units, 1, level))]
        neighbours = (crossing[:, None, :] + _FACE_STEPS).reshape(-1, 3)
        neighbours = neighbours[np.all((neighbours >= 0) & (neighbours < n_cells), axis=1)]
        _trace_surface(evaluate, values, known, origin, spacing, neighbours, level, surface_cells)

    if not fill:
        values[~known] = level + UNFILLED
        return values, surface_cells
    # Fill never-evaluated points level by level from the coarser grid.
    stride = initial_stride
    filled = values[::stride, ::stride, ::stride]
    while stride > 1:
        stride //= 2
        filled = _upsample(filled)
        sub_known = known[::stride, ::stride, ::stride]
        filled[sub_known] = values[::stride, ::stride, ::stride][sub_known]
    return filled, surface_cells


def _negative_box(
    values: NDArray[np.float32],
    origin: NDArray[np.float64],
    spacing: NDArray[np.float64],
    level: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """The paper's second-stage cube: covers the grid points below ``level``.

    The bounding box of those points, padded by one cell, is grown to a cube
    (its largest side) about its centre.
    """
    inside = values < level
    if not inside.any():
        return None
    first = np.empty(3, dtype=np.int64)
    last = np.empty(3, dtype=np.int64)
    for axis in range(3):
        other = tuple(a for a in range(3) if a != axis)
        occupied = np.flatnonzero(inside.any(axis=other))
        first[axis], last[axis] = occupied[0], occupied[-1]
    box_lo = origin + (first - 1) * spacing
    box_hi = origin + (last + 1) * spacing
    centre = 0.5 * (box_lo + box_hi)
    half_side = 0.5 * float(np.max(box_hi - box_lo))
    return centre - half_side, centre + half_side


def _marching_cubes(
    values: NDArray[np.float32],
    origin: NDArray[np.float64],
    spacing: NDArray[np.float64],
    level: float,
    cell_mask: NDArray[np.bool_] | None = None,
) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    """Marching cubes on a grid; ``cell_mask`` (N, N, N) restricts it to cells by lower corner."""
    from skimage.measure import marching_cubes

    inside = values < level
    empty = (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32))
    if not inside.any() or inside.all():
        return empty
    mask = None
    if cell_mask is not None:
        if not cell_mask.any():
            return empty
        # skimage's mask[x, y, z] enables the cube whose *upper* corner is (x, y, z).
        mask = np.zeros(values.shape, dtype=bool)
        mask[1:, 1:, 1:] = cell_mask
    try:
        vertices, faces, _, _ = marching_cubes(
            values,
            level=level,
            spacing=tuple(float(s) for s in spacing),
            gradient_direction="descent",  # outward winding for negative-inside fields (tested)
            mask=mask,
        )
    except (ValueError, RuntimeError):  # no crossing inside the mask
        return empty
    return (vertices + origin).astype(np.float32), faces.astype(np.int32)


def largest_component(
    vertices: NDArray[np.floating[Any]], faces: NDArray[np.integer[Any]]
) -> tuple[NDArray[np.floating[Any]], NDArray[np.int32]]:
    """Keep the connected component with the most faces.

    Parameters
    ----------
    vertices : (V, 3) float
        Vertex positions, any frame and units.
    faces : (F, 3) int
        Triangles indexing ``vertices``.

    Returns
    -------
    vertices : (V', 3) float
        The component's vertices, in their original order.
    faces : (F', 3) int32
        Its faces, re-indexed.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return vertices[:0], faces.astype(np.int32)
    n = len(vertices)
    rows = faces[:, [0, 1, 2]].reshape(-1)
    cols = faces[:, [1, 2, 0]].reshape(-1)
    graph = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    face_labels = labels[faces[:, 0]]
    keep_label = np.bincount(face_labels).argmax()
    kept_faces = faces[face_labels == keep_label]
    used = np.zeros(n, dtype=bool)
    used[kept_faces.reshape(-1)] = True
    remap = np.cumsum(used) - 1
    return vertices[used], remap[kept_faces].astype(np.int32)


def mesh_is_watertight(
    vertices: NDArray[np.floating[Any]], faces: NDArray[np.integer[Any]]
) -> bool:
    """Whether every edge is shared by exactly two faces with opposite orientation.

    Parameters
    ----------
    vertices : (V, 3) float
        Vertex positions (only their count matters).
    faces : (F, 3) int
        Triangles indexing ``vertices``.
    """
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return False
    n = np.int64(len(vertices))
    heads = faces.reshape(-1)
    tails = faces[:, [1, 2, 0]].reshape(-1)
    directed = heads * n + tails
    if len(np.unique(directed)) != len(directed):
        return False  # an edge used twice in the same direction: non-manifold or flipped
    reverse = tails * n + heads
    return bool(np.isin(reverse, directed).all())


def _validate_bounds(
    bounds: Sequence[Sequence[float]],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    lo, hi = (np.asarray(b, dtype=np.float64).reshape(3) for b in bounds)
    if not np.all(hi > lo):
        raise ValueError(f"bounds must satisfy lo < hi on every axis, got {lo} and {hi}")
    return lo, hi


def extract_mesh(
    field: Field,
    bounds: Sequence[Sequence[float]] = ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)),
    mode: Literal["adaptive", "dense"] = "adaptive",
    resolution: int = 128,
    initial_resolution: int = 32,
    level: float = 0.0,
    chunk_size: int = 4096,
    two_stage: bool = True,
    keep_largest: bool = True,
    lipschitz: float = 1.0,
    first_stage_resolution: int | None = None,
    first_stage_initial_resolution: int | None = None,
    fill_last_stage: bool = False,
) -> MeshResult:
    """Extract the ``level`` set of a field as a triangle mesh.

    Parameters
    ----------
    field : callable
        ``(n, 3)`` float32 numpy points -> ``(n,)`` values, negative inside
        (see :func:`torch_field` for torch callables).  Called with at most
        ``chunk_size`` points at a time.
    bounds : ((3,), (3,)) float
        Lower and upper corner of the box to search, in the field's frame
        (GF frame: ``[-1, 1]³``).
    mode : {"adaptive", "dense"}
        ``"dense"`` is the paper's procedure: a ``resolution``³ grid over
        ``bounds``, then (``two_stage``) a second ``resolution``³ grid over the
        cube covering its negative points (their bounding box padded by one
        cell, grown to its largest side).  ``"adaptive"``
        evaluates the same grids coarse-to-fine, querying only cells near the
        surface, and yields the same mesh for fields that are ``lipschitz``-
        Lipschitz.
    resolution : int
        Grid points per axis of each stage (the paper: 128).
    initial_resolution : int
        Adaptive mode: cells per axis of the coarsest grid of each stage; at
        least 32 (coarser grids miss thin, detached parts).
    level : float
        Iso-value of the surface, in field units.
    chunk_size : int
        Points per field call (1–4k is fastest for MLPs on CPU).
    two_stage : bool
        Re-grid over the cube covering the first stage's negative points (both
        modes), so the final spacing is the paper's second-stage spacing.  The
        adaptive second stage may start from fewer than ``initial_resolution``
        cells (at least 8), as long as its start grid is no coarser than the
        first stage's.
    keep_largest : bool
        Keep only the connected component with the most faces. Adaptive mode then also
        seeds the mesh's stage from stride-4 cells (see ``_adaptive_grid``'s
        ``trace_stride``): the same mesh for fewer queries.
    lipschitz : float
        Adaptive mode: assumed bound on the field's gradient norm.  Cells whose
        corners are all farther than ``lipschitz`` × half a cell diagonal from
        ``level`` are not refined.  1 suits true SDFs; raise it for networks
        that overshoot, 0 gives plain MISE (straddling corners only).  A field
        clamped at ±δ keeps the refinement correct but wastes queries in cells
        larger than ``2δ / lipschitz``.
    first_stage_resolution : int, optional
        Adaptive two-stage mode: grid points per axis of the first stage only, whose
        sole use is the box of the negative points (default: ``resolution``, as the
        paper). A coarser first stage (e.g. 64) finds nearly the same cube — padded by
        one of its cells — for a fraction of the queries; the second stage keeps
        ``resolution``.
    first_stage_initial_resolution : int, optional
        Adaptive two-stage mode: cells per axis of the first stage's start grid (default:
        ``initial_resolution``). The first stage only bounds the negative points, so it may
        start coarser (e.g. 16) when its box is already tight around the surface; the
        second stage's start grid stays as fine as ``initial_resolution`` cells over the
        first-stage box, which is what keeps thin parts.
    fill_last_stage : bool
        Adaptive two-stage mode: also interpolate the second stage's never-evaluated grid
        points from the coarser levels. Marching cubes reads only the evaluated corners of
        the surface cells, so the mesh is the same without it (tested); off saves three
        trilinear passes over the 128³ grid.

    Returns
    -------
    MeshResult
        Vertices (field frame), faces, number of field queries and timings.
        The mesh is empty when no grid point is below ``level``.

    Raises
    ------
    ValueError
        On an unknown mode, ``resolution < 2``, ``initial_resolution < 32`` in
        adaptive mode, or degenerate bounds.
    """
    if mode not in ("adaptive", "dense"):
        raise ValueError(f"mode must be 'adaptive' or 'dense', got {mode!r}")
    if resolution < 2:
        raise ValueError(f"resolution must be at least 2, got {resolution}")
    if mode == "adaptive" and initial_resolution < MIN_INITIAL_RESOLUTION:
        raise ValueError(
            f"initial_resolution must be at least {MIN_INITIAL_RESOLUTION} cells per axis "
            f"(coarser grids lose thin parts), got {initial_resolution}"
        )
    if lipschitz < 0:
        raise ValueError(f"lipschitz must be non-negative, got {lipschitz}")
    lo, hi = _validate_bounds(bounds)
    evaluate = _CountingField(field, chunk_size)
    timings = {"stage1": 0.0, "stage2": 0.0, "marching_cubes": 0.0, "components": 0.0}
    start = time.perf_counter()

    # Adaptive grids keep the paper's spacing and have initial_resolution · 2**k cells.
    num_levels = 0
    if mode == "adaptive":
        num_levels = max(0, math.ceil(math.log2((resolution - 1) / initial_resolution)))
    n_cells = initial_resolution << num_levels
    first_stride = 1 << num_levels

    def sample(
        box_lo: NDArray[np.float64], box_hi: NDArray[np.float64], stride: int,
        res: int = resolution, cells_per_axis: int = n_cells, fill: bool = True,
        trace_stride: int = 2,
    ) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.bool_] | None]:
        spacing = (box_hi - box_lo) / (res - 1)
        if mode == "dense":
            return _dense_grid(evaluate, box_lo, spacing, res), spacing, None
        values, cells = _adaptive_grid(
            evaluate, box_lo, spacing, cells_per_axis, stride, level, lipschitz, fill,
            trace_stride,
        )
        return values, spacing, cells

    # The mesh's own stage traces from stride-4 cells when only the largest component is
    # kept (see _adaptive_grid's trace_stride); the first of two stages keeps stride 2,
    # since its negative box reads every point's sign.
    last_trace = 4 if keep_largest else 2

    res1, n_cells1, stride1 = resolution, n_cells, first_stride
    if (mode == "adaptive" and two_stage and first_stage_resolution is not None
            and first_stage_resolution < resolution):
        res1 = max(int(first_stage_resolution), initial_resolution + 1)
        levels1 = max(0, math.ceil(math.log2((res1 - 1) / initial_resolution)))
        n_cells1, stride1 = initial_resolution << levels1, 1 << levels1
    # The thin-part reference spacing: the start grid of initial_resolution cells over the
    # first-stage box. The second stage's start grid is never coarser than it.
    coarse_spacing = stride1 * float(np.max(hi - lo)) / (res1 - 1)
    start1 = stride1
    if mode == "adaptive" and two_stage and first_stage_initial_resolution is not None:
        while (n_cells1 // (start1 * 2) >= first_stage_initial_resolution
               and n_cells1 % (start1 * 2) == 0):
            start1 *= 2
    values, spacing, cells = sample(lo, hi, start1, res1, n_cells1,
                                    trace_stride=2 if two_stage else last_trace)
    origin = lo
    timings["stage1"] = time.perf_counter() - start

    if two_stage:
        # Only the first stage's res1³ points count; the adaptive grid may run past hi.
        paper_grid = values[:res1, :res1, :res1]
        box = _negative_box(paper_grid, lo, spacing, level)
        if box is None:
            values = paper_grid
            cells = None
        else:
            stage2_start = time.perf_counter()
            origin = box[0]
            # The cube is smaller than the scene box, so its start grid may take
            # fewer cells and still be no coarser than the first stage's (32³ over
            # the scene), which is what keeps thin parts; at least 8 cells a side.
            cube_spacing = float(np.max(box[1] - box[0])) / (resolution - 1)
            stride = first_stride
            while stride * 2 * cube_spacing <= coarse_spacing and n_cells // (stride * 2) >= 8:
                stride *= 2
            values, spacing, cells = sample(box[0], box[1], stride, fill=fill_last_stage,
                                            trace_stride=last_trace)
            timings["stage2"] = time.perf_counter() - stage2_start

    mc_start = time.perf_counter()
    vertices, faces = _marching_cubes(values, origin, spacing, level, cells)
    timings["marching_cubes"] = time.perf_counter() - mc_start

    if keep_largest and len(faces):
        cc_start = time.perf_counter()
        vertices, faces = largest_component(vertices, faces)
        timings["components"] = time.perf_counter() - cc_start

    timings["field"] = evaluate.seconds
    timings["total"] = time.perf_counter() - start
    return MeshResult(
        vertices=np.ascontiguousarray(vertices, dtype=np.float32),
        faces=np.ascontiguousarray(faces, dtype=np.int32),
        num_queries=evaluate.num_queries,
        timings=timings,
    )


def torch_field(
    function: Callable[[Any], Any],
    device: str = "cpu",
    autocast_bf16: bool = False,
    output_index: int | None = None,
) -> Field:
    """Wrap a torch callable as a numpy field for :func:`extract_mesh`.

    Parameters
    ----------
    function : callable
        ``(n, 3)`` float32 tensor -> ``(n,)`` tensor, or ``(n, k)`` with
        ``output_index`` picking the column (e.g. 0 hand, 1 object SDF).
    device : str
        Device the points are moved to.
    autocast_bf16 : bool
        Run under CPU bfloat16 autocast (2.5–4× faster for the GF MLPs on CPU).
    output_index : int, optional
        Column of a multi-output field to return.

    Returns
    -------
    callable
        Numpy field; evaluation runs under ``torch.no_grad``.
    """
    import torch

    def evaluate(points: NDArray[np.float32]) -> NDArray[np.float32]:
        with torch.no_grad():
            tensor = torch.from_numpy(points).to(device)
            if autocast_bf16:
                with torch.autocast(device_type=tensor.device.type, dtype=torch.bfloat16):
                    out = function(tensor)
            else:
                out = function(tensor)
            if output_index is not None:
                out = out[..., output_index]
            return out.float().reshape(-1).cpu().numpy()

    return evaluate
