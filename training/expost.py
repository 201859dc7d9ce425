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

import torch

from model.nets.decoder import frame_vector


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
            mu, _ = net.encode(batch["object_points"], batch["hand_points"], frame)
            fmu, _ = net.frame_prior.encode(frame_vector(*frame), code)
            zs.append(mu.float())
            us.append(fmu.float())
    return torch.cat(zs), torch.cat(us)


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
