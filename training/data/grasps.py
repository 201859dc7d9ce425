"""GraspIt-like grasp synthesis on the open hand, batched in torch.

For one object mesh, candidate grasps are initialised around the object
(approach from a surface point along its normal, random spin about it, a
pre-shape per grasp type) and closed by minimising, with the shared energies
of :mod:`model.pipeline.energy`:

* contact attraction of the grasp type's contact zones (fingertip pads,
  inner phalanges, palm) to the object surface, slightly inside it so the
  simulated contacts carry friction;
* penetration of every hand vertex into the object (object SDF on a fine
  grid, trilinear, differentiable);
* joint limits, the grasping-pose prior, the shape prior, and a finger
  self-collision proxy.

Grasp types: ``power`` (wrap: all finger zones + palm), precision ``pinch``
(thumb + index tips), ``tripod`` (thumb, index, middle tips), ``quadpod``
(+ ring tip) and ``lateral`` (thumb tip against the side of the index).
The candidates are then scored exactly with :mod:`model.metrics` by the
dataset builder (contact, depth, volume, simulation) and filtered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from model.geometry.sdf import SDFGrid
from model.geometry.transforms import matrix_to_axis_angle
from model.hand import HandModel
from model.pipeline import energy as E

GRASP_TYPES: tuple[str, ...] = ("power", "pinch", "tripod", "lateral", "quadpod")
PRECISION_TYPES = frozenset({"pinch", "tripod", "lateral", "quadpod"})
DEFAULT_MIX: dict[str, float] = {"power": 0.42, "tripod": 0.25, "quadpod": 0.18, "pinch": 0.08,
                                 "lateral": 0.07}
# MANO chains: first joint of index, middle, little, ring, thumb.
_CHAIN_FIRST = {"index": 1, "middle": 4, "little": 7, "ring": 10, "thumb": 13}
_FINGERS = ("thumb", "index", "middle", "ring", "little")


@dataclass
class SynthesisConfig:
    """Knobs of the optimiser (units: metres, radians)."""

    steps: int = 120
    sdf_spacing_m: float = 0.0025
    sdf_padding_m: float = 0.025
    contact_target_m: float = 0.0003  # zones aim just outside the surface
    w_contact: float = 1.0
    w_penetration: float = 100.0
    # The optimisation skins the contact-zone vertices and every k-th other vertex (weight
    # k in the penetration sum, so it estimates the full-mesh sum); 1 = every vertex.
    # Skinning, its gradient and the SDF lookups scale with the vertices read.
    penetration_stride: int = 5
    w_limits: float = 0.02
    w_prior: float = 2e-6
    w_shape: float = 1e-6
    w_self: float = 1.0
    w_capsule: float = 100.0
    lr_orient: float = 0.008
    lr_transl: float = 0.0015
    lr_pose: float = 0.03
    lr_betas: float = 0.01
    beta_sigma: float = 0.8
    squeeze_step_rad: float = 0.02  # adaptive squeeze: flexion added per round ...
    squeeze_rounds: int = 16  # ... for at most this many rounds ...
    squeeze_reach_m: float = 0.02  # ... to every finger closer than this ...
    squeeze_depth_m: float = 0.0015  # ... until it presses this deep
    halving_per_type: bool = True  # successive halving keeps the better half of each grasp type


@dataclass
class GraspCandidates:
    """A batch of optimised grasps for one object (object frame, metres).

    Attributes
    ----------
    global_orient, hand_pose, betas, transl : (B, 3), (B, 45), (B, 10), (B, 3) float32
    vertices : (B, V, 3) float32 hand vertices
    joints : (B, 21, 3) float32 OpenPose-order keypoints
    grasp_type : (B,) int, index into ``GRASP_TYPES``
    max_penetration_m : (B,) float, deepest vertex penetration on the SDF grid (>= 0)
    zone_distance_m : (B,) float, worst distance of a contact zone to the surface
    """

    global_orient: np.ndarray
    hand_pose: np.ndarray
    betas: np.ndarray
    transl: np.ndarray
    vertices: np.ndarray
    joints: np.ndarray
    grasp_type: np.ndarray
    max_penetration_m: np.ndarray
    zone_distance_m: np.ndarray

    def __len__(self) -> int:
        return len(self.grasp_type)


class GraspSynthesizer:
    """Batched grasp synthesis for one hand model (see module docstring)."""

    def __init__(self, hand: HandModel, config: SynthesisConfig | None = None) -> None:
        if hand.joint_axes is None or hand.joint_limits is None:
            raise ValueError("grasp synthesis needs a hand model with joint_axes/joint_limits "
                             "(the bundled open hand has them)")
        self.hand = hand
        self.cfg = config or SynthesisConfig()
        self.axes = torch.as_tensor(hand.joint_axes, dtype=torch.float32)
        self.limits = torch.as_tensor(hand.joint_limits, dtype=torch.float32)
        self.zones = self._contact_zones()
        rest = hand().vertices[0].detach().numpy()
        self.palm_point = rest[self.zones["palm"].numpy()].mean(axis=0)
        # Keypoint pairs of different fingers (PIP, DIP, tip of each finger).
        self.capsule_a, self.capsule_b, self.capsule_r = E.hand_capsules(hand)
        kp = {f: [4 * i + 2, 4 * i + 3, 4 * i + 4] for i, f in enumerate(_FINGERS)}
        pairs = [(a, b) for i, f in enumerate(_FINGERS) for g in _FINGERS[i + 1:]
                 for a in kp[f] for b in kp[g]]
        self.self_pairs = torch.as_tensor(pairs, dtype=torch.int64)
        # Zones as a padded (Z, L) vertex table and the zones each grasp type closes on
        # (T, Z): one batched soft-min over B x Z x L serves every type in a batch.
        self.zone_names = sorted(self.zones)
        longest = max(len(v) for v in self.zones.values())
        self.zone_table = torch.zeros(len(self.zone_names), longest, dtype=torch.int64)
        self.zone_valid = torch.zeros(len(self.zone_names), longest, dtype=torch.bool)
        for z, name in enumerate(self.zone_names):
            self.zone_table[z, : len(self.zones[name])] = self.zones[name]
            self.zone_valid[z, : len(self.zones[name])] = True
        self.type_zones = torch.as_tensor(
            [[name in self.zones_for(t) for name in self.zone_names] for t in GRASP_TYPES])
        # The optimisation's hand: zone vertices and a 1/k sample of the rest (see
        # SynthesisConfig.penetration_stride); zone_rows indexes its vertices.
        stride = max(1, int(self.cfg.penetration_stride))
        zone_ids = np.unique(self.zone_table[self.zone_valid].numpy())
        others = np.setdiff1d(np.arange(hand.num_vertices), zone_ids)[::stride]
        self.opt_hand = hand.subset(np.union1d(zone_ids, others))
        self.zone_rows = torch.as_tensor(self.opt_hand.rows(self.zone_table.numpy().ravel())
                                         ).reshape(self.zone_table.shape)
        # The soft-min runs per group of zones of similar length (the palm has 168
        # vertices, the other zones 11-37): the padded (Z, 168) table was 5.6x the
        # vertices it holds, and its logsumexp a tenth of a synthesis step.
        # Each group: (optimisation-hand rows, full-hand rows, valid mask), all (Zg, Lg).
        lengths = self.zone_valid.sum(dim=1)
        long_zone = lengths > 64
        groups = [(torch.nonzero(g).flatten(), int(lengths[g].max()))
                  for g in (~long_zone, long_zone) if bool(g.any())]
        self._zone_groups = [(self.zone_rows[z, :n], self.zone_table[z, :n], self.zone_valid[z, :n])
                             for z, n in groups]
        self._zone_order = torch.argsort(torch.cat([z for z, _ in groups]))
        is_other = ~np.isin(self.opt_hand.vertex_ids, zone_ids)
        self.penetration_weight = torch.as_tensor(np.where(is_other, float(stride), 1.0),
                                                  dtype=torch.float32)

    # ------------------------------------------------------------------ proxies
    def _capsule_energy(self, points: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
        """:func:`energy.capsule_penetration` of object points in the hand's capsules, (B,).

        Same value and gradient, but only the (point, capsule) pairs that
        penetrate enter the autograd graph: they are a few of the B x 300 x 20,
        and the dense differentiable version was 40 % of a synthesis step.

        Parameters
        ----------
        points : (B, N, 3) object surface points, metres
        joints : (B, 21, 3) posed keypoints, metres
        """
        seg_a, seg_b = joints[:, self.capsule_a], joints[:, self.capsule_b]
        with torch.no_grad():
            # Squared distances from batched products, (B, N, S) without the (B, N, S, 3)
            # temporaries of point_segment_distance; a slightly inflated radius, since the
            # exact recomputation below gives 0 to any pair that is not inside.
            ab = seg_b - seg_a
            ab2 = ab.square().sum(-1).clamp_min(1e-12)  # (B, S)
            p_ab = points @ ab.transpose(1, 2) - (seg_a * ab).sum(-1)[:, None]  # (ap . ab)
            ap2 = (points.square().sum(-1)[:, :, None] - 2 * points @ seg_a.transpose(1, 2)
                   + seg_a.square().sum(-1)[:, None])
            t = (p_ab / ab2[:, None]).clamp(0, 1)
            d2 = ap2 - 2 * t * p_ab + t.square() * ab2[:, None]
            inside = d2 < (self.capsule_r * 1.01 + 1e-4).square()
        b, n, k = torch.nonzero(inside, as_tuple=True)
        distance = E.point_segment_distance(points[b, n][:, None], seg_a[b, k][:, None],
                                            seg_b[b, k][:, None])[:, 0, 0]
        depth = torch.relu(self.capsule_r[k] - distance).square()
        return torch.zeros(len(points), dtype=depth.dtype).index_add(0, b, depth)

    # ------------------------------------------------------------------ zones
    def _rest_normals(self) -> np.ndarray:
        import trimesh

        rest = self.hand().vertices[0].detach().numpy()
        return np.asarray(trimesh.Trimesh(rest, self.hand.faces, process=False).vertex_normals)

    def _contact_zones(self) -> dict[str, torch.Tensor]:
        """Vertex sets (rest pose) of the pads, inner phalanges, palm and index side."""
        weights = self.hand.lbs_weights.numpy()
        normals = self._rest_normals()
        rest = self.hand().vertices[0].detach().numpy()
        zones: dict[str, np.ndarray] = {}
        for finger, a in _CHAIN_FIRST.items():
            for k, name in enumerate(("proximal", "middle", "tip")):
                j = a + k
                pad_dir = -self.hand.joint_axes[j - 1, 1]
                sel = (weights[:, j] > 0.55) & (normals @ pad_dir > 0.35)
                if name == "tip":
                    tip_dir = self.hand.joint_axes[j - 1, 2]
                    tip = rest[sel] @ tip_dir
                    sel[np.flatnonzero(sel)[tip < np.quantile(tip, 0.35)]] = False
                zones[f"{finger}_{name}"] = np.flatnonzero(sel)
        palm = ((self.hand.vertex_parts == 0) & (normals @ np.array([0.0, -1.0, 0.0]) > 0.7)
                & (rest[:, 0] > 0.03) & (rest[:, 0] < 0.085))
        zones["palm"] = np.flatnonzero(palm)
        side = (weights[:, 2] > 0.55) & (normals @ np.array([0.0, 0.0, -1.0]) > 0.6)
        zones["index_side"] = np.flatnonzero(side)
        empty = [k for k, v in zones.items() if len(v) == 0]
        if empty:
            raise ValueError(f"hand model has empty contact zones: {empty}")
        return {k: torch.as_tensor(v, dtype=torch.int64) for k, v in zones.items()}

    def zones_for(self, grasp_type: str) -> list[str]:
        """Names of the contact zones a grasp type closes on."""
        if grasp_type == "power":
            names = ["palm"]
            for f in _FINGERS:
                names += [f"{f}_tip", f"{f}_middle"]
            return names + ["thumb_proximal"]
        if grasp_type == "pinch":
            return ["thumb_tip", "index_tip"]
        if grasp_type == "tripod":
            return ["thumb_tip", "index_tip", "middle_tip"]
        if grasp_type == "quadpod":
            return ["thumb_tip", "index_tip", "middle_tip", "ring_tip"]
        if grasp_type == "lateral":
            return ["thumb_tip", "index_side"]
        raise ValueError(f"unknown grasp type {grasp_type!r}; expected one of {GRASP_TYPES}")

    # ------------------------------------------------------------------ init
    def _preshape(self, grasp_type: str, rng: np.random.Generator) -> np.ndarray:
        """Initial joint components (15, 3): flexion, abduction, twist (radians)."""
        comps = np.zeros((15, 3))
        jit = lambda s: s * rng.standard_normal()  # noqa: E731
        curl = {"power": (0.45, 0.55, 0.35), "pinch": (0.5, 0.45, 0.25),
                "tripod": (0.5, 0.45, 0.25), "quadpod": (0.45, 0.45, 0.25),
                "lateral": (1.2, 1.3, 0.9)}[grasp_type]
        for finger in ("index", "middle", "ring", "little"):
            j = _CHAIN_FIRST[finger] - 1
            c = curl
            if grasp_type in ("pinch", "tripod", "quadpod"):
                active = {"pinch": ("index",), "tripod": ("index", "middle"),
                          "quadpod": ("index", "middle", "ring")}[grasp_type]
                if finger not in active:
                    c = (1.1, 1.3, 0.8)  # tucked away
            if grasp_type == "lateral" and finger == "index":
                c = (0.9, 1.2, 0.7)
            for k in range(3):
                comps[j + k, 0] = c[k] + jit(0.12)
        comps[12] = [0.55 + jit(0.12), jit(0.2), 0.3 + jit(0.1)]
        comps[13, 0] = 0.3 + jit(0.1)
        comps[14, 0] = 0.3 + jit(0.1)
        return comps

    def _initial_params(self, obj_points: np.ndarray, obj_normals: np.ndarray, types: list[str],
                        rng: np.random.Generator) -> E.HandParameters:
        n = len(types)
        idx = rng.integers(0, len(obj_points), size=n)
        p, normal = obj_points[idx], obj_normals[idx]
        self._last_normals = normal
        orient = np.zeros((n, 3))
        transl = np.zeros((n, 3))
        poses = np.zeros((n, 45))
        j0 = self.hand().joints16[0, 0].detach().numpy()
        for i, t in enumerate(types):
            y_axis = normal[i] / np.linalg.norm(normal[i])  # back of the hand faces away
            helper = rng.standard_normal(3)
            x_axis = helper - (helper @ y_axis) * y_axis
            x_axis /= np.linalg.norm(x_axis)
            z_axis = np.cross(x_axis, y_axis)
            rot = np.stack([x_axis, y_axis, z_axis], axis=1)
            orient[i] = matrix_to_axis_angle(torch.as_tensor(rot[None])).numpy()[0]
            standoff = 0.022 if t == "power" else 0.045
            target = p[i] + y_axis * (standoff + 0.006 * rng.standard_normal())
            transl[i] = target - (rot @ (self.palm_point - j0) + j0)
            comps = self._preshape(t, rng)
            poses[i] = np.einsum("jki,jk->ji", self.hand.joint_axes, comps).reshape(45)
        betas = self.cfg.beta_sigma * rng.standard_normal((n, 10))
        f32 = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
        return E.HandParameters(f32(orient), f32(poses), f32(betas), f32(transl))

    def _back_off(self, params: E.HandParameters, sdf: SDFGrid, normals: torch.Tensor,
                  clearance: float = 0.005, rounds: int = 5) -> None:
        """Move each initial hand back along its approach normal until it is clear.

        Like GraspIt's approach: start outside the object, then let the
        contact energy close the hand. Bounded to ``rounds`` corrections.
        """
        with torch.no_grad():
            for _ in range(rounds):
                out = self.hand(params.global_orient, params.hand_pose, params.betas, params.transl)
                gap = sdf(out.vertices).amin(dim=1)
                shift = torch.relu(clearance - gap)
                if float(shift.max()) <= 0:
                    break
                params.transl += shift[:, None] * normals

    def _squeeze(self, params: E.HandParameters, sdf: SDFGrid) -> None:
        """GraspIt-style squeeze (:func:`model.pipeline.energy.squeeze_fingers`).

        Closing fingers that stopped short (up to 2 cm) as well as touching ones turned a
        fifth more candidates into accepted grasps.
        """
        cfg = self.cfg
        E.squeeze_fingers(self.hand, params, sdf, cfg.squeeze_step_rad, cfg.squeeze_rounds,
                          cfg.squeeze_reach_m, cfg.squeeze_depth_m)

    # ------------------------------------------------------------------ optimise
    def _halve(self, score: np.ndarray, types: list[str], n: int) -> np.ndarray:
        """Indices of the ``n`` candidates that go on to the full optimisation.

        Energy per zone is not comparable across grasp types (a power grasp
        closes 12 zones, a pinch 2; the all-type ranking kept a fifth of the
        drawn power grasps, which are accepted three to four times as often as
        precision ones), so by default each type keeps the better part of its
        own candidates, in proportion to how many were drawn.
        """
        if not self.cfg.halving_per_type:
            return np.argsort(score, kind="stable")[:n]
        codes = np.asarray([GRASP_TYPES.index(t) for t in types])
        within = np.empty(len(score))  # rank inside the candidate's type, as a fraction
        for code in np.unique(codes):
            members = np.flatnonzero(codes == code)
            ranks = np.argsort(np.argsort(score[members], kind="stable"), kind="stable")
            within[members] = (ranks + 0.5) / len(members)
        return np.lexsort((score, within))[:n]

    def object_sdf(self, vertices: np.ndarray, faces: np.ndarray) -> SDFGrid:
        """Fine SDF grid of the object (spacing ``sdf_spacing_m``)."""
        extent = float(np.ptp(vertices, axis=0).max()) + 2 * self.cfg.sdf_padding_m
        resolution = int(np.ceil(extent / self.cfg.sdf_spacing_m)) + 1
        return SDFGrid.from_mesh(vertices, faces, resolution=resolution,
                                 padding=self.cfg.sdf_padding_m)

    def synthesize(self, vertices: np.ndarray, faces: np.ndarray, n: int, seed: int,
                   mix: dict[str, float] | None = None, sdf: SDFGrid | None = None,
                   surface: tuple[np.ndarray, np.ndarray] | None = None) -> GraspCandidates:
        """Optimise ``n`` candidate grasps on an object (object frame, metres).

        Parameters
        ----------
        vertices, faces : object mesh (watertight), metres
        n : number of candidates (one batch; bounded by the caller)
        seed : seeds initialisation and grasp-type draws (bit-exact on CPU)
        mix : grasp type -> probability (default ``DEFAULT_MIX``)
        sdf : precomputed :meth:`object_sdf` (reuse across batches)
        surface : precomputed (points, normals) surface samples of the object
        """
        from model.geometry.sampling import sample_surface

        if n < 1 or n > 512:
            raise ValueError(f"n must be in 1..512, got {n}")
        rng = np.random.default_rng(seed)
        mix = mix or DEFAULT_MIX
        names = sorted(mix)
        probs = np.asarray([mix[k] for k in names], dtype=float)
        # Successive halving: 2n candidates get a short optimisation, the better
        # half (energy per contact zone, per grasp type: `_halve`) is optimised to the end.
        n_all = 2 * n
        types = list(rng.choice(names, size=n_all, p=probs / probs.sum()))
        sdf = sdf or self.object_sdf(vertices, faces)
        if surface is None:
            pts, nrm, _ = sample_surface(vertices, faces, 4000, seed=seed)
        else:
            pts, nrm = surface
        # Approach only from surface points with free space along the normal (no
        # cavities, no inside of handles): the palm and fingers need room.
        with torch.no_grad():
            probe = torch.as_tensor(pts[:, None, :] + nrm[:, None, :] * np.array([0.02, 0.04, 0.07])[
                None, :, None], dtype=torch.float32)
            clear = sdf(probe).numpy() > np.array([0.012, 0.028, 0.05])[None]
        free = clear.all(axis=1)
        if free.sum() < 16:
            raise ValueError("object offers no free approach directions for a hand")
        params = self._initial_params(pts[free], nrm[free], types, rng)
        self._back_off(params, sdf, torch.as_tensor(self._last_normals, dtype=torch.float32))
        obj_pts = torch.as_tensor(pts[rng.choice(len(pts), size=min(300, len(pts)), replace=False)],
                                  dtype=torch.float32)[None].expand(n_all, -1, -1)
        active_all = self.type_zones[torch.as_tensor([GRASP_TYPES.index(t) for t in types])]
        cfg = self.cfg
        hands_mean = self.hand.hands_mean * 0
        comps = self.hand.hands_components

        def zone_distances(sdf_v: torch.Tensor, full_hand: bool) -> torch.Tensor:
            """Soft-min distance of every zone to the contact target, (B, Z) metres;
            ``sdf_v`` of the optimisation hand's vertices, or of the full hand's."""
            parts = []
            for opt_rows, full_rows, valid in self._zone_groups:
                table = full_rows if full_hand else opt_rows
                d = torch.abs(sdf_v[:, table] - cfg.contact_target_m)  # (B, Zg, Lg)
                d = torch.where(valid, d, torch.ones(()))  # padding: 1 m, weight 0
                parts.append(E.soft_min(d, 0.002, dim=2))
            return torch.cat(parts, dim=1)[:, self._zone_order]

        def make_energy(idx: torch.Tensor):
            act, pts_b = active_all[idx], obj_pts[idx]

            def energy(p: E.HandParameters) -> torch.Tensor:
                out = self.opt_hand(p.global_orient, p.hand_pose, p.betas, p.transl)
                sdf_v = sdf(out.vertices)
                zd = zone_distances(sdf_v, full_hand=False)
                reach = 0.05
                att = torch.where(zd < reach, zd.square(), reach * (2 * zd - reach))
                att = (att * act).sum(dim=1)
                return (cfg.w_contact * att
                        + cfg.w_penetration * E.penetration_energy(sdf_v, self.penetration_weight)
                        + cfg.w_limits * E.joint_limit_penalty(p.hand_pose, self.axes, self.limits)
                        + cfg.w_prior * E.pose_prior(p.hand_pose, hands_mean, comps)
                        + cfg.w_shape * E.shape_prior(p.betas)
                        + cfg.w_self * E.keypoint_separation(out.joints, self.self_pairs, 0.014)
                        + cfg.w_capsule * self._capsule_energy(pts_b, out.joints))

            return energy

        rates = {"global_orient": cfg.lr_orient, "transl": cfg.lr_transl,
                 "hand_pose": cfg.lr_pose, "betas": cfg.lr_betas}
        first = max(1, int(0.35 * cfg.steps))
        everyone = torch.arange(n_all)
        score = E.optimise(params, make_energy(everyone), first, rates)
        score = (score / active_all.sum(dim=1).clamp_min(1)).numpy()
        keep = torch.as_tensor(np.sort(self._halve(score, types, n)))
        params = params.select(keep)
        types = [types[int(i)] for i in keep]
        active = active_all[keep]
        rest_steps = cfg.steps - first
        E.optimise(params, make_energy(keep), rest_steps, rates,
                   schedule=lambda s: 1.0 if s < 0.6 * rest_steps else 0.3)
        with torch.no_grad():
            self._squeeze(params, sdf)
            out = self.hand(params.global_orient, params.hand_pose, params.betas, params.transl)
            sdf_v = sdf(out.vertices)
            zd = torch.where(active, zone_distances(sdf_v, full_hand=True), torch.zeros(1))
        return GraspCandidates(
            global_orient=params.global_orient.numpy().astype(np.float32),
            hand_pose=params.hand_pose.numpy().astype(np.float32),
            betas=params.betas.numpy().astype(np.float32),
            transl=params.transl.numpy().astype(np.float32),
            vertices=out.vertices.numpy().astype(np.float32),
            joints=out.joints.numpy().astype(np.float32),
            grasp_type=np.asarray([GRASP_TYPES.index(t) for t in types], dtype=np.int64),
            max_penetration_m=torch.relu(-sdf_v).amax(dim=1).numpy(),
            zone_distance_m=zd.amax(dim=1).numpy(),
        )
