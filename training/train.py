"""The trainer: grasping-field VAE and baseline, single process or DDP via ``torchrun``.

Run directory layout (rank 0 writes everything):

``RUN/config.yaml``
    The resolved preset (with overrides).
``RUN/metrics.jsonl``
    One JSON record per log / validation event (``step``, losses, weights, ``lr``,
    ``grasps_per_s``; validation records have ``val_*`` keys; losses in metres where
    named ``*_m``).
``RUN/last.safetensors``, ``RUN/best.safetensors``
    Model checkpoints (:mod:`model.checkpoint` format); best by ``val_loss``.
``RUN/last.state.safetensors``
    Training state for ``resume``: optimizer tensors (flattened, ``optim/<param>/<key>``),
    the torch RNG state, and JSON metadata (step, data position, scheduler, numpy and
    Python RNG states, optimizer hyper-parameters). No pickle.

Determinism: the data order comes from ``DistributedSampler(seed, epoch)``, every item's
randomness from ``(seed, epoch, index)`` (:mod:`training.dataset`), and the global torch
RNG (dropout, VAE noise) is reseeded at every step from ``(seed, step, rank)``. A resumed
run therefore continues bit-for-bit: same weights as an uninterrupted run (on CPU).
"""

from __future__ import annotations

import json
import math
import random
import time
from collections.abc import Callable, Mapping, Sequence
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
import yaml
from safetensors import safe_open
from safetensors.torch import save_file
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader
from torch.utils.data.distributed import DistributedSampler
from tqdm import tqdm

from model.checkpoint import load_checkpoint, save_checkpoint
from model.config import GF_SCALE
from model.nets import build_model
from model.nets.baseline import BaselineVAE
from model.runtime import native_bf16
from training import losses as L
from training.dataset import GraspShardDataset, manifest_info
from training.distributed import DistInfo, barrier, cleanup, setup_distributed
from training.schedules import loss_weights, lr_factor

STATE_KEY = "graspfield_train_state"
FIELD_BATCH_KEYS = ("query_points", "hand_sdf", "object_sdf", "hand_part")


def init_weights(net: nn.Module, path: Path, modules: Sequence[str] | None = None
                 ) -> dict[str, list[str]]:
    """Warm-start ``net`` from the weights of the checkpoint ``path`` (``train.init_from``).

    Only the weights move over (not the optimiser, schedule or step: the run starts at step
    0). Tensors present in both must have the same shape; modules of ``net`` that the
    checkpoint lacks (a head added or replaced since) keep their fresh initialisation, and
    checkpoint tensors ``net`` has no place for are left out. A grasp bank (``bank_*``
    buffers, fitted after training by ``graspfield fit-prior --bank``) is not carried over:
    the warm-started network starts without one, so a bundled (banked) file can seed a run.
    ``modules`` (``train.init_modules``), when given, copies only the tensors of those
    top-level modules (e.g. ``["image_encoder", "joint_head"]``: a trained image encoder
    under a fresh decoder of any shape); the rest of ``net`` keeps its initialisation.

    Returns
    -------
    dict
        ``missing``: names of ``net`` left at their initialisation; ``unused``: names of
        the checkpoint that were not loaded.

    Raises
    ------
    CheckpointError
        The file is not a checkpoint of this format or hand model.
    ValueError
        A tensor has another shape in ``net`` than in the checkpoint, nothing fits, or a
        name in ``modules`` is not a top-level module of ``net``.
    """
    from model.checkpoint import load_checkpoint

    source = {k: v for k, v in load_checkpoint(path).model.state_dict().items()
              if not k.startswith("bank_")}
    if modules is not None:
        wanted = [modules] if isinstance(modules, str) else [str(m) for m in modules]
        unknown = sorted(set(wanted) - {name for name, _ in net.named_children()})
        if unknown:
            raise ValueError(f"init_modules {unknown}: not modules of this network (it has "
                             f"{sorted(name for name, _ in net.named_children())})")
        source = {k: v for k, v in source.items() if k.split(".", 1)[0] in wanted}
    target = net.state_dict()
    bad = [k for k, v in source.items() if k in target and target[k].shape != v.shape]
    if bad:
        raise ValueError(f"init_from {path}: {len(bad)} tensors have another shape in this "
                         f"network, e.g. {bad[:3]}")
    used = {k: v for k, v in source.items() if k in target}
    if not used:
        raise ValueError(f"init_from {path}: no tensor of the checkpoint fits this network")
    net.load_state_dict(used, strict=False)
    return {"missing": sorted(set(target) - set(used)), "unused": sorted(set(source) - set(used))}


def step_seed(seed: int, step: int, rank: int) -> int:
    """Seed of the global torch RNG for one optimiser step of one rank."""
    return int(np.random.SeedSequence([seed, step, rank]).generate_state(1, np.uint64)[0] >> 1)


class Trainer:
    """Train a network of a preset on a dataset directory.

    Parameters
    ----------
    config : mapping
        A full preset (see :func:`model.config.load_config`).
    data : Path
        Dataset directory (docs/DATA_FORMAT.md).
    out : Path
        Run directory.
    steps : int, optional
        Total optimiser steps; overrides ``train.steps`` / ``train.epochs``.
    bf16 : bool
        bfloat16 autocast for the forward pass (losses in float32).
    seed : int
        Seeds weights, data order and all per-step randomness.
    device : str, optional
        ``cpu`` / ``cuda``; default CUDA when available.
    hand_layer : callable, optional
        Differentiable hand layer for the baseline (default
        ``model.hand.load_hand_model()``).
    progress : bool
        Show a tqdm bar on rank 0.
    """

    def __init__(
        self,
        config: Mapping[str, Any],
        data: Path,
        out: Path,
        steps: int | None = None,
        bf16: bool = False,
        seed: int = 0,
        device: str | None = None,
        hand_layer: Callable[..., Any] | None = None,
        progress: bool = True,
    ):
        self.config = json.loads(json.dumps(config))  # plain, JSON-able copy
        self.data = Path(data)
        self.out = Path(out)
        self.bf16 = bool(bf16)
        self.seed = int(seed)
        self.progress = progress
        self.dist: DistInfo = setup_distributed(device)
        if self.bf16 and not native_bf16(self.dist.device):
            import warnings

            warnings.warn(f"bf16 autocast on {self.dist.device} without native bfloat16 "
                          "(x86: AMX or AVX-512 BF16; model.runtime.native_bf16): it is "
                          "emulated and slower than float32 here (the bundled decoder: "
                          "5.7x on an AVX2 CPU, docs/PIPELINE.md)",
                          RuntimeWarning, stacklevel=2)
        tcfg = self.config["train"]
        dcfg = self.config["data"]
        self.kind = self.config["model"].get("type", "gf_vae")
        self.delta = float(tcfg.get("clamp_m", 0.01)) * GF_SCALE

        world = self.dist.world_size
        self.batch_size = int(tcfg["batch_size"])
        if self.batch_size % world:
            raise ValueError(f"batch_size {self.batch_size} is not divisible by {world} ranks")
        self.local_batch = self.batch_size // world
        is_baseline = self.kind == "baseline"
        common = {
            "queries_per_grasp": 0 if is_baseline else int(dcfg["queries_per_grasp"]),
            "object_points": int(dcfg["object_points"]),
            "hand_points": int(dcfg["hand_points"]),
            "with_params": is_baseline,
            "with_frame": bool(self.config["model"].get("decoder", {}).get("hand_frame", False)),
        }
        self.train_set = GraspShardDataset(self.data, "train", rotate=bool(dcfg.get("rotate")),
                                           seed=self.seed,
                                           shard_stride=int(dcfg.get("train_shard_stride", 1)),
                                           **common)
        try:
            self.val_set: GraspShardDataset | None = GraspShardDataset(
                self.data, "val", rotate=False, seed=self.seed + 1,
                max_grasps=int(dcfg.get("val_grasps", 256)), **common)
        except FileNotFoundError:
            self.val_set = None
        if self.kind == "gf_image":  # single-image reconstruction: renders, camera frame
            from training.image_dataset import image_splits

            self.train_set, self.val_set = image_splits(self.config, self.data, self.seed)
        self.steps_per_epoch = len(self.train_set) // self.batch_size
        if self.steps_per_epoch == 0:
            raise ValueError(
                f"{len(self.train_set)} training grasps < batch_size {self.batch_size}")
        if steps is not None:
            self.total_steps = int(steps)
        elif tcfg.get("steps"):
            self.total_steps = int(tcfg["steps"])
        else:
            self.total_steps = int(tcfg["epochs"]) * self.steps_per_epoch
        self.config["train"]["steps"] = self.total_steps

        torch.manual_seed(self.seed)
        self.net = build_model(self.config).to(self.dist.device)
        self.init_report: dict[str, list[str]] = {"missing": [], "unused": []}
        if tcfg.get("init_modules") is not None and not tcfg.get("init_from"):
            raise ValueError("train.init_modules needs train.init_from (the checkpoint to copy "
                             "those modules from)")
        if tcfg.get("init_from"):
            self.init_report = init_weights(self.net, Path(tcfg["init_from"]),
                                            tcfg.get("init_modules"))
        self.model: nn.Module = self.net
        if self.dist.enabled:
            self.model = DistributedDataParallel(
                self.net, device_ids=[self.dist.device.index] if self.dist.device.type == "cuda"
                else None)
        self.optimizer = self._make_optimizer(tcfg)
        decay_at = float(tcfg.get("lr_decay_at", 0.5))
        factor = float(tcfg.get("lr_decay_factor", 0.5))
        total = self.total_steps
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda s: lr_factor(s, total, decay_at, factor))
        self.hand_layer = hand_layer
        if is_baseline and self.hand_layer is None:
            from model.hand import load_hand_model  # the lead's hand package

            self.hand_layer = load_hand_model()
        self.step = 0
        self.skipped_steps = 0
        self.best_val = math.inf
        self.info = manifest_info(self.data)

    # ------------------------------------------------------------------ set-up
    def _make_optimizer(self, tcfg: Mapping[str, Any]) -> torch.optim.Optimizer:
        decoder_params, other = [], []
        for name, p in self.net.named_parameters():
            # Never decay a weight-norm direction (w = g v / |v|): the loss gradient is
            # orthogonal to v, so under Adam the decay shrinks |v| ~lr per step unopposed;
            # measured: rows at |v| ~ 1e-11..1e-15 after 1,000 steps, then 0/0 under bf16
            # and every step non-finite (both CPU frame runs died that way, ~1,400-1,800).
            # The magnitude g carries the weight's scale and is decayed instead.
            direction = name.endswith(("parametrizations.weight.original1", "weight_v"))
            decayed = name.startswith(("decoder.", "mlp.", "head.")) and not direction
            (decoder_params if decayed else other).append(p)
        groups = [
            {"params": other, "weight_decay": 0.0},
            {"params": decoder_params, "weight_decay": float(tcfg.get("decoder_weight_decay", 0))},
        ]
        return torch.optim.Adam(groups, lr=float(tcfg["lr"]))

    def _autocast(self) -> Any:
        if not self.bf16:
            return nullcontext()
        return torch.autocast(device_type=self.dist.device.type, dtype=torch.bfloat16)

    # ------------------------------------------------------------------ losses
    def compute_losses(self, batch: Mapping[str, torch.Tensor], weights: Mapping[str, float],
                       train: bool = True) -> dict[str, torch.Tensor]:
        """Loss terms of one batch; ``total`` is the weighted objective.

        Returns
        -------
        dict of () tensors
            GF-unit terms (``hand``, ``object``, ``kl``, ``part``, ...) and ``total``.
        """
        model = self.model if train else self.net
        free_weight: torch.Tensor | None = None
        with self._autocast():
            if self.kind == "baseline":
                out = model(batch["object_points"], batch["hand_points"], sample_posterior=train)
            elif self.kind == "gf_image":
                out = model(batch["image"], batch["query_points"], batch["object_points"])
            else:
                frame = (batch["hand_rotation"], batch["wrist"]) if "wrist" in batch else None
                queries, free_weight = self._with_free_space(batch)
                out = model(batch["object_points"], batch["hand_points"], queries,
                            sample_posterior=train, frame=frame, joints=batch.get("joints"))
        out = {k: v.float() for k, v in out.items()}
        if free_weight is not None:
            q = batch["query_points"].shape[1]
            free_sdf = out["hand_sdf"][:, q:]
            for key in ("hand_sdf", "object_sdf", "part_logits"):
                if key in out:
                    out[key] = out[key][:, :q]
        terms: dict[str, torch.Tensor] = {"kl": L.kl_divergence(out["mu"], out["log_std"])
                                          if "mu" in out else out["hand_sdf"].new_zeros(())}
        lcfg = self.config["losses"]
        if self.kind == "baseline":
            assert self.hand_layer is not None
            with torch.no_grad():
                target_v = BaselineVAE.hand_vertices(batch, self.hand_layer)
            pred_v = BaselineVAE.hand_vertices(out, self.hand_layer)
            terms["vertices"] = L.vertex_loss(pred_v, target_v)
            terms["params"] = L.hand_parameter_loss(out, batch)
            total = (float(lcfg.get("vertices", {}).get("weight", 1.0)) * terms["vertices"]
                     + float(lcfg.get("params", {}).get("weight", 0.1)) * terms["params"])
        else:
            rec = L.reconstruction_loss(out["hand_sdf"], out["object_sdf"], batch["hand_sdf"],
                                        batch["object_sdf"], self.delta, bool(weights["mask"]),
                                        bool(self.config["train"].get("clamp_pass_through")))
            terms.update(rec)
            total = rec["hand"] + rec["object"]
            if free_weight is not None:
                terms["free_space"] = L.free_space_loss(free_sdf, free_weight, self.delta)
                total = total + float(lcfg["free_space"]["weight"]) * terms["free_space"]
            if "frame_wrist" in out:  # the frame prior's reconstruction of the true frame
                terms["frame"] = L.frame_loss(out["frame_rotation"], out["frame_wrist"],
                                              batch["hand_rotation"], batch["wrist"])
                terms["frame_kl"] = L.kl_divergence(out["frame_mu"], out["frame_log_std"])
                total = (total + weights["frame"] * terms["frame"]
                         + weights["frame_kl"] * terms["frame_kl"])
            if "part_logits" in out:
                terms["part"] = L.part_cross_entropy(out["part_logits"], batch["hand_part"])
                total = total + weights["part"] * terms["part"]
            if "hand_joints" in out and "joints" in batch:  # skeleton part head, hand frame
                terms["joints"] = L.joint_distance(out["hand_joints"], batch["joints"],
                                                   batch["hand_rotation"], batch["wrist"])
                total = total + weights["joints"] * terms["joints"]
            if weights["penetration"] > 0:
                terms["penetration"] = L.interpenetration_loss(out["hand_sdf"], out["object_sdf"])
                total = total + weights["penetration"] * terms["penetration"]
            if weights["contact"] > 0:
                alpha = float(lcfg.get("contact", {}).get("alpha", 0.005))
                terms["contact"] = L.contact_loss(out["hand_sdf"], out["object_sdf"], alpha,
                                                  self.delta)
                total = total + weights["contact"] * terms["contact"]
            if not train and "part_logits" in out:
                labels = batch["hand_part"]
                valid = labels >= 0
                hit = (out["part_logits"].argmax(-1) == labels) & valid
                terms["part_acc"] = hit.sum() / valid.sum().clamp_min(1)
                for key in ("hand", "object"):
                    terms[f"{key}_unmasked"] = L.clamped_l1(
                        out[f"{key}_sdf"], batch[f"{key}_sdf"], self.delta)
        terms["total"] = total + weights["kl"] * terms["kl"]
        return terms

    def _with_free_space(self, batch: Mapping[str, torch.Tensor]
                         ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The batch's queries plus certainly-free points of the hand box, and their mask.

        The stored queries lie near the surfaces (95 %) or in the scene box, so without
        these the field far from the hand is unsupervised and grows negative blobs there
        (measured: docs/MODEL_CARD.md). ``losses.free_space``: ``weight`` (0 = off),
        ``start`` (fraction of the run), ``points`` per grasp, uniform in
        :data:`model.pipeline.field.HAND_BOX_LOCAL_M` placed by the true frame, kept
        farther than ``min_distance_m`` from every hand surface sample. Drawn with the
        global torch RNG, which the trainer seeds per step.
        """
        cfg = self.config["losses"].get("free_space", {})
        start = float(cfg.get("start", 0.0))
        if ("wrist" not in batch or float(cfg.get("weight", 0.0)) <= 0
                or self.step < start * self.total_steps):
            return batch["query_points"], None
        from model.pipeline.field import HAND_BOX_LOCAL_M

        box = tuple(tuple(v * GF_SCALE for v in corner) for corner in HAND_BOX_LOCAL_M)
        points, weight = L.free_space_points(
            batch["hand_points"], batch["hand_rotation"], batch["wrist"], box,  # type: ignore[arg-type]
            int(cfg.get("points", 512)), float(cfg.get("min_distance_m", 0.02)) * GF_SCALE)
        return torch.cat([batch["query_points"], points], dim=1), weight

    # ------------------------------------------------------------------ loop
    def _batches(self, epoch: int, position: int) -> DataLoader:
        sampler = DistributedSampler(self.train_set, num_replicas=self.dist.world_size,
                                     rank=self.dist.rank, shuffle=True, seed=self.seed,
                                     drop_last=True)
        sampler.set_epoch(epoch)
        self.train_set.set_epoch(epoch)
        first, stop = position * self.local_batch, self.steps_per_epoch * self.local_batch
        indices = list(sampler)[first:stop]
        workers = int(self.config["train"].get("num_workers", 0))
        return DataLoader(self.train_set, batch_size=self.local_batch, sampler=indices,
                          num_workers=workers, drop_last=True,
                          generator=torch.Generator().manual_seed(self.seed + epoch),
                          persistent_workers=False)

    def _to_device(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: v.to(self.dist.device, non_blocking=True) for k, v in batch.items()}

    def fit(self, resume: bool = False, stop_at: int | None = None) -> dict[str, Any]:
        """Train to ``total_steps`` (or stop after step ``stop_at``, saving ``last``).

        Parameters
        ----------
        resume : bool
            Continue from ``RUN/last.safetensors`` + ``RUN/last.state.safetensors``.
        stop_at : int, optional
            Stop (as if interrupted) once this many steps are done.

        Returns
        -------
        dict
            The final record (step, last training losses, last validation, and in DDP
            ``rank_max_weight_diff``: max |w_rank − w_rank0| over ranks, 0 when in sync).
        """
        if self.dist.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "config.yaml").write_text(yaml.safe_dump(self.config, sort_keys=False))
        if resume:
            self._load_state()
        barrier(self.dist)
        end = self.total_steps if stop_at is None else min(stop_at, self.total_steps)
        tcfg = self.config["train"]
        log_every = int(tcfg.get("log_every", 10))
        val_every = int(tcfg.get("val_every", 1000))
        ckpt_every = int(tcfg.get("ckpt_every", 1000))
        bar = tqdm(total=self.total_steps, initial=self.step, unit="step", dynamic_ncols=True,
                   disable=not (self.progress and self.dist.is_main))
        record: dict[str, Any] = {}
        t0, n0 = time.perf_counter(), self.step
        while self.step < end:
            epoch, position = divmod(self.step, self.steps_per_epoch)
            self.model.train()
            for batch in self._batches(epoch, position):
                torch.manual_seed(step_seed(self.seed, self.step, self.dist.rank))
                weights = loss_weights(self.step, self.total_steps, self.config["losses"])
                terms = self.compute_losses(self._to_device(batch), weights)
                self.optimizer.zero_grad(set_to_none=True)
                terms["total"].backward()
                if self._finite_step(terms["total"]):
                    self.optimizer.step()
                else:  # a non-finite loss or gradient: skip the update, keep the weights
                    self.optimizer.zero_grad(set_to_none=True)
                    self.skipped_steps += 1
                    if self.dist.is_main:
                        self._log({"event": "skipped_non_finite", "step": self.step})
                self.scheduler.step()
                self.step += 1
                bar.update(1)
                if self.step % log_every == 0 or self.step == end:
                    rate = (self.step - n0) * self.batch_size / max(time.perf_counter() - t0, 1e-9)
                    record = self._record(terms, weights, rate)
                    bar.set_postfix(loss=f"{record['loss']:.4g}", grasps_s=f"{rate:.1f}")
                    self._log(record)
                if self.val_set is not None and (self.step % val_every == 0
                                                 or self.step == self.total_steps):
                    record.update(self.validate())
                if self.step % ckpt_every == 0 or self.step == end:
                    self.save_state()
                if self.step >= end:
                    break
        bar.close()
        record["step"] = self.step
        if self.dist.enabled:
            record["rank_max_weight_diff"] = self._rank_weight_diff()
        if self.dist.is_main:
            self._log({"event": "end", **record})
        barrier(self.dist)
        return record

    def _finite_step(self, loss: torch.Tensor) -> bool:
        """Clip gradients (``train.grad_clip``) and say whether loss and gradients are finite
        on every rank (a gloo/nccl MIN-reduce in DDP, so all ranks skip together)."""
        clip = self.config["train"].get("grad_clip")
        params = [p for p in self.net.parameters() if p.grad is not None]
        if clip:
            norm = torch.nn.utils.clip_grad_norm_(params, float(clip))
        else:
            norm = torch.stack([p.grad.detach().abs().max() for p in params]).max() \
                if params else loss.new_zeros(())
        ok = torch.tensor(float(bool(torch.isfinite(loss.detach()) & torch.isfinite(norm))))
        if self.dist.enabled:
            import torch.distributed as tdist

            ok = ok.to(self.dist.device)
            tdist.all_reduce(ok, op=tdist.ReduceOp.MIN)
        return bool(ok.item() > 0)

    def _record(self, terms: Mapping[str, torch.Tensor], weights: Mapping[str, float],
                rate: float) -> dict[str, Any]:
        rec: dict[str, Any] = {"step": self.step, "loss": float(terms["total"].detach())}
        for key, value in terms.items():
            if key == "total":
                continue
            v = float(value.detach())
            # SDF / vertex terms are GF units; report metres as well.
            metric = key in ("hand", "object", "vertices", "frame", "joints")
            rec[f"{key}_m" if metric else key] = v / GF_SCALE if metric else v
        rec.update({f"w_{k}": v for k, v in weights.items()})
        rec["lr"] = self.optimizer.param_groups[0]["lr"]
        rec["grasps_per_s"] = rate
        return rec

    def _log(self, record: Mapping[str, Any]) -> None:
        if not self.dist.is_main:
            return
        with (self.out / "metrics.jsonl").open("a", encoding="utf-8") as fh:
            fh.write(json.dumps(dict(record), sort_keys=True) + "\n")

    # ------------------------------------------------------------------ validation
    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        """Validation on rank 0 (posterior mean latents); saves ``best`` on improvement.

        ``val_loss`` is the masked reconstruction L1 hand + object in metres for the
        grasping field, the mean vertex error in metres for the baseline;
        ``val_object_code_std`` is the spread of the object codes (0: a collapsed encoder).
        """
        result: dict[str, float] = {}
        if self.dist.is_main and self.val_set is not None:
            self.net.eval()
            weights = loss_weights(self.step, self.total_steps, self.config["losses"])
            loader = DataLoader(self.val_set, batch_size=self.local_batch, shuffle=False)
            sums: dict[str, float] = {}
            count = 0
            codes: list[torch.Tensor] = []
            encode_object = getattr(self.net, "encode_object", None)
            for batch in loader:
                batch = self._to_device(batch)
                terms = self.compute_losses(batch, weights, train=False)
                if encode_object is not None and "object_points" in batch:
                    codes.append(encode_object(batch["object_points"]).float().cpu())
                n = int(batch["object_points"].shape[0])
                for k, v in terms.items():
                    sums[k] = sums.get(k, 0.0) + float(v) * n
                count += n
            mean = {k: v / max(count, 1) for k, v in sums.items()}
            if self.kind == "baseline":
                result["val_loss"] = mean["vertices"] / GF_SCALE
                result["val_vertices_m"] = mean["vertices"] / GF_SCALE
            else:
                result["val_loss"] = (mean["hand"] + mean["object"]) / GF_SCALE
                for key in ("hand", "object"):
                    result[f"val_{key}_m"] = mean[key] / GF_SCALE
                    result[f"val_{key}_unmasked_m"] = mean[f"{key}_unmasked"] / GF_SCALE
                if "part_acc" in mean:
                    result["val_part_acc"] = mean["part_acc"]
                if "frame" in mean:  # distance of hand-sized points, metres
                    result["val_frame_m"] = mean["frame"] / GF_SCALE
                if "joints" in mean:  # mean joint distance of the joint head, metres
                    result["val_joints_m"] = mean["joints"] / GF_SCALE
            result["val_kl"] = mean["kl"]
            if codes and sum(len(c) for c in codes) > 1:
                # Spread of the object codes over the val grasps (mean per-dimension std):
                # 0 is a dead object encoder, one code for every cloud (gf-grasp-v1 v1.3).
                result["val_object_code_std"] = float(torch.cat(codes).std(dim=0).mean())
            self._log({"step": self.step, "event": "val", **result})
            if result["val_loss"] < self.best_val:
                self.best_val = result["val_loss"]
                save_checkpoint(self.out / "best.safetensors", self.net,
                                self._metadata({"val_loss": result["val_loss"]}))
            self.net.train()
        barrier(self.dist)
        return result

    # ------------------------------------------------------------------ state
    def _metadata(self, evaluation: Mapping[str, Any] | None = None) -> dict[str, Any]:
        return {
            "config": self.config,
            "hand_model": self.info["hand_model"],
            "dataset_sha256": self.info["dataset_sha256"],
            "training_steps": self.step,
            "evaluation": dict(evaluation or {}),
        }

    def save_state(self) -> None:
        """Write ``last.state.safetensors`` then ``last.safetensors`` (rank 0)."""
        if not self.dist.is_main:
            return
        tensors: dict[str, torch.Tensor] = {"rng/torch": torch.get_rng_state()}
        opt = self.optimizer.state_dict()
        opt_meta: dict[str, Any] = {"param_groups": opt["param_groups"], "state": {}}
        for pid, pstate in opt["state"].items():
            meta_entry: dict[str, Any] = {}
            for key, value in pstate.items():
                if torch.is_tensor(value):
                    tensors[f"optim/{pid}/{key}"] = value.detach().cpu().contiguous()
                else:
                    meta_entry[key] = value
            opt_meta["state"][str(pid)] = meta_entry
        np_state = np.random.get_state()  # noqa: NPY002 - global state, saved as is
        tensors["rng/numpy_keys"] = torch.from_numpy(np.asarray(np_state[1], dtype=np.int64))
        py_state = random.getstate()
        meta = {
            "step": self.step,
            "total_steps": self.total_steps,
            "steps_per_epoch": self.steps_per_epoch,
            "seed": self.seed,
            "world_size": self.dist.world_size,
            "best_val": None if math.isinf(self.best_val) else self.best_val,
            "scheduler": self.scheduler.state_dict(),
            "optimizer": opt_meta,
            "numpy_rng": [np_state[0], int(np_state[2]), int(np_state[3]), float(np_state[4])],
            "python_rng": [py_state[0], list(py_state[1]), py_state[2]],
        }
        path = self.out / "last.state.safetensors"
        tmp = path.with_name(path.name + ".tmp")
        save_file(tensors, str(tmp), metadata={STATE_KEY: json.dumps(meta)})
        tmp.replace(path)
        save_checkpoint(self.out / "last.safetensors", self.net, self._metadata())

    def _load_state(self) -> None:
        state_path = self.out / "last.state.safetensors"
        if not state_path.is_file():
            raise FileNotFoundError(f"--resume: no {state_path}")
        with safe_open(str(state_path), framework="pt") as fh:
            meta = json.loads(fh.metadata()[STATE_KEY])
            tensors = {k: fh.get_tensor(k) for k in fh.keys()}
        loaded = load_checkpoint(self.out / "last.safetensors")
        if loaded.metadata["training_steps"] != meta["step"]:
            raise RuntimeError(f"{self.out}: last.safetensors is at step "
                               f"{loaded.metadata['training_steps']}, state at {meta['step']}")
        if meta["steps_per_epoch"] != self.steps_per_epoch:
            raise RuntimeError("--resume: the dataset or batch size changed since the run began")
        self.net.load_state_dict(loaded.model.state_dict())
        opt_state: dict[str, Any] = {"param_groups": meta["optimizer"]["param_groups"], "state": {}}
        for pid, entry in meta["optimizer"]["state"].items():
            pstate = dict(entry)
            prefix = f"optim/{pid}/"
            for key, value in tensors.items():
                if key.startswith(prefix):
                    pstate[key[len(prefix):]] = value
            opt_state["state"][int(pid)] = pstate
        self.optimizer.load_state_dict(opt_state)
        self.scheduler.load_state_dict(meta["scheduler"])
        self.total_steps = int(meta["total_steps"])
        self.step = int(meta["step"])
        self.best_val = math.inf if meta["best_val"] is None else float(meta["best_val"])
        torch.set_rng_state(tensors["rng/torch"])
        name, pos, has_gauss, gauss = meta["numpy_rng"]
        keys = tensors["rng/numpy_keys"].numpy().astype(np.uint32)
        np.random.set_state((name, keys, pos, has_gauss, gauss))  # noqa: NPY002
        version, internal, gauss_next = meta["python_rng"]
        random.setstate((version, tuple(internal), gauss_next))
        if self.dist.is_main:
            self._truncate_metrics(self.step)

    def _truncate_metrics(self, step: int) -> None:
        path = self.out / "metrics.jsonl"
        if not path.is_file():
            return
        lines = [ln for ln in path.read_text().splitlines()
                 if ln.strip() and json.loads(ln).get("step", 0) <= step
                 and json.loads(ln).get("event") != "end"]
        path.write_text("".join(ln + "\n" for ln in lines))

    def _rank_weight_diff(self) -> float:
        flat = torch.cat([p.detach().reshape(-1).float() for p in self.net.parameters()])
        gathered = [torch.empty_like(flat) for _ in range(self.dist.world_size)]
        dist.all_gather(gathered, flat)
        return max(float((g.cpu() - gathered[0].cpu()).abs().max()) for g in gathered)

    def close(self) -> None:
        """Tear down the process group, if this trainer created one."""
        cleanup(self.dist)
