"""Ex-post sampling priors for hand-frame grasping fields.

A VAE trained briefly with a small KL weight has posteriors that do not fill ``N(0, I)``:
latents drawn from the standard normal land where the decoder never was and decode to
fragments. Following Ghosh et al., *From Variational to Deterministic Autoencoders*
(ICLR 2020), we fit a full-covariance Gaussian to the posterior means of the training
grasps — for the hand latent ``z_hand`` and for the frame prior's ``u`` — and draw from
it instead. The fitted means and Cholesky factors are the ``prior_mean`` /
``prior_scale_tril`` buffers of :class:`model.nets.gf_vae.GraspingFieldVAE` and
:class:`model.nets.frame_prior.FramePrior`, so they travel inside the checkpoint.

``graspfield fit-prior --checkpoint IN --data DIR --out OUT`` runs it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from model.nets.decoder import frame_vector, to_hand_frame


def gaussian_fit(samples: torch.Tensor, shrinkage: float = 0.05, scale: float = 1.0
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and Cholesky factor of a shrunk sample covariance.

    Parameters
    ----------
    samples : (N, D) float
    shrinkage : float
        Covariance ``(1 - s) S + s diag(S)`` (keeps it well conditioned for N ~ D).
    scale : float
        Multiplies the standard deviations (1: the fitted spread).

    Returns
    -------
    mean (D,), scale_tril (D, D) float32
    """
    x = samples.double()
    mean = x.mean(0)
    centred = x - mean
    cov = centred.T @ centred / max(len(x) - 1, 1)
    cov = (1 - shrinkage) * cov + shrinkage * torch.diag(torch.diag(cov))
    cov = cov + 1e-8 * torch.eye(len(cov), dtype=cov.dtype)
    return mean.float(), (scale * torch.linalg.cholesky(cov)).float()


@torch.no_grad()
def posterior_means(net: Any, data: Path, passes: int = 2, seed: int = 0,
                    max_grasps: int | None = None, batch_size: int = 16
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """Posterior means of ``z_hand`` and of the frame prior's ``u`` over the train split.

    Each grasp is seen ``passes`` times with the random rotations used in training.

    Returns
    -------
    z_means (N, hand_latent_dim), u_means (N, frame latent) float32
    """
    from torch.utils.data import DataLoader

    from training.dataset import GraspShardDataset

    ds = GraspShardDataset(data, "train", queries_per_grasp=0, object_points=1024,
                           hand_points=1024, rotate=True, seed=seed, with_frame=True,
                           max_grasps=max_grasps)
    zs, us = [], []
    for p in range(max(int(passes), 1)):
        ds.set_epoch(p)
        for batch in DataLoader(ds, batch_size=batch_size, shuffle=False):
            frame = (batch["hand_rotation"], batch["wrist"])
            code = net.encode_object(batch["object_points"])
            mu, _ = net.encode(batch["object_points"], batch["hand_points"], frame, batch["joints"])
            fmu, _ = net.frame_prior.encode(frame_vector(*frame), code)
            zs.append(mu.float())
            us.append(fmu.float())
    return torch.cat(zs), torch.cat(us)


@torch.no_grad()
def fit_grasp_bank(net: Any, data: Path, neighbours: int = 16, max_grasps: int | None = None,
                   vertex_stride: int = 8, hand: Any = None, batch_size: int = 16,
                   progress: bool = False) -> dict[str, float]:
    """Install a grasp bank in a hand-frame field (in place).

    The ex-post Gaussian is unimodal and draws ``z_hand`` independently of the frame, so
    its draws mix finger poses and wrist placements that never occur together (measured:
    the hands they decode touch with ~2 fingers, posterior means with ~3). The bank keeps
    the training grasps themselves, each as its posterior mean, its wrist frame about the
    centroid of its object's cloud, its object's shape descriptor and principal axes
    (:mod:`model.geometry.shape`), its hand (every ``vertex_stride``-th vertex of the
    hand model, in the wrist frame, part-labelled) and the hand's finger pose and shape
    (55 floats, from which the Generator rebuilds the whole hand for its physics
    pre-screen). The Generator
    (:meth:`model.pipeline.generator.Generator.draw_latent`) finds the ``neighbours``
    grasps of the objects most like the caller's by descriptor, rotates each into the
    caller's cloud by the principal axes, screens it with its own hand against the cloud
    and decodes a survivor with the caller's object code. Descriptors rather than the
    network's object codes: they do not depend on the encoder (whose codes collapsed to
    one constant in the v1.3 training run, docs/MODEL_CARD.md) and carry the orientation.

    Returns
    -------
    dict
        Bank size, neighbours, vertex stride.
    """
    from torch.utils.data import DataLoader
    from tqdm import tqdm

    from model.config import GF_SCALE
    from model.geometry.shape import shape_descriptor
    from model.hand import load_hand_model
    from training.dataset import GraspShardDataset, read_shard

    if not getattr(net, "has_frame", False):
        raise ValueError("a grasp bank is for hand-frame grasping fields "
                         "(model.decoder.hand_frame: true)")
    if neighbours < 1:
        raise ValueError(f"neighbours must be >= 1, got {neighbours}")
    net.eval()
    hand = hand or load_hand_model()
    ids = torch.arange(0, hand.num_vertices, max(int(vertex_stride), 1))
    ds = GraspShardDataset(data, "train", queries_per_grasp=0, object_points=1024,
                           hand_points=1024, rotate=False, with_frame=True,
                           max_grasps=max_grasps)
    keys = ("global_orient", "hand_pose", "betas", "transl")
    out: dict[str, list[torch.Tensor]] = {k: [] for k in ("z", "frame", "shape", "axes",
                                                          "hand", "pose")}
    shards: dict[int, Any] = {}
    bar = tqdm(total=len(ds), desc="grasp bank", unit="grasp", disable=not progress)
    start = 0
    for batch in DataLoader(ds, batch_size=batch_size, shuffle=False):
        rot, wrist = batch["hand_rotation"], batch["wrist"]
        mu, _ = net.encode(batch["object_points"], batch["hand_points"], (rot, wrist),
                           batch["joints"])
        for b in range(len(mu)):
            cloud_m = batch["object_points"][b].double().numpy() / GF_SCALE
            desc, axes = shape_descriptor(cloud_m)
            centre_gf = torch.as_tensor(cloud_m.mean(0) * GF_SCALE, dtype=torch.float32)
            s, g = ds.index[start + b]
            if s not in shards:
                shards = {s: read_shard(ds.paths[s], keys)}
            params = [torch.tensor(np.asarray(shards[s][k][g], np.float32))[None] for k in keys]
            verts = hand(*params).vertices[0, ids] * GF_SCALE
            out["pose"].append(torch.cat([params[1][0], params[2][0]]))
            out["hand"].append(to_hand_frame(verts[None], rot[b][None], wrist[b][None])[0])
            out["frame"].append(frame_vector(rot[b][None], (wrist[b] - centre_gf)[None])[0])
            out["shape"].append(torch.as_tensor(desc, dtype=torch.float32))
            out["axes"].append(torch.as_tensor(axes, dtype=torch.float32))
        out["z"].append(mu.float())
        start += len(mu)
        bar.update(len(mu))
    bar.close()
    parts = torch.as_tensor(hand.vertex_parts, dtype=torch.int64)[ids]
    net.set_bank(torch.cat(out["z"]), torch.stack(out["frame"]), torch.stack(out["shape"]),
                 torch.stack(out["axes"]), torch.stack(out["hand"]).float(), parts, neighbours,
                 hand_pose=torch.stack(out["pose"]))
    return {"bank_size": float(start), "neighbours": float(neighbours),
            "vertex_stride": float(vertex_stride)}


def fit_expost_prior(net: Any, data: Path, passes: int = 2, seed: int = 0,
                     max_grasps: int | None = None, temperature: float = 1.0) -> dict[str, float]:
    """Fit and install the sampling priors of a hand-frame field (in place).

    ``temperature`` scales the fitted standard deviations (< 1 draws closer to the
    typical training grasp: fewer odd placements, less diversity).

    Returns
    -------
    dict
        Samples used and the mean standard deviation of each fitted Gaussian.
    """
    if not getattr(net, "has_frame", False):
        raise ValueError("ex-post priors are for hand-frame grasping fields "
                         "(model.decoder.hand_frame: true)")
    net.eval()
    z, u = posterior_means(net, data, passes, seed, max_grasps)
    zm, zl = gaussian_fit(z, scale=temperature)
    um, ul = gaussian_fit(u, scale=temperature)
    net.prior_mean.copy_(zm)
    net.prior_scale_tril.copy_(zl)
    net.frame_prior.prior_mean.copy_(um)
    net.frame_prior.prior_scale_tril.copy_(ul)
    return {"samples": float(len(z)), "temperature": float(temperature),
            "z_std_mean": float(z.std(0).mean()), "u_std_mean": float(u.std(0).mean())}
