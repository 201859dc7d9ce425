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
def training_posteriors(net: Any, data: Path, passes: int = 2, seed: int = 0,
                        max_grasps: int | None = None, batch_size: int = 16,
                        rotate: bool = True, progress: bool = False) -> dict[str, torch.Tensor]:
    """Posterior means, object codes and wrist frames of the train split's grasps.

    Each grasp is seen ``passes`` times, with the random rotations used in training when
    ``rotate`` (else in its object frame, once is enough).

    Returns
    -------
    dict of float32 tensors, N = passes x grasps rows
        ``z`` (N, hand_latent_dim) posterior means of ``z_hand``; ``u`` (N, frame latent)
        the frame prior's posterior means; ``code`` (N, object_dim) object codes;
        ``frame`` (N, 9) ``frame_vector(R, wrist)``, GF units.
    """
    from torch.utils.data import DataLoader
    from tqdm import tqdm

    from training.dataset import GraspShardDataset

    ds = GraspShardDataset(data, "train", queries_per_grasp=0, object_points=1024,
                           hand_points=1024, rotate=rotate, seed=seed, with_frame=True,
                           max_grasps=max_grasps)
    out: dict[str, list[torch.Tensor]] = {"z": [], "u": [], "code": [], "frame": []}
    passes = max(int(passes), 1)
    bar = tqdm(total=passes * len(ds), desc="posteriors", unit="grasp", disable=not progress)
    for p in range(passes):
        ds.set_epoch(p)
        for batch in DataLoader(ds, batch_size=batch_size, shuffle=False):
            frame = (batch["hand_rotation"], batch["wrist"])
            code = net.encode_object(batch["object_points"])
            mu, _ = net._encode_hand(batch["hand_points"], code, frame)
            fvec = frame_vector(*frame)
            fmu, _ = net.frame_prior.encode(fvec, code)
            out["z"].append(mu.float())
            out["u"].append(fmu.float())
            out["code"].append(code.float())
            out["frame"].append(fvec.float())
            bar.update(len(code))
    bar.close()
    return {k: torch.cat(v) for k, v in out.items()}


def posterior_means(net: Any, data: Path, passes: int = 2, seed: int = 0,
                    max_grasps: int | None = None, batch_size: int = 16
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """Posterior means of ``z_hand`` and of the frame prior's ``u`` over the train split
    (rotated passes, see :func:`training_posteriors`): (N, hand_latent_dim), (N, u dim)."""
    post = training_posteriors(net, data, passes, seed, max_grasps, batch_size)
    return post["z"], post["u"]


@torch.no_grad()
def bank_hands(data: Path, max_grasps: int | None = None, vertex_stride: int = 8,
               hand: Any = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The train split's hands as vertex subsets in their own wrist frames.

    Parameters
    ----------
    data : dataset directory
    max_grasps : int, optional
        Only the first grasps (in :class:`training.dataset.GraspShardDataset` order).
    vertex_stride : int
        Every ``vertex_stride``-th vertex of the hand model is kept.
    hand : HandModel, optional (default: the bundled open hand)

    Returns
    -------
    hands (G, P, 3) float32, GF units, in each grasp's wrist frame
    ``(x - wrist) @ R``; parts (P,) int64 part labels (0 palm, 1 thumb ... 5 little).
    """
    from model.config import GF_SCALE
    from model.hand import load_hand_model
    from training.dataset import GraspShardDataset, read_shard

    hand = hand or load_hand_model()
    ids = torch.arange(0, hand.num_vertices, max(int(vertex_stride), 1))
    ds = GraspShardDataset(data, "train", queries_per_grasp=0, object_points=16,
                           hand_points=16, rotate=False, with_frame=True,
                           max_grasps=max_grasps)
    keys = ("global_orient", "hand_pose", "betas", "transl")
    shards: dict[int, Any] = {}
    out = []
    for i in range(len(ds)):
        s, g = ds.index[i]
        if s not in shards:
            shards = {s: read_shard(ds.paths[s], keys)}
        item = ds[i]
        params = [torch.tensor(np.asarray(shards[s][k][g], np.float32))[None] for k in keys]
        verts = hand(*params).vertices[0, ids] * GF_SCALE
        out.append(to_hand_frame(verts[None], item["hand_rotation"][None],
                                 item["wrist"][None])[0])
    parts = torch.as_tensor(hand.vertex_parts, dtype=torch.int64)[ids]
    return torch.stack(out).float(), parts


def fit_grasp_bank(net: Any, data: Path, rotated_passes: int = 2, neighbours: int = 5,
                   seed: int = 0, max_grasps: int | None = None, progress: bool = False,
                   vertex_stride: int = 8) -> dict[str, float]:
    """Install a grasp bank in a hand-frame field (in place).

    The ex-post Gaussian is unimodal and draws ``z_hand`` independently of the frame, so
    its draws mix finger poses and wrist placements that never occur together (measured:
    the hands they decode touch with ~2 fingers, posterior means with ~3). The bank keeps
    the training grasps themselves: each grasp's posterior mean, wrist frame and object
    code, once in its object frame and ``rotated_passes`` times randomly rotated (so a
    cloud in any orientation finds neighbours); :meth:`GraspingFieldVAE.sample_latent`
    then draws among the ``neighbours`` bank grasps nearest by object code and decodes
    them with the caller's code. Each training grasp's hand also goes in, as every
    ``vertex_stride``-th vertex in its wrist frame with part labels, so the Generator can
    place it in a drawn frame and screen the draw against the caller's object (contact
    per finger, penetration) before decoding
    (:meth:`model.pipeline.generator.Generator.draw_latent`).

    Returns
    -------
    dict
        Bank size, neighbours, and the passes used.
    """
    if not getattr(net, "has_frame", False):
        raise ValueError("a grasp bank is for hand-frame grasping fields "
                         "(model.decoder.hand_frame: true)")
    if neighbours < 1:
        raise ValueError(f"neighbours must be >= 1, got {neighbours}")
    net.eval()
    parts = [training_posteriors(net, data, 1, seed, max_grasps, rotate=False,
                                 progress=progress)]
    if rotated_passes > 0:
        parts.append(training_posteriors(net, data, rotated_passes, seed + 1, max_grasps,
                                         rotate=True, progress=progress))
    bank = {k: torch.cat([p[k] for p in parts]) for k in ("code", "z", "frame")}
    hands, hand_parts = bank_hands(data, max_grasps, vertex_stride=vertex_stride)
    grasps = len(hands)
    source = torch.arange(len(bank["z"])) % grasps  # every pass lists the grasps in order
    net.set_bank(bank["code"], bank["z"], bank["frame"], neighbours,
                 hands=hands, hand_parts=hand_parts, hand_source=source)
    return {"bank_size": float(len(bank["z"])), "neighbours": float(neighbours),
            "rotated_passes": float(rotated_passes)}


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
