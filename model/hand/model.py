"""``HandModel``: a MANO-parameterised right hand on top of the shared LBS layer.

One class runs both the bundled open hand (``open_hand_right.npz``) and the
official MANO model (``MANO_RIGHT.pkl``, loaded without chumpy): both files
carry MANO's keys. Parameters (batched, torch, differentiable):

* ``global_orient`` (B, 3) axis-angle of the wrist, rest-frame axes;
* ``hand_pose`` (B, 45) axis-angle of the 15 finger joints, or (B, ncomps)
  PCA coefficients when the model was made with ``use_pca=True``;
* ``betas`` (B, 10) shape coefficients (~N(0, I));
* ``transl`` (B, 3) metres, added to every output point.

With ``flat_hand_mean=True`` (the default here) all-zero parameters give the
flat rest hand; with ``False`` the pose is offset by ``hands_mean`` as in MANO.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from model.hand.lbs import lbs

# Keys every hand file must provide (MANO names).
MANO_KEYS = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table",
             "f", "hands_components", "hands_mean")
PART_NAMES = ("palm", "thumb", "index", "middle", "ring", "little")
# 21 keypoints in OpenPose order: wrist, thumb, index, middle, ring, little (base to tip).
# Entries < 16 index MANO joints; 16 + k is fingertip k (thumb, index, middle, ring, little).
OPENPOSE_ORDER = (0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20)
KEYPOINT_NAMES = (
    "wrist",
    "thumb_mcp", "thumb_pip", "thumb_dip", "thumb_tip",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "little_mcp", "little_pip", "little_dip", "little_tip",
)
# MANO's fingertip vertices (thumb, index, middle, ring, little) and joint chains.
MANO_TIP_IDS = (745, 317, 444, 556, 673)
_CHAIN_PARTS = ((1, 2), (4, 3), (7, 5), (10, 4), (13, 1))  # (first joint, part label)


@dataclass
class HandOutput:
    """Result of a forward pass (all metres, caller's frame after ``transl``).

    Attributes
    ----------
    vertices : (B, V, 3)
    joints : (B, 21, 3) OpenPose order (see ``KEYPOINT_NAMES``)
    joints16 : (B, 16, 3) native MANO joint order
    transforms : (B, 16, 4, 4) rest->posed rigid transform per joint (translation included)
    full_pose : (B, 48) axis-angle of root + 15 joints actually applied
    """

    vertices: torch.Tensor
    joints: torch.Tensor
    joints16: torch.Tensor
    transforms: torch.Tensor
    full_pose: torch.Tensor


def arrays_sha256(arrays: dict[str, np.ndarray]) -> str:
    """Content hash of a hand model: MANO keys in fixed order, dtype-normalised bytes."""
    h = hashlib.sha256()
    for key in MANO_KEYS:
        a = np.ascontiguousarray(np.asarray(arrays[key], dtype=np.float64 if key != "f" else np.int64))
        h.update(key.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


class HandModel(nn.Module):
    """MANO-compatible hand layer (see module docstring for parameters)."""

    def __init__(self, arrays: dict[str, np.ndarray], name: str, use_pca: bool = False,
                 ncomps: int = 45, flat_hand_mean: bool = True,
                 dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        missing = [k for k in MANO_KEYS if k not in arrays]
        if missing:
            raise ValueError(f"hand model '{name}' lacks keys {missing}")
        if not 1 <= ncomps <= 45:
            raise ValueError(f"ncomps must be in 1..45, got {ncomps}")
        self.name = name
        self.sha256 = arrays_sha256(arrays)
        self.use_pca = use_pca
        self.ncomps = ncomps
        self.flat_hand_mean = flat_hand_mean
        v_template = np.asarray(arrays["v_template"], dtype=np.float64)
        n_v = v_template.shape[0]
        shapedirs = np.asarray(arrays["shapedirs"], dtype=np.float64)[:, :, :10]
        posedirs = np.asarray(arrays["posedirs"], dtype=np.float64).reshape(n_v * 3, -1).T
        kintree = np.asarray(arrays["kintree_table"]).astype(np.int64)
        parents = kintree[0].copy()
        parents[0] = -1
        self.parents = torch.as_tensor(parents)
        self.faces = np.asarray(arrays["f"], dtype=np.int64)
        self.register_buffer("v_template", torch.as_tensor(v_template, dtype=dtype))
        self.register_buffer("shapedirs", torch.as_tensor(shapedirs, dtype=dtype))
        self.register_buffer("posedirs", torch.as_tensor(posedirs, dtype=dtype))
        self.register_buffer("j_regressor", torch.as_tensor(
            np.asarray(arrays["J_regressor"], dtype=np.float64), dtype=dtype))
        # Renormalised: weights stored as float32 sum to 1 only within ~4e-8, which
        # would move the zero-pose hand off ``v_template`` by ~1e-8 m.
        lbs_weights = np.asarray(arrays["weights"], dtype=np.float64)
        lbs_weights = lbs_weights / lbs_weights.sum(axis=1, keepdims=True)
        self.register_buffer("lbs_weights", torch.as_tensor(lbs_weights, dtype=dtype))
        self.register_buffer("hands_components", torch.as_tensor(
            np.asarray(arrays["hands_components"], dtype=np.float64), dtype=dtype))
        self.register_buffer("hands_mean", torch.as_tensor(
            np.asarray(arrays["hands_mean"], dtype=np.float64).reshape(45), dtype=dtype))
        self.faces_tensor = torch.as_tensor(self.faces)
        self.tip_vertex_ids = np.asarray(arrays.get("tip_vertex_ids", MANO_TIP_IDS), dtype=np.int64)
        weights = np.asarray(arrays["weights"])
        if "vertex_parts" in arrays:
            self.vertex_parts = np.asarray(arrays["vertex_parts"], dtype=np.int64)
        else:
            self.vertex_parts = _parts_from_weights(weights)
        if "face_parts" in arrays:
            self.face_parts = np.asarray(arrays["face_parts"], dtype=np.int64)
        else:
            fp = self.vertex_parts[self.faces]
            self.face_parts = np.where(fp[:, 1] == fp[:, 2], fp[:, 1], fp[:, 0])
        self.joint_axes = np.asarray(arrays["joint_axes"]) if "joint_axes" in arrays else None
        self.joint_limits = (np.asarray(arrays["joint_limits"]) if "joint_limits" in arrays
                             else None)
        self._arrays = {k: np.asarray(v) for k, v in arrays.items()}

    @property
    def num_vertices(self) -> int:
        return int(self.v_template.shape[0])

    def arrays(self) -> dict[str, np.ndarray]:
        """The model's arrays (MANO keys plus extras), e.g. to save in another format."""
        return dict(self._arrays)

    def pose_from_pca(self, coeffs: torch.Tensor) -> torch.Tensor:
        """(B, ncomps) PCA coefficients -> (B, 45) axis-angle (without ``hands_mean``)."""
        return coeffs @ self.hands_components[: coeffs.shape[-1]]

    def _inputs(self, global_orient: torch.Tensor | None, hand_pose: torch.Tensor | None,
                betas: torch.Tensor | None, transl: torch.Tensor | None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Validated ``(full_pose (B, 48), betas (B, S), transl (B, 3))`` of a forward call."""
        given = [t for t in (global_orient, hand_pose, betas, transl) if t is not None]
        batch = given[0].shape[0] if given else 1
        dtype, device = self.v_template.dtype, self.v_template.device

        def _or_zeros(t: torch.Tensor | None, n: int, name: str) -> torch.Tensor:
            if t is None:
                return torch.zeros(batch, n, dtype=dtype, device=device)
            if t.ndim != 2 or t.shape[0] != batch or t.shape[1] != n:
                raise ValueError(f"{name} must have shape ({batch}, {n}), got {tuple(t.shape)}")
            return t.to(dtype)

        global_orient = _or_zeros(global_orient, 3, "global_orient")
        if self.use_pca:
            coeffs = _or_zeros(hand_pose, self.ncomps, "hand_pose")
            pose = self.pose_from_pca(coeffs)
        else:
            pose = _or_zeros(hand_pose, 45, "hand_pose")
        if not self.flat_hand_mean:
            pose = pose + self.hands_mean
        betas = _or_zeros(betas, self.shapedirs.shape[-1], "betas")
        transl = _or_zeros(transl, 3, "transl")
        return torch.cat([global_orient, pose], dim=1), betas, transl

    def forward(self, global_orient: torch.Tensor | None = None,
                hand_pose: torch.Tensor | None = None, betas: torch.Tensor | None = None,
                transl: torch.Tensor | None = None) -> HandOutput:
        """Pose, shape and place the hand; see the module docstring for the parameters."""
        full_pose, betas, transl = self._inputs(global_orient, hand_pose, betas, transl)
        vertices, joints16, transforms = lbs(betas, full_pose, self.v_template, self.shapedirs,
                                             self.posedirs, self.j_regressor, self.parents,
                                             self.lbs_weights)
        return _output(vertices, joints16, transforms, full_pose, transl,
                       torch.as_tensor(self.tip_vertex_ids))

    def coarse_mesh(self, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
        """A coarser triangulation of the hand on a subset of its own vertices.

        The rest template is decimated (quadric, ``fast_simplification``) to about
        ``max_faces`` triangles and each new corner is snapped to its nearest template
        vertex, so the coarse mesh of any posed hand is ``vertices[..., ids, :]`` with
        ``faces``: no skinning of its own, the same topology for every pose. Faces that
        snapping collapses are dropped; the mesh need not be closed (it serves as a static
        triangle soup, e.g. in a physics test). Cached per ``max_faces``.

        Parameters
        ----------
        max_faces : int
            Target triangle count (>= 16). At or above the hand's own count the full
            mesh comes back (``ids`` = every vertex).

        Returns
        -------
        ids : (K,) int64, sorted rows of the full mesh
        faces : (F, 3) int64, rows of ``ids``
        """
        max_faces = int(max_faces)
        if max_faces < 16:
            raise ValueError(f"max_faces must be >= 16, got {max_faces}")
        cache = self.__dict__.setdefault("_coarse_meshes", {})
        if max_faces not in cache:
            full = np.asarray(self.faces, dtype=np.int64)
            if max_faces >= len(full):
                cache[max_faces] = (np.arange(self.num_vertices), full)
            else:
                import fast_simplification
                from scipy.spatial import cKDTree

                template = self.v_template.detach().double().numpy()
                points, tris = fast_simplification.simplify(
                    template, full, target_reduction=1.0 - max_faces / len(full))
                snapped = cKDTree(template).query(points)[1][np.asarray(tris, np.int64)]
                keep = ((snapped[:, 0] != snapped[:, 1]) & (snapped[:, 1] != snapped[:, 2])
                        & (snapped[:, 0] != snapped[:, 2]))
                snapped = snapped[keep]
                ids, faces = np.unique(snapped, return_inverse=True)
                cache[max_faces] = (ids.astype(np.int64),
                                    faces.reshape(-1, 3).astype(np.int64))
        ids, faces = cache[max_faces]
        return ids.copy(), faces.copy()

    def subset(self, vertex_ids: np.ndarray) -> HandSubset:
        """A skinning layer for only ``vertex_ids`` (plus the fingertips); see :class:`HandSubset`."""
        return HandSubset(self, vertex_ids)


def _output(vertices: torch.Tensor, joints16: torch.Tensor, transforms: torch.Tensor,
            full_pose: torch.Tensor, transl: torch.Tensor, tip_rows: torch.Tensor) -> HandOutput:
    """Add fingertips and translation to an LBS result."""
    tips = vertices[:, tip_rows]
    joints = torch.cat([joints16, tips], dim=1)[:, list(OPENPOSE_ORDER)]
    offset = transl[:, None, :]
    transforms = transforms.clone()
    transforms[..., :3, 3] = transforms[..., :3, 3] + offset
    return HandOutput(vertices=vertices + offset, joints=joints + offset,
                      joints16=joints16 + offset, transforms=transforms, full_pose=full_pose)


class HandSubset(nn.Module):
    """Skin only some vertices of a :class:`HandModel`, for optimisation loops.

    Same parameters and joints as the full model (the rest joints come from the
    joint regressor folded into the template and the shape blend shapes, so
    they do not need the other vertices); ``vertices`` holds only the rows
    ``vertex_ids`` (sorted, fingertip vertices added). Skinning cost scales with
    the number of vertices: an energy that reads a third of the surface runs
    LBS, its gradient and the SDF lookups at about a third of the cost.

    Attributes
    ----------
    vertex_ids : (K,) int64, rows of the full mesh, sorted
    """

    def __init__(self, hand: HandModel, vertex_ids: np.ndarray) -> None:
        super().__init__()
        self.hand = hand
        ids = np.union1d(np.asarray(vertex_ids, dtype=np.int64), hand.tip_vertex_ids)
        if ids.size == 0 or ids.min() < 0 or ids.max() >= hand.num_vertices:
            raise ValueError(f"vertex ids must lie in 0..{hand.num_vertices - 1}")
        self.vertex_ids = ids
        sel = torch.as_tensor(ids)
        n_v = hand.num_vertices
        self.register_buffer("v_template", hand.v_template[sel])
        self.register_buffer("shapedirs", hand.shapedirs[sel])
        p = hand.posedirs.shape[0]
        self.register_buffer("posedirs", hand.posedirs.reshape(p, n_v, 3)[:, sel].reshape(p, -1))
        self.register_buffer("lbs_weights", hand.lbs_weights[sel])
        self.register_buffer("j_template", hand.j_regressor @ hand.v_template)
        self.register_buffer("j_shapedirs", torch.einsum("jv,vkl->jkl", hand.j_regressor,
                                                         hand.shapedirs))
        self.tip_rows = torch.as_tensor(np.searchsorted(ids, hand.tip_vertex_ids))

    def rows(self, full_ids: np.ndarray) -> np.ndarray:
        """Positions in ``vertices`` of full-mesh vertex ids (each must be in the subset)."""
        full_ids = np.asarray(full_ids, dtype=np.int64)
        pos = np.searchsorted(self.vertex_ids, full_ids)
        if np.any(pos >= len(self.vertex_ids)) or np.any(self.vertex_ids[np.minimum(
                pos, len(self.vertex_ids) - 1)] != full_ids):
            raise ValueError("some vertex ids are not in the subset")
        return pos

    def forward(self, global_orient: torch.Tensor | None = None,
                hand_pose: torch.Tensor | None = None, betas: torch.Tensor | None = None,
                transl: torch.Tensor | None = None) -> HandOutput:
        """As :meth:`HandModel.forward`, with ``vertices`` (B, K, 3) for the subset."""
        full_pose, betas, transl = self.hand._inputs(global_orient, hand_pose, betas, transl)
        rest_joints = self.j_template + torch.einsum("bl,jkl->bjk", betas, self.j_shapedirs)
        vertices, joints16, transforms = lbs(betas, full_pose, self.v_template, self.shapedirs,
                                             self.posedirs, None, self.hand.parents,
                                             self.lbs_weights, rest_joints=rest_joints)
        return _output(vertices, joints16, transforms, full_pose, transl, self.tip_rows)


def _parts_from_weights(weights: np.ndarray) -> np.ndarray:
    scores = np.zeros((len(weights), 6))
    scores[:, 0] = weights[:, 0]
    for a, part in _CHAIN_PARTS:
        scores[:, part] = weights[:, a : a + 3].sum(axis=1)
    return scores.argmax(axis=1).astype(np.int64)


def load_hand_arrays(path: str | Path | None = None) -> tuple[dict[str, np.ndarray], str]:
    """Arrays and name of a hand model file (``None``: the bundled open hand).

    ``.npz`` files are read with ``allow_pickle=False``; ``.pkl`` files go
    through the restricted MANO unpickler (no chumpy, no arbitrary classes).
    """
    from model.hand.build_open_hand import ASSET_PATH
    from model.hand.mano_pickle import load_mano_pickle

    if path is None:
        path = ASSET_PATH
        name = "open-hand-right-v1"
    else:
        path = Path(path)
        name = path.stem
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"hand model file not found: {path}")
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    elif path.suffix == ".pkl":
        arrays = load_mano_pickle(path)
        if name.upper().startswith("MANO"):
            name = "mano-right"
    else:
        raise ValueError(f"{path}: unsupported hand model format (expected .npz or .pkl)")
    return arrays, name


def load_hand_model(path: str | Path | None = None, *, use_pca: bool = False, ncomps: int = 45,
                    flat_hand_mean: bool = True, dtype: torch.dtype = torch.float32) -> HandModel:
    """Load a hand model: ``None`` gives the bundled open hand; a path loads ``.pkl``/``.npz``."""
    arrays, name = load_hand_arrays(path)
    return HandModel(arrays, name=name, use_pca=use_pca, ncomps=ncomps,
                     flat_hand_mean=flat_hand_mean, dtype=dtype)
