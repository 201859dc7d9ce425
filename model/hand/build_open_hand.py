"""Deterministic builder of the open (licence-free) right-hand asset.

The hand is designed as a union of analytic primitives (round cones for the
phalanges, rounded boxes for the palm), meshed once with marching cubes and
decimated to a ~1,600-vertex closed manifold. Everything MANO needs is then
derived from the same procedural description:

* ``weights`` (V, 16): smooth linear-blend-skinning weights from each vertex's
  soft assignment to palm / finger chains and its arc-length position along
  the chain, blended across every joint over about one finger radius;
* ``shapedirs`` (V, 3, 10): PCA over procedurally varied hands (length, palm
  breadth, per-finger length, thickness), scaled so ``betas ~ N(0, I)``;
* ``J_regressor`` (16, V): sparse-ish convex weights, fitted so that joints
  follow the surface over all shape variants;
* ``posedirs`` (V, 3, 135): pose-corrective offsets fitted, joint by joint,
  so that LBS of a flexed finger lands on the surface of the same primitives
  rigidly flexed (this keeps knuckles round and volume constant);
* ``hands_components`` / ``hands_mean``: PCA over sampled grasping poses;
* ``joint_axes`` / ``joint_limits``: per-joint flexion / abduction / twist.

Frame of the rest hand (metres): wrist joint at the origin, fingers along +x,
back of the hand towards +y (palm faces -y), thumb on the -z side.

Run ``python -m model.hand.build_open_hand`` (or ``graspfield hand build``) to
regenerate ``model/hand/assets/open_hand_right.npz``; the output is
bit-identical for the same code and numpy version.

The one step that is not reproducible is MeshLab's isotropic remeshing: its
output depends on the process's heap layout (the same binaries and the same
input gave 1,869 vertices in one virtual environment and 1,868 in another,
each reproducibly). Its output, the *design mesh* (float64 vertices before
projection, int32 faces, ~75 kB), is therefore pinned in
``model/hand/assets/open_hand_design_mesh.npz`` and every later step starts
from it. ``--remesh`` (``build(remesh=True)``) recomputes it with pymeshlab;
the tests check that a fresh remesh agrees with the pinned one in shape.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from model.hand import sdf_primitives as sp

ASSET_PATH = Path(__file__).parent / "assets" / "open_hand_right.npz"
DESIGN_MESH_PATH = Path(__file__).parent / "assets" / "open_hand_design_mesh.npz"
ASSET_VERSION = 1

# MANO chains: (first joint, name, part label). Joints a, a+1, a+2.
CHAINS: tuple[tuple[int, str, int], ...] = (
    (1, "index", 2),
    (4, "middle", 3),
    (7, "little", 5),
    (10, "ring", 4),
    (13, "thumb", 1),
)
PARENTS = np.array([-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14], dtype=np.int64)
PART_NAMES = ("palm", "thumb", "index", "middle", "ring", "little")
# Tip order follows the OpenPose keypoint order: thumb, index, middle, ring, little.
TIP_CHAIN_ORDER = (4, 0, 1, 3, 2)


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


@dataclass
class ShapeParams:
    """Procedural shape parameters (all dimensionless scale factors, 1 = mean hand)."""

    length: float = 1.0  # global hand length
    palm_breadth: float = 1.0
    palm_length: float = 1.0
    finger_length: np.ndarray = field(default_factory=lambda: np.ones(5))  # per chain
    thickness: float = 1.0
    thumb: float = 1.0


@dataclass
class Primitive:
    """One analytic primitive of the hand design."""

    kind: str  # "cone" or "box"
    chain: int  # -1 palm, else index into CHAINS (metacarpal heads belong to their finger)
    a: np.ndarray
    b: np.ndarray
    ra: float
    rb: float

    def sdf(self, p: np.ndarray) -> np.ndarray:
        if self.kind == "cone":
            return sp.round_cone(p, self.a, self.b, self.ra, self.rb)
        return sp.round_box(p, self.a, self.b, self.ra)


@dataclass
class Skeleton:
    """Rest-pose skeleton and primitives for one set of shape parameters."""

    joints: np.ndarray  # (16, 3)
    tips: np.ndarray  # (5, 3) tip sphere centres, chain order
    primitives: list[Primitive]
    palm_ids: list[int]  # palm boxes and wrist cap
    chain_ids: list[list[int]]  # phalanx primitive indices per chain
    metacarpal_ids: list[int]  # one metacarpal-head capsule per finger chain (shape: palm)
    knuckles: list[tuple[int, np.ndarray, float]]  # (chain, centre, radius)


# Mean-hand design numbers (metres).
_FINGERS = {
    # chain: (MCP xz, spread angle deg, (proximal, middle, distal) lengths, radii at MCP, PIP, DIP, tip)
    0: ((0.089, -0.027), -6.0, (0.040, 0.024, 0.018), (0.0098, 0.0090, 0.0083, 0.0078)),
    1: ((0.092, -0.005), 0.0, (0.043, 0.026, 0.018), (0.0100, 0.0092, 0.0085, 0.0079)),
    2: ((0.079, 0.037), 13.0, (0.033, 0.019, 0.016), (0.0087, 0.0081, 0.0078, 0.0075)),
    3: ((0.089, 0.0165), 6.0, (0.041, 0.025, 0.018), (0.0094, 0.0087, 0.0081, 0.0077)),
}
_THUMB_CMC = np.array([0.020, -0.009, -0.021])
_THUMB_DIRS = (_unit([0.72, -0.25, -0.62]), _unit([0.85, -0.16, -0.45]), _unit([0.92, -0.12, -0.30]))
_THUMB_LENGTHS = (0.046, 0.032, 0.019)
_THUMB_RADII = (0.0135, 0.0108, 0.0100, 0.0090)
JOINT_PALMAR_OFFSET = 0.5  # in finger radii


def make_skeleton(params: ShapeParams | None = None) -> Skeleton:
    """Joints, tips and primitives of the rest hand for ``params`` (metres)."""
    s = params or ShapeParams()
    L, B, T = s.length, s.palm_breadth, s.thickness
    joints = np.zeros((16, 3))
    tips = np.zeros((5, 3))
    prims: list[Primitive] = []
    chain_ids: list[list[int]] = [[] for _ in CHAINS]
    knuckles: list[tuple[int, np.ndarray, float]] = []

    # Palm: a distal and a proximal rounded box plus a wrist cap.
    pl = L * s.palm_length
    palm_ids = []
    prims.append(Primitive("box", -1, np.array([0.052 * pl, -0.002, 0.004 * B]),
                           np.array([0.024 * pl, 0.0125 * T, 0.042 * B]), 0.011 * T, 0.0))
    prims.append(Primitive("box", -1, np.array([0.022 * pl, -0.002, 0.003 * B]),
                           np.array([0.024 * pl, 0.0120 * T, 0.033 * B]), 0.011 * T, 0.0))
    prims.append(Primitive("cone", -1, np.array([-0.004 * L, -0.002, -0.020 * B]),
                           np.array([-0.004 * L, -0.002, 0.026 * B]), 0.0150 * T, 0.0150 * T))
    palm_ids.extend([0, 1, 2])
    metacarpal_ids = []

    for c, (mcp_xz, angle, lengths, radii) in _FINGERS.items():
        a = CHAINS[c][0]
        d = np.array([np.cos(np.radians(angle)), 0.0, np.sin(np.radians(angle))])
        p0 = np.array([mcp_xz[0] * pl, 0.0, mcp_xz[1] * B])
        # Metacarpal head: a capsule from inside the palm to the MCP joint, so the
        # cross-section around the MCP is finger-like and the finger flexes cleanly.
        base = np.array([0.045 * pl, -0.001, mcp_xz[1] * B * 0.9])
        metacarpal_ids.append(len(prims))
        prims.append(Primitive("cone", c, base, p0, radii[0] * T * 1.12, radii[0] * T * 1.04))
        pts = [p0]
        for seg in lengths:
            pts.append(pts[-1] + d * seg * L * s.finger_length[c])
        r = np.asarray(radii) * T
        # Flexion axes sit palmar of the tube axis, as in real joints: the back of
        # the finger then stretches while the palm side shortens, which keeps
        # the volume of a flexed finger.
        joints[a : a + 3] = np.asarray(pts[:3]) - JOINT_PALMAR_OFFSET * r[:3, None] * [0, 1, 0]
        tips[c] = pts[3]
        for k in range(3):
            chain_ids[c].append(len(prims))
            prims.append(Primitive("cone", c, pts[k], pts[k + 1], r[k], r[k + 1]))
        for k in (1, 2):
            knuckles.append((c, pts[k] + np.array([0.0, 0.0012 * T, 0.0]), r[k] * 0.98))

    # Thumb: metacarpal (thenar) + two phalanges, set in opposition.
    pts = [_THUMB_CMC * np.array([pl, 1.0, B])]
    for k, dk in enumerate(_THUMB_DIRS):
        pts.append(pts[-1] + dk * _THUMB_LENGTHS[k] * L * s.thumb)
    palmar = _unit([0.0, -0.65, 0.75])
    joints[13:16] = [pts[k] + JOINT_PALMAR_OFFSET * _THUMB_RADII[k] * T * palmar for k in range(3)]
    tips[4] = pts[3]
    r = np.asarray(_THUMB_RADII) * T
    for k in range(3):
        chain_ids[4].append(len(prims))
        prims.append(Primitive("cone", 4, pts[k], pts[k + 1], r[k], r[k + 1]))
    knuckles.append((4, pts[2] + _unit([0.1, 0.6, -0.4]) * 0.001, r[2] * 0.99))
    return Skeleton(joints, tips, prims, palm_ids, chain_ids, metacarpal_ids, knuckles)


def primitive_sdfs(sk: Skeleton, p: np.ndarray) -> np.ndarray:
    """SDF of every primitive at ``p``: (n_primitives, n)."""
    return np.stack([pr.sdf(p) for pr in sk.primitives])


def palm_sdf(sk: Skeleton, p: np.ndarray, prim: np.ndarray | None = None,
             metacarpals: bool = True) -> np.ndarray:
    """Smooth union of the palm primitives (optionally with the metacarpal heads)."""
    prim = primitive_sdfs(sk, p) if prim is None else prim
    d = sp.smooth_min(prim[0], prim[1], 0.02)
    d = sp.smooth_min(d, prim[2], 0.015)
    if metacarpals:
        for i in sk.metacarpal_ids:
            d = sp.smooth_min(d, prim[i], 0.010)
    return d


def chain_sdf(sk: Skeleton, c: int, p: np.ndarray, prim: np.ndarray | None = None,
              metacarpal: bool = False) -> np.ndarray:
    """Union of one finger chain's primitives (with knuckle bulges)."""
    prim = primitive_sdfs(sk, p) if prim is None else prim
    ids = list(sk.chain_ids[c])
    if metacarpal and c < len(sk.metacarpal_ids):
        ids.append(sk.metacarpal_ids[c])
    d = np.min(prim[ids], axis=0)
    for kc, centre, radius in sk.knuckles:
        if kc == c:
            d = sp.smooth_min(d, sp.sphere(p, centre, radius), 0.004)
    return d


def hand_sdf(sk: Skeleton, p: np.ndarray) -> np.ndarray:
    """Signed distance (metres, approximately exact near the surface) of the hand design."""
    prim = primitive_sdfs(sk, p)
    palm = palm_sdf(sk, p, prim)
    out = np.full(len(p), np.inf)
    for c in range(len(CHAINS)):
        k = 0.012 if c == 4 else 0.007
        out = np.minimum(out, sp.smooth_min(palm, chain_sdf(sk, c, p, prim), k))
    return out


def mesh_design(sk: Skeleton, spacing: float = 0.0011, edge_length: float = 0.0052):
    """Marching cubes of the design SDF and isotropic remeshing (not yet projected).

    Isotropic remeshing (MeshLab, via ``pymeshlab``, a build-time-only
    dependency) gives near-equilateral triangles of ``edge_length`` metres, so
    skinning, SDF queries and contact tests behave uniformly over the hand.

    Returns
    -------
    vertices : (V, 3) float64, metres, near (not on) the design surface
    faces : (F, 3) int64
    """
    import pymeshlab
    from skimage.measure import marching_cubes

    lo = np.min([np.minimum(pr.a, pr.b) if pr.kind == "cone" else pr.a - pr.b
                 for pr in sk.primitives], axis=0) - 0.025
    hi = np.max([np.maximum(pr.a, pr.b) if pr.kind == "cone" else pr.a + pr.b
                 for pr in sk.primitives], axis=0) + 0.025
    axes = [np.arange(lo[i], hi[i] + spacing, spacing) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    values = np.concatenate([hand_sdf(sk, chunk) for chunk in np.array_split(grid, 16)])
    values = values.reshape(len(axes[0]), len(axes[1]), len(axes[2]))
    verts, faces, _, _ = marching_cubes(values, level=0.0, spacing=(spacing,) * 3)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(verts + lo, faces.astype(np.int32)))
    ms.meshing_isotropic_explicit_remeshing(iterations=12,
                                            targetlen=pymeshlab.PureValue(edge_length),
                                            featuredeg=60)
    mesh = ms.current_mesh()
    return (np.asarray(mesh.vertex_matrix(), dtype=np.float64),
            np.asarray(mesh.face_matrix(), dtype=np.int64))


def design_mesh(sk: Skeleton, remesh: bool = False,
                path: Path = DESIGN_MESH_PATH) -> tuple[np.ndarray, np.ndarray]:
    """The rest mesh on the design surface: pinned remesh output, projected.

    Parameters
    ----------
    sk : the rest skeleton (its SDF is the surface the vertices are projected to).
    remesh : recompute the remeshed topology with pymeshlab (and write it to
        ``path``) instead of reading the pinned one. The result can differ from
        the pinned mesh by a vertex or two (see the module docstring).
    path : the pinned design mesh (``.npz`` with ``vertices`` (V, 3) float64
        metres and ``faces`` (F, 3) int32).

    Returns
    -------
    vertices : (V, 3) float64, metres, on the zero level set of the design SDF
    faces : (F, 3) int64
    """
    if remesh:
        v0, f = mesh_design(sk)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, vertices=v0, faces=f.astype(np.int32))
    else:
        with np.load(path, allow_pickle=False) as data:
            v0 = np.asarray(data["vertices"], dtype=np.float64)
            f = np.asarray(data["faces"], dtype=np.int64)
    return _project_to_surface(sk, v0, 3), f


def _project_to_surface(sk: Skeleton, v: np.ndarray, iterations: int = 4) -> np.ndarray:
    """Newton-project points onto the zero level set of the design SDF."""
    eps = 1e-5
    for _ in range(iterations):
        d = hand_sdf(sk, v)
        grad = np.stack([(hand_sdf(sk, v + eps * e) - hand_sdf(sk, v - eps * e)) / (2 * eps)
                         for e in np.eye(3)], axis=1)
        g2 = np.maximum(np.einsum("ij,ij->i", grad, grad), 1e-8)
        v = v - (d / g2)[:, None] * grad
    return v


# --------------------------------------------------------------------------- skinning
# Blend half-widths (metres) across each chain's three joints.
# About 1.1 finger radii: wide enough that a 90-degree bend of the zone (see
# ``bend_target``) has its centre of curvature outside the finger.
_BLEND_RADII = 0.95


def _blend_widths(c: int) -> tuple[float, float, float]:
    radii = _THUMB_RADII if c == 4 else _FINGERS[c][3]
    return tuple(_BLEND_RADII * r for r in radii[:3])  # type: ignore[return-value]


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _chain_arc(sk: Skeleton, c: int, p: np.ndarray) -> np.ndarray:
    """Arc-length coordinate (metres) of each point along chain ``c`` (0 at its first joint)."""
    a = CHAINS[c][0]
    pts = [sk.joints[a], sk.joints[a + 1], sk.joints[a + 2], sk.tips[c]]
    back = pts[0] - 0.04 * _unit(pts[1] - pts[0])
    poly = [back, *pts]
    offsets = [-0.04]
    for k in range(1, len(poly) - 1):
        offsets.append(offsets[-1] + np.linalg.norm(poly[k] - poly[k - 1]))
    best_d = np.full(len(p), np.inf)
    best_u = np.zeros(len(p))
    for k in range(len(poly) - 1):
        seg = poly[k + 1] - poly[k]
        length = np.linalg.norm(seg)
        t = np.clip((p - poly[k]) @ seg / length**2, 0.0, 1.0)
        d = np.linalg.norm(p - (poly[k] + t[:, None] * seg), axis=1)
        better = d < best_d
        best_d[better] = d[better]
        best_u[better] = offsets[k] + t[better] * length
    return best_u


def skinning_weights(sk: Skeleton, v: np.ndarray, faces: np.ndarray, tau: float = 0.0025,
                     smoothing: int = 4) -> np.ndarray:
    """Smooth LBS weights (V, 16), rows summing to one.

    Each vertex is softly assigned to the palm or a finger chain (softmax of
    minus the distance to each part's primitives, temperature ``tau`` metres);
    along a chain, weights hand over from one joint to the next with a
    smoothstep over about one finger radius; a few rounds of mesh Laplacian
    smoothing remove any remaining kinks.
    """
    prim = primitive_sdfs(sk, v)
    dist = [palm_sdf(sk, v, prim, metacarpals=False)]
    dist += [chain_sdf(sk, c, v, prim, metacarpal=True) for c in range(len(CHAINS))]
    logits = -np.stack(dist, axis=1) / tau
    logits -= logits.max(axis=1, keepdims=True)
    assign = np.exp(logits)
    assign /= assign.sum(axis=1, keepdims=True)
    w = np.zeros((len(v), 16))
    w[:, 0] += assign[:, 0]
    for c, (a, _, _) in enumerate(CHAINS):
        u = _chain_arc(sk, c, v)
        knots = [0.0]
        for k in range(2):
            knots.append(knots[-1] + np.linalg.norm(sk.joints[a + k + 1] - sk.joints[a + k]))
        widths = _blend_widths(c)
        steps = [_smoothstep((u - knots[k] + widths[k]) / (2 * widths[k])) for k in range(3)]
        chain_w = [1 - steps[0], steps[0] - steps[1], steps[1] - steps[2], steps[2]]
        w[:, 0] += assign[:, c + 1] * chain_w[0]
        for k in range(3):
            w[:, a + k] += assign[:, c + 1] * chain_w[k + 1]
    nbrs = _vertex_neighbours(len(v), faces)
    for _ in range(smoothing):
        w = 0.5 * w + 0.5 * np.stack([w[n].mean(axis=0) for n in nbrs])
    return w / w.sum(axis=1, keepdims=True)


def _vertex_neighbours(n: int, faces: np.ndarray) -> list[np.ndarray]:
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = np.concatenate([edges, edges[:, ::-1]])
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    edges = np.unique(edges[order], axis=0)
    split = np.searchsorted(edges[:, 0], np.arange(n + 1))
    return [edges[split[i] : split[i + 1], 1] for i in range(n)]


def part_labels(weights: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """6-way part label per vertex (argmax of summed chain weights) and per face (majority)."""
    scores = np.zeros((len(weights), 6))
    scores[:, 0] = weights[:, 0]
    for a, _, part in CHAINS:
        scores[:, part] = weights[:, a : a + 3].sum(axis=1)
    vparts = scores.argmax(axis=1).astype(np.int64)
    fp = vparts[faces]
    face_parts = np.where(fp[:, 1] == fp[:, 2], fp[:, 1], fp[:, 0])
    return vparts, face_parts.astype(np.int64)


# --------------------------------------------------------------------------- joints
def joint_axes(sk: Skeleton) -> np.ndarray:
    """Per-joint anatomical axes (15, 3, 3): rows are flexion, abduction, twist (rest frame).

    A positive rotation about the flexion axis curls the segment towards the palm
    (for the thumb: across the palm, towards the little finger).
    """
    axes = np.zeros((15, 3, 3))
    for c, (a, _, _) in enumerate(CHAINS):
        pts = [sk.joints[a], sk.joints[a + 1], sk.joints[a + 2], sk.tips[c]]
        for k in range(3):
            t = _unit(pts[k + 1] - pts[k])
            if c == 4:
                towards = _unit([0.0, -0.65, 0.75])  # palmar and ulnar: opposition
                n = -(towards - (towards @ t) * t)
            else:
                n = np.array([0.0, 1.0, 0.0])
            n = _unit(n - (n @ t) * t)
            f = _unit(np.cross(n, t))
            axes[a + k - 1] = np.stack([f, np.cross(t, f), t])
    return axes


def joint_limits() -> np.ndarray:
    """Anatomical limits (15, 3, 2) in radians: (flexion, abduction, twist) x (min, max)."""
    mcp = [(-0.35, 1.65), (-0.35, 0.35), (-0.20, 0.20)]
    pip = [(-0.10, 1.90), (-0.08, 0.08), (-0.12, 0.12)]
    dip = [(-0.20, 1.60), (-0.06, 0.06), (-0.10, 0.10)]
    thumb = [
        [(-0.50, 1.10), (-0.70, 0.70), (-0.60, 0.60)],
        [(-0.25, 1.10), (-0.25, 0.25), (-0.30, 0.30)],
        [(-0.35, 1.60), (-0.08, 0.08), (-0.12, 0.12)],
    ]
    limits = [mcp, pip, dip] * 4 + thumb
    return np.asarray(limits, dtype=np.float64)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def bent_skeleton(sk: Skeleton, joint: int, rot: np.ndarray) -> Skeleton:
    """The design with every primitive below ``joint`` rigidly rotated about it."""
    chain = next(c for c, (a, _, _) in enumerate(CHAINS) if a <= joint < a + 3)
    first = joint - CHAINS[chain][0]
    centre = sk.joints[joint]

    def move(x: np.ndarray) -> np.ndarray:
        return centre + rot @ (x - centre)

    prims = list(sk.primitives)
    for k, pid in enumerate(sk.chain_ids[chain]):
        if k >= first:
            pr = prims[pid]
            prims[pid] = Primitive(pr.kind, pr.chain, move(pr.a), move(pr.b), pr.ra, pr.rb)
    knuckles = []
    for kc, cen, rad in sk.knuckles:
        # knuckle k (1 or 2 in chain) sits at joint a+k; it moves if that joint is below ``joint``
        idx = int(np.argmin(np.linalg.norm(sk.joints - cen, axis=1)))
        knuckles.append((kc, move(cen) if kc == chain and idx >= joint else cen, rad))
    joints = sk.joints.copy()
    a = CHAINS[chain][0]
    for j in range(joint, a + 3):
        joints[j] = move(joints[j])
    tips = sk.tips.copy()
    tips[chain] = move(tips[chain])
    return Skeleton(joints, tips, prims, sk.palm_ids, sk.chain_ids, sk.metacarpal_ids,
                    knuckles)


def _project(sk: Skeleton, v: np.ndarray, iterations: int = 5) -> np.ndarray:
    return _project_to_surface(sk, v, iterations)


# --------------------------------------------------------------------------- shape space
def sample_shape_params(rng: np.random.Generator) -> ShapeParams:
    """Procedural variation of a hand (population-like spreads, clipped at 3 sigma)."""

    def g(sigma: float, size: int | None = None) -> np.ndarray | float:
        x = np.clip(rng.standard_normal(size), -3, 3)
        return 1.0 + sigma * x

    return ShapeParams(length=float(g(0.06)), palm_breadth=float(g(0.045)),
                       palm_length=float(g(0.035)), finger_length=np.asarray(g(0.04, 5)),
                       thickness=float(g(0.06)), thumb=float(g(0.04)))


def map_to_variant(rest: Skeleton, var: Skeleton, v: np.ndarray, tau: float = 0.002) -> np.ndarray:
    """Carry rest-template vertices onto a shape variant, keeping correspondence.

    Each vertex is expressed in the local coordinates of the primitives it is
    near (position along the axis, radial offset scaled by the local radius,
    or box coordinates scaled by the half extents), re-synthesised in the
    variant, blended, and projected onto the variant's surface.
    """
    prim = primitive_sdfs(rest, v)
    logits = -prim / tau
    logits -= logits.max(axis=0, keepdims=True)
    assign = np.exp(logits)
    assign /= assign.sum(axis=0, keepdims=True)
    out = np.zeros_like(v)
    for k, (pr, pv) in enumerate(zip(rest.primitives, var.primitives, strict=True)):
        if pr.kind == "box":
            mapped = pv.a + (v - pr.a) * (pv.b / pr.b)
        else:
            seg, segv = pr.b - pr.a, pv.b - pv.a
            t = np.clip((v - pr.a) @ seg / (seg @ seg), 0.0, 1.0)
            radial = v - pr.a - t[:, None] * seg
            r0 = pr.ra + (pr.rb - pr.ra) * t
            r1 = pv.ra + (pv.rb - pv.ra) * t
            mapped = pv.a + t[:, None] * segv + radial * (r1 / r0)[:, None]
        out += assign[k][:, None] * mapped
    return _project(var, out)


def fit_joint_regressor(variants_v: np.ndarray, variants_j: np.ndarray, rest_v: np.ndarray,
                        rest_j: np.ndarray, radius: float = 0.016, ridge: float = 1e-4) -> np.ndarray:
    """Convex-ish joint regressor (16, V) fitted over shape variants.

    For each joint only vertices within ``radius`` of it (rest pose) take part;
    weights sum to one (so the regressor is translation-equivariant) and are
    ridge-regularised towards uniform.
    """
    n_v = rest_v.shape[0]
    reg = np.zeros((16, n_v))
    for j in range(16):
        near = np.where(np.linalg.norm(rest_v - rest_j[j], axis=1) < radius)[0]
        if len(near) < 8:
            near = np.argsort(np.linalg.norm(rest_v - rest_j[j], axis=1))[:24]
        x = variants_v[:, near, :]  # (K, n, 3)
        y = variants_j[:, j, :]  # (K, 3)
        a = np.transpose(x, (0, 2, 1)).reshape(-1, len(near))  # (3K, n)
        b = y.reshape(-1)
        # Minimise |a w - b|^2 + ridge |w - 1/n|^2 subject to sum(w) = 1 (KKT system).
        n = len(near)
        kkt = np.zeros((n + 1, n + 1))
        kkt[:n, :n] = a.T @ a + ridge * np.eye(n)
        kkt[:n, n] = 1.0
        kkt[n, :n] = 1.0
        rhs = np.concatenate([a.T @ b + ridge / n, [1.0]])
        reg[j, near] = np.linalg.solve(kkt, rhs)[:n]
    return reg


# --------------------------------------------------------------------------- poses
def sample_grasp_poses(axes: np.ndarray, limits: np.ndarray, n: int,
                       rng: np.random.Generator) -> np.ndarray:
    """Plausible grasping poses (n, 45) as axis-angle in rest-frame axes.

    Fingers curl with correlated MCP/PIP/DIP flexion (DIP ~ 2/3 PIP), small
    abduction and twist; the thumb opposes by an amount drawn per sample.
    Components are clipped to the joint limits.
    """
    comps = np.zeros((n, 15, 3))
    curl = rng.beta(1.6, 1.6, size=(n, 1)) * 0.8 + 0.2 * rng.random((n, 4))
    for c in range(4):
        a = CHAINS[c][0] - 1
        comps[:, a, 0] = curl[:, c] * 1.25 + 0.15 * rng.standard_normal(n)
        comps[:, a + 1, 0] = curl[:, c] * 1.45 + 0.15 * rng.standard_normal(n)
        comps[:, a + 2, 0] = comps[:, a + 1, 0] * 0.66 + 0.08 * rng.standard_normal(n)
        comps[:, a : a + 3, 1] = 0.08 * rng.standard_normal((n, 3)) * [[2.0, 0.5, 0.5]]
        comps[:, a : a + 3, 2] = 0.04 * rng.standard_normal((n, 3))
    opp = rng.random(n)
    comps[:, 12, 0] = 0.9 * opp + 0.12 * rng.standard_normal(n)
    comps[:, 12, 1] = 0.35 * rng.standard_normal(n)
    comps[:, 12, 2] = 0.30 * opp + 0.1 * rng.standard_normal(n)
    comps[:, 13, 0] = 0.45 * opp + 0.15 * rng.standard_normal(n)
    comps[:, 14, 0] = 1.2 * rng.random(n)
    comps = np.clip(comps, limits[None, :, :, 0], limits[None, :, :, 1])
    return np.einsum("jki,njk->nji", axes, comps).reshape(n, 45)


def pose_pca(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MANO-style pose PCA: ``hands_components`` (45, 45) rows = components, ``hands_mean`` (45,)."""
    mean = poses.mean(axis=0)
    _, _, vt = np.linalg.svd(poses - mean, full_matrices=False)
    # Deterministic sign: largest-magnitude entry of each component positive.
    signs = np.sign(vt[np.arange(len(vt)), np.abs(vt).argmax(axis=1)])
    return vt * signs[:, None], mean


# --------------------------------------------------------------------------- correctives
def bend_target(v: np.ndarray, centre: np.ndarray, axes: np.ndarray, theta: float,
                half_width: float) -> np.ndarray:
    """Volume-preserving bend of points about a joint (Barr's bend deformer).

    Points within ``half_width`` of the joint along the bone bend on circular
    arcs whose centre of curvature lies ``2 * half_width / theta`` inside the
    bend (outside the finger for the widths used), so the map is injective
    and preserves volume; points beyond the zone follow the rigid rotation
    about ``centre`` that LBS applies, via a smoothly blended translation.

    Parameters
    ----------
    v : (n, 3) rest points, metres
    centre : (3,) joint location
    axes : (3, 3) rows flexion axis f, dorsal axis a, bone axis t
    theta : flexion angle, radians (non-zero)
    half_width : metres
    """
    f, a, t = axes
    d = -a if theta > 0 else a  # inside of the bend
    th = abs(theta)
    w = half_width
    rel = v - centre
    u, y, x = rel @ t, rel @ d, rel @ f
    radius = 2 * w / th
    phi = th * np.clip((u + w) / (2 * w), 0.0, 1.0)
    c = centre - w * t + radius * d
    bent_d = np.cos(phi)[:, None] * d - np.sin(phi)[:, None] * t  # R_phi d
    bent_t = np.cos(phi)[:, None] * t + np.sin(phi)[:, None] * d  # R_phi t
    out = c - (radius - y)[:, None] * bent_d + x[:, None] * f
    out += np.minimum(u + w, 0.0)[:, None] * t + np.maximum(u - w, 0.0)[:, None] * bent_t
    r_t = np.cos(th) * t + np.sin(th) * d
    r_d = np.cos(th) * d - np.sin(th) * t
    shift = w * (t + r_t) + radius * (r_d - d)  # rigid-about-centre minus arc end
    out += _smoothstep((u + w) / (2 * w))[:, None] * shift
    return out


def fit_posedirs(sk: Skeleton, arrays: dict[str, np.ndarray], axes: np.ndarray,
                 angles: tuple[float, ...] = (np.pi / 4, np.pi / 2)) -> np.ndarray:
    """Pose correctives (V, 3, 135), joint by joint, from flexion bends.

    For each joint and flexion angle the target mesh is the rest mesh bent by
    :func:`bend_target` (finger vertices near the joint only); the rest-frame
    offsets that turn the LBS result into it are solved for exactly in MANO's
    linear ``(R - I)`` form. With two angles the fit is exact at both.
    """
    import torch

    from model.hand.lbs import lbs

    t = {k: torch.as_tensor(arrays[k], dtype=torch.float64) for k in
         ("v_template", "shapedirs", "J_regressor", "weights")}
    parents = torch.as_tensor(PARENTS)
    v = arrays["v_template"]
    n_v = v.shape[0]
    posedirs = np.zeros((135, n_v * 3))
    zeros_p = torch.zeros(135, n_v * 3, dtype=torch.float64)
    rest_j = arrays["J_regressor"] @ v
    weights = arrays["weights"]
    for j in range(1, 16):
        chain = next(c for c, (a, _, _) in enumerate(CHAINS) if a <= j < a + 3)
        a0 = CHAINS[chain][0]
        radius = (_THUMB_RADII if chain == 4 else _FINGERS[chain][3])[j - a0]
        half_width = _BLEND_RADII * radius
        # The thumb's CMC sits inside the palm: only thumb-chain skin follows its
        # bend (not the palm), and it is fitted within its anatomical range.
        chain_cols = [a0, a0 + 1, a0 + 2] if j == 13 else [0, a0, a0 + 1, a0 + 2]
        chain_w = weights[:, chain_cols].sum(axis=1)
        joint_angles = angles
        if j == 13:
            top = float(joint_limits()[12, 0, 1])
            joint_angles = (top / 2, top)
        rel = v - rest_j[j]
        radial = np.linalg.norm(rel - np.outer(rel @ axes[j - 1, 2], axes[j - 1, 2]), axis=1)
        # How much of the bend each vertex follows: all of it on the finger, a
        # share of it on webs shared with a neighbour, none far from the bone.
        u = rel @ axes[j - 1, 2]
        share = (chain_w**2 * (1 - _smoothstep((radial - 1.4 * radius) / (0.8 * radius)))
                 * _smoothstep((u + half_width + 0.008) / 0.008))
        feats, offs = [], []
        for ang in joint_angles:
            rot = _rotation(axes[j - 1, 0], ang)
            pose = np.zeros(48)
            pose[3 * j : 3 * j + 3] = axes[j - 1, 0] * ang
            verts, _, transforms = lbs(torch.zeros(1, 10, dtype=torch.float64),
                                       torch.as_tensor(pose[None]), t["v_template"],
                                       t["shapedirs"], zeros_p, t["J_regressor"], parents,
                                       t["weights"])
            v_lbs = verts[0].numpy()
            bent = bend_target(v, rest_j[j], axes[j - 1], ang, half_width)
            target = v_lbs + share[:, None] * (bent - v_lbs)
            blended = np.einsum("vj,jik->vik", weights, transforms[0, :, :3, :3].numpy())
            rest_delta = np.linalg.solve(blended, (target - v_lbs)[:, :, None])[:, :, 0]
            feats.append((rot - np.eye(3)).reshape(-1))
            offs.append(rest_delta.reshape(-1))
        coef, *_ = np.linalg.lstsq(np.asarray(feats), np.asarray(offs), rcond=None)
        posedirs[9 * (j - 1) : 9 * j] = coef
    return posedirs.reshape(135, n_v, 3).transpose(1, 2, 0)


def _subtree(j: int) -> list[int]:
    out = [j]
    for k in range(j + 1, 16):
        if PARENTS[k] in out:
            out.append(k)
    return out


# --------------------------------------------------------------------------- assembly
def tip_vertices(v: np.ndarray, vparts: np.ndarray, sk: Skeleton) -> np.ndarray:
    """Fingertip vertex ids (5,), OpenPose order (thumb, index, middle, ring, little)."""
    ids = []
    for c in TIP_CHAIN_ORDER:
        a, _, part = CHAINS[c]
        d = _unit(sk.tips[c] - sk.joints[a + 2])
        cand = np.where(vparts == part)[0]
        ids.append(int(cand[np.argmax(v[cand] @ d)]))
    return np.asarray(ids, dtype=np.int64)


def build(seed: int = 0, n_variants: int = 160, n_poses: int = 4000,
          remesh: bool = False) -> dict[str, np.ndarray]:
    """Build every array of the open hand asset (MANO keys plus project extras).

    ``remesh=True`` recomputes (and re-pins) the design mesh with pymeshlab;
    by default the pinned one is used, which makes the build bit-identical.
    """
    rng = np.random.default_rng(seed)
    sk = make_skeleton()
    v, f = design_mesh(sk, remesh=remesh)
    weights = skinning_weights(sk, v, f)
    vparts, fparts = part_labels(weights, f)

    variant_v, variant_j = [], []
    for _ in range(n_variants):
        var = make_skeleton(sample_shape_params(rng))
        variant_v.append(map_to_variant(sk, var, v))
        variant_j.append(var.joints)
    variant_v_arr, variant_j_arr = np.asarray(variant_v), np.asarray(variant_j)
    j_reg = fit_joint_regressor(variant_v_arr, variant_j_arr, v, sk.joints)

    offsets = (variant_v_arr - v[None]).reshape(n_variants, -1)
    _, svals, vt = np.linalg.svd(offsets, full_matrices=False)
    signs = np.sign(vt[np.arange(10), np.abs(vt[:10]).argmax(axis=1)])
    sigma = svals[:10] / np.sqrt(n_variants)
    shapedirs = (vt[:10] * (signs * sigma)[:, None]).T.reshape(-1, 3, 10)

    axes = joint_axes(sk)
    limits = joint_limits()
    poses = sample_grasp_poses(axes, limits, n_poses, rng)
    components, mean = pose_pca(poses)

    arrays: dict[str, np.ndarray] = {
        "v_template": v,
        "f": f.astype(np.int64),
        "weights": weights,
        "shapedirs": shapedirs,
        "J_regressor": j_reg,
        "kintree_table": np.stack([np.where(PARENTS < 0, 4294967295, PARENTS), np.arange(16)]),
        "hands_components": components,
        "hands_mean": mean,
    }
    arrays["posedirs"] = fit_posedirs(sk, arrays, axes)
    arrays.update({
        "vertex_parts": vparts,
        "face_parts": fparts,
        "tip_vertex_ids": tip_vertices(v, vparts, sk),
        "joint_axes": axes,
        "joint_limits": limits,
        "asset_version": np.asarray(ASSET_VERSION),
    })
    return {k: (np.asarray(a, dtype=np.float32) if np.asarray(a).dtype == np.float64 else a)
            for k, a in arrays.items()}


def main(out: Path = ASSET_PATH, seed: int = 0, remesh: bool = False) -> Path:
    """Build the asset and write it as an ``.npz`` (no pickled objects)."""
    arrays = build(seed, remesh=remesh)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **arrays)
    return out


if __name__ == "__main__":
    import sys

    main(remesh="--remesh" in sys.argv[1:])
