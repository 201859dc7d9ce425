"""Trainer: overfitting one grasp, bit-exact resume, the baseline, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from model.checkpoint import load_checkpoint
from model.config import GF_SCALE, load_config
from training.train import Trainer

torch.set_num_threads(1)


def _state(trainer: Trainer) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in trainer.net.state_dict().items()}


def test_decoder_overfits_one_grasp(tmp_path: Path) -> None:
    """The GF decoder fits one grasp's field to < 1 mm clamped L1 (metric, masked)."""
    from fake_data import write_fake_dataset

    from model.nets.gf_vae import GraspingFieldVAE
    from training.dataset import GraspShardDataset
    from training.losses import reconstruction_loss

    data = write_fake_dataset(tmp_path / "one", num_train=1, num_val=1, queries=2048, seed=4)
    ds = GraspShardDataset(data, "train", queries_per_grasp=2048, object_points=128,
                           hand_points=128)
    item = {k: v[None] for k, v in ds[0].items()}

    def overfit(seed: int) -> tuple[dict[str, float], dict[str, float]]:
        torch.manual_seed(seed)
        net = GraspingFieldVAE(16, 16, {"hidden_dim": 16, "num_blocks": 2},
                               {"width": 128, "dropout": 0.0, "skip_width": 256})
        with torch.no_grad():  # a fixed latent: the posterior mean of this grasp
            mu, _ = net.encode(item["object_points"], item["hand_points"])
            latent = torch.cat([mu, net.encode_object(item["object_points"])], dim=1)
        opt = torch.optim.Adam(net.decoder.parameters(), lr=1e-3)
        sched = torch.optim.lr_scheduler.StepLR(opt, step_size=400, gamma=0.3)

        def rec() -> dict[str, torch.Tensor]:
            out = net.decode(item["query_points"], latent)
            return reconstruction_loss(out["hand_sdf"], out["object_sdf"], item["hand_sdf"],
                                       item["object_sdf"], 0.01 * GF_SCALE, mask=True)

        with torch.no_grad():
            first = {k: float(v) / GF_SCALE * 1000 for k, v in rec().items()}
        for _ in range(800):
            terms = rec()
            opt.zero_grad()
            (terms["hand"] + terms["object"]).backward()
            opt.step()
            sched.step()
        with torch.no_grad():
            return first, {k: float(v) / GF_SCALE * 1000 for k, v in rec().items()}  # mm

    # One trajectory is chaotic across CPUs (float rounding differs between MKL code
    # paths): on an AVX2 AMD EPYC, seed 0 at lr 3e-3 stalled at 2.5 mm where an Intel CPU
    # reached < 1 mm. lr 1e-3 is steadier; a second seed is tried only if the first stalls.
    first, final = overfit(0)
    if not (final["hand"] < 1.0 and final["object"] < 1.0):
        first, final = overfit(1)
    assert first["hand"] > 4.0 and first["object"] > 4.0
    assert final["hand"] < 1.0 and final["object"] < 1.0, final


def test_resume_is_bit_exact(fake_dataset: Path, tiny_preset: Path, tmp_path: Path) -> None:
    cfg = load_config(tiny_preset)
    full = Trainer(cfg, fake_dataset, tmp_path / "full", progress=False)
    full.fit()
    first = Trainer(cfg, fake_dataset, tmp_path / "split", progress=False)
    first.fit(stop_at=5)  # interrupted mid-epoch (2 steps per epoch), KL ramping
    second = Trainer(cfg, fake_dataset, tmp_path / "split", progress=False)
    second.fit(resume=True)
    assert second.step == full.step == 8
    a, b = _state(full), _state(second)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    sa, sb = full.optimizer.state_dict()["state"], second.optimizer.state_dict()["state"]
    assert all(torch.equal(sa[i]["exp_avg_sq"], sb[i]["exp_avg_sq"]) for i in sa)
    steps = [json.loads(x)["step"] for x in (tmp_path / "split" / "metrics.jsonl").open()]
    assert steps == sorted(steps)  # the log was truncated at the resume point
    best = load_checkpoint(tmp_path / "full" / "best.safetensors")
    assert best.metadata["hand_model"]["name"] == "fake-capsule"
    assert best.metadata["evaluation"]["val_loss"] > 0


def test_baseline_trains_with_a_hand_layer(tmp_path: Path) -> None:
    from fake_data import FakeHandLayer, write_fake_dataset

    fake_dataset = write_fake_dataset(tmp_path / "one", num_train=1, num_val=1, queries=64)

    cfg = load_config("baseline-cpu")
    cfg["model"].update(object_dim=16, hand_latent_dim=16, encoder={"hidden_dim": 16,
                                                                    "num_blocks": 2})
    cfg["model"]["regressor"]["widths"] = [32]
    cfg["data"].update(object_points=64, hand_points=64, rotate=False)
    cfg["train"].update(batch_size=1, lr=1e-2, log_every=1, val_every=10**6, ckpt_every=10**6)
    trainer = Trainer(cfg, fake_dataset, tmp_path / "bl", steps=60, progress=False,
                      hand_layer=FakeHandLayer())
    trainer.fit()
    recs = [json.loads(x) for x in (tmp_path / "bl" / "metrics.jsonl").open() if '"loss"' in x]
    early = sum(r["vertices_m"] for r in recs[:5]) / 5
    late = sum(r["vertices_m"] for r in recs[-5:]) / 5
    assert late < 0.6 * early, (early, late)
    loaded = load_checkpoint(tmp_path / "bl" / "last.safetensors")
    assert loaded.metadata["training_steps"] == 60


def test_cli_train_command(fake_dataset: Path, tiny_preset: Path, tmp_path: Path) -> None:
    import typer
    from typer.testing import CliRunner

    from training.commands.train import train

    app = typer.Typer()  # the graspfield CLI mounts the same function as `train`
    app.callback()(lambda: None)
    app.command("train")(train)
    res = CliRunner().invoke(app, ["train", "--config", str(tiny_preset), "--data",
                                   str(fake_dataset), "--out", str(tmp_path / "cli"),
                                   "--steps", "2", "--bf16", "--no-progress",
                                   "--set", "train.lr=0.01"])
    assert res.exit_code == 0, res.output
    meta = load_checkpoint(tmp_path / "cli" / "last.safetensors").metadata
    assert meta["training_steps"] == 2 and meta["config"]["train"]["lr"] == 0.01


def test_hand_frame_field_trains_and_resumes_bit_exact(fake_dataset: Path, tiny_preset: Path,
                                                       tmp_path: Path) -> None:
    cfg = load_config(tiny_preset)
    cfg["model"]["decoder"]["hand_frame"] = True
    cfg["model"]["frame_prior"] = {"latent_dim": 4, "hidden": 16}
    cfg["losses"]["free_space"] = {"weight": 1.0, "points": 32, "min_distance_m": 0.02}
    full = Trainer(cfg, fake_dataset, tmp_path / "full", progress=False)
    full.fit()
    first = Trainer(cfg, fake_dataset, tmp_path / "split", progress=False)
    first.fit(stop_at=5)
    second = Trainer(cfg, fake_dataset, tmp_path / "split", progress=False)
    second.fit(resume=True)
    a, b = _state(full), _state(second)
    assert any(k.startswith("frame_prior.") for k in a)
    assert all(torch.equal(a[k], b[k]) for k in a)
    records = [json.loads(x) for x in (tmp_path / "full" / "metrics.jsonl").open()]
    logged = [r for r in records if "frame_m" in r]
    assert logged and all(r["frame_m"] > 0 and "frame_kl" in r and "free_space" in r
                          for r in logged)
    assert any("val_frame_m" in r for r in records) or any(r.get("event") == "val"
                                                           for r in records)


def test_expost_prior_is_fitted_to_the_training_posteriors(fake_dataset: Path) -> None:
    from model.nets.gf_vae import GraspingFieldVAE
    from training.expost import fit_expost_prior

    torch.manual_seed(0)
    net = GraspingFieldVAE.from_config({
        "object_dim": 16, "hand_latent_dim": 8,
        "encoder": {"hidden_dim": 16, "num_blocks": 2, "log_std_offset": -3.0},
        "decoder": {"width": 32, "num_layers": 4, "skip_layer": 2, "skip_width": 80,
                    "hand_frame": True},
        "frame_prior": {"latent_dim": 4, "hidden": 16}})
    code = torch.randn(1, 16)
    before = net.sample_latent(code, 2, seed=1)
    stats = fit_expost_prior(net, fake_dataset, passes=2, temperature=0.5)
    assert stats["samples"] == 8 and stats["temperature"] == 0.5  # 4 train grasps x 2
    assert not torch.equal(net.prior_scale_tril, torch.eye(8))
    after = net.sample_latent(code, 2, seed=1)
    assert not torch.equal(before, after)
    assert torch.equal(after, net.sample_latent(code, 2, seed=1))
    # the draws follow the fitted mean and (scaled) spread
    many = net.sample_latent(code, 4000, seed=2)[:, :8]
    assert torch.allclose(many.mean(0), net.prior_mean, atol=0.05 * float(stats["z_std_mean"]) + 1e-3)


def test_non_finite_step_is_skipped_and_logged(fake_dataset: Path, tiny_preset: Path,
                                               tmp_path: Path) -> None:
    cfg = load_config(tiny_preset)
    trainer = Trainer(cfg, fake_dataset, tmp_path / "run", progress=False)
    original = trainer.compute_losses
    calls = {"n": 0}

    def poisoned(batch, weights, train=True):  # type: ignore[no-untyped-def]
        terms = original(batch, weights, train)
        calls["n"] += 1
        if train and calls["n"] == 3:
            terms["total"] = terms["total"] * float("nan")
        return terms

    trainer.compute_losses = poisoned  # type: ignore[method-assign]
    trainer.fit()
    assert trainer.skipped_steps == 1
    assert all(torch.isfinite(v).all() for v in _state(trainer).values())
    events = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").open()]
    assert any(e.get("event") == "skipped_non_finite" for e in events)


def test_init_from_warm_starts_the_weights_and_keeps_a_new_head_fresh(
        fake_dataset: Path, tiny_preset: Path, tmp_path: Path) -> None:
    """``train.init_from`` copies every fitting tensor; a replaced part head starts fresh;
    a tensor of another shape is refused."""
    import pytest

    cfg = load_config(tiny_preset)
    Trainer(cfg, fake_dataset, tmp_path / "src", progress=False).fit()
    src = load_checkpoint(tmp_path / "src" / "last.safetensors").model.state_dict()
    warm = json.loads(json.dumps(cfg))
    warm["train"]["init_from"] = str(tmp_path / "src" / "last.safetensors")
    warm["model"]["decoder"]["part_hidden"] = 8
    t = Trainer(warm, fake_dataset, tmp_path / "warm", seed=3, progress=False)
    state = t.net.state_dict()
    assert t.init_report["unused"] == ["decoder.branch.part_head.bias",
                                       "decoder.branch.part_head.weight"]
    assert t.init_report["missing"] and all(".part_head." in k for k in t.init_report["missing"])
    assert all(torch.equal(state[k], v) for k, v in src.items() if k in state)
    t.fit()  # and it trains from there
    assert t.step == cfg["train"]["steps"]
    wide = json.loads(json.dumps(warm))
    wide["model"]["decoder"]["width"] = 2 * int(cfg["model"]["decoder"].get("width", 512))
    with pytest.raises(ValueError, match="another shape"):
        Trainer(wide, fake_dataset, tmp_path / "wide", progress=False)


def test_init_modules_copies_only_the_named_modules(
        fake_dataset: Path, tiny_preset: Path, tmp_path: Path) -> None:
    """``train.init_modules``: only those top-level modules are copied, so the others may
    change shape (a wider decoder under a warm encoder); an unknown name is refused."""
    import pytest

    cfg = load_config(tiny_preset)
    Trainer(cfg, fake_dataset, tmp_path / "src", progress=False).fit()
    src = load_checkpoint(tmp_path / "src" / "last.safetensors").model.state_dict()
    warm = json.loads(json.dumps(cfg))
    warm["train"]["init_from"] = str(tmp_path / "src" / "last.safetensors")
    warm["train"]["init_modules"] = ["object_encoder"]
    warm["model"]["decoder"]["width"] = 2 * int(cfg["model"]["decoder"].get("width", 512))
    t = Trainer(warm, fake_dataset, tmp_path / "warm", seed=3, progress=False)
    state = t.net.state_dict()
    copied = [k for k in src if k.startswith("object_encoder.")]
    assert copied and all(torch.equal(state[k], src[k]) for k in copied)
    assert all(k.startswith("object_encoder.") for k in src if k not in t.init_report["missing"]
               and k in state and not k.startswith("bank_"))
    others = [k for k in src if k.startswith("hand_encoder.") and state[k].numel() > 1]
    assert others and not all(torch.equal(state[k], src[k]) for k in others)
    one = json.loads(json.dumps(warm))
    one["train"]["init_modules"] = "object_encoder"  # a lone name, as --set gives it
    state = Trainer(one, fake_dataset, tmp_path / "one", seed=3, progress=False).net.state_dict()
    assert all(torch.equal(state[k], src[k]) for k in copied)
    bad = json.loads(json.dumps(warm))
    bad["train"]["init_modules"] = ["image_encoder"]
    with pytest.raises(ValueError, match="init_modules"):
        Trainer(bad, fake_dataset, tmp_path / "bad", progress=False)
    bad["train"]["init_from"] = None
    with pytest.raises(ValueError, match="needs train.init_from"):
        Trainer(bad, fake_dataset, tmp_path / "bad2", progress=False)


def test_skeleton_part_head_trains_its_joints(fake_dataset: Path, tiny_preset: Path,
                                              tmp_path: Path) -> None:
    """``decoder.part_joints``: the joint head is supervised (``joints`` loss, hand frame)
    and the joint error falls; the checkpoint reloads with the head."""
    cfg = load_config(tiny_preset)
    cfg["model"]["decoder"].update({"hand_frame": True, "part_joints": True, "part_hidden": 16})
    cfg["model"]["frame_prior"] = {"latent_dim": 4, "hidden": 16}
    cfg["train"]["steps"] = 30
    cfg["train"]["lr"] = 3e-3
    t = Trainer(cfg, fake_dataset, tmp_path / "run", progress=False)
    t.fit()
    records = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").open()]
    joints = [r["joints_m"] for r in records if "joints_m" in r]
    assert len(joints) >= 2 and joints[-1] < joints[0]
    assert any("val_joints_m" in r for r in records)
    spreads = [r["val_object_code_std"] for r in records if "val_object_code_std" in r]
    assert spreads and all(s > 0 for s in spreads)  # a live object encoder
    net = load_checkpoint(tmp_path / "run" / "last.safetensors").model
    assert net.decoder.branch.joint_head is not None
    from training.field_eval import evaluate_field

    report = evaluate_field(tmp_path / "run" / "last.safetensors", fake_dataset, split="val",
                            max_grasps=2, draws_per_object=1, max_objects=1, resolution=24)
    assert report.grasps == 2 and report.posterior_std > 0  # two grasps, two posteriors
    assert report.object_code_std != report.object_code_std  # NaN: one object, no spread
    assert 0 < report.joint_error_mm < 1000 and 0 <= report.part_accuracy_percent <= 100


def test_init_from_a_banked_checkpoint_leaves_the_bank_out(
        fake_dataset: Path, tiny_preset: Path, tmp_path: Path) -> None:
    """A checkpoint with a grasp bank (a bundled file) seeds a run: the bank's buffers,
    fitted after training, stay empty in the new network; every weight is copied."""
    from model.checkpoint import save_checkpoint

    cfg = load_config(tiny_preset)
    cfg["model"]["decoder"].update({"hand_frame": True})
    cfg["model"]["frame_prior"] = {"latent_dim": 4, "hidden": 16}
    cfg["train"]["steps"] = 2
    src = Trainer(cfg, fake_dataset, tmp_path / "src", progress=False)
    net = src.net
    k, p = 5, 7
    net.set_bank(torch.randn(k, net.hand_latent_dim), torch.randn(k, 9), torch.randn(k, 4),
                 torch.eye(3).expand(k, 3, 3).clone(), torch.randn(k, p, 3),
                 torch.zeros(p, dtype=torch.int64), 2, hand_pose=torch.randn(k, 55))
    save_checkpoint(tmp_path / "banked.safetensors", net, {"config": cfg})
    warm = json.loads(json.dumps(cfg))
    warm["train"]["init_from"] = str(tmp_path / "banked.safetensors")
    t = Trainer(warm, fake_dataset, tmp_path / "warm", seed=3, progress=False)
    state = t.net.state_dict()
    assert state["bank_z"].shape[0] == 0 and state["bank_hand"].shape[0] == 0
    assert all(torch.equal(state[n], v) for n, v in net.state_dict().items()
               if not n.startswith("bank_"))
    assert all(n.startswith("bank_") for n in t.init_report["missing"])


def test_skeleton_encoder_warm_starts_unchanged_and_its_posteriors_need_the_joints(
        fake_dataset: Path, tiny_preset: Path, tmp_path: Path) -> None:
    """``encoder.skeleton``: warm-started from a run without it, the posterior is the same
    at step 0 (the skeleton MLP's last layer starts at zero); training moves it; fit-prior,
    the grasp bank and eval-field pass the dataset's keypoints; a posterior without them
    is refused with a clear message."""
    import pytest

    from model.hand import load_hand_model
    from training.dataset import GraspShardDataset
    from training.expost import fit_expost_prior, fit_grasp_bank
    from training.field_eval import evaluate_field

    cfg = load_config(tiny_preset)
    cfg["model"]["decoder"].update({"hand_frame": True, "part_joints": True, "part_hidden": 16})
    cfg["model"]["frame_prior"] = {"latent_dim": 4, "hidden": 16}
    cfg["train"]["steps"] = 2
    Trainer(cfg, fake_dataset, tmp_path / "src", progress=False).fit()
    warm = json.loads(json.dumps(cfg))
    warm["model"]["encoder"]["skeleton"] = True
    warm["train"].update({"init_from": str(tmp_path / "src" / "last.safetensors"),
                          "steps": 6, "lr": 3e-3})
    t = Trainer(warm, fake_dataset, tmp_path / "warm", progress=False)
    assert t.init_report["missing"] and all(
        ".skeleton_net." in k or k.startswith("bank_") for k in t.init_report["missing"])
    ds = GraspShardDataset(fake_dataset, "val", queries_per_grasp=0, object_points=256,
                           hand_points=256, with_frame=True)
    item = {k: v[None] for k, v in ds[0].items()}
    frame = (item["hand_rotation"], item["wrist"])
    src = load_checkpoint(tmp_path / "src" / "last.safetensors").model.eval()
    t.net.eval()
    with torch.no_grad():
        before = t.net.posterior_latent(item["object_points"], item["hand_points"], frame,
                                        item["joints"])
        assert torch.equal(before, src.posterior_latent(item["object_points"],
                                                         item["hand_points"], frame))
    with pytest.raises(ValueError, match="skeleton"):
        t.net.posterior_latent(item["object_points"], item["hand_points"], frame)
    t.fit()
    net = load_checkpoint(tmp_path / "warm" / "last.safetensors").model.eval()
    assert net.reads_skeleton
    with torch.no_grad():
        after = net.posterior_latent(item["object_points"], item["hand_points"], frame,
                                     item["joints"])
        moved = net.posterior_latent(item["object_points"], item["hand_points"], frame,
                                     item["joints"] * 1.2)
    assert not torch.equal(after, before) and not torch.equal(after, moved)
    fit_expost_prior(net, fake_dataset, passes=1)
    stats = fit_grasp_bank(net, fake_dataset, neighbours=2, vertex_stride=16,
                           hand=load_hand_model())
    assert stats["bank_size"] == 4 and net.has_bank
    report = evaluate_field(tmp_path / "warm" / "last.safetensors", fake_dataset, split="val",
                            max_grasps=2, draws_per_object=1, max_objects=1, resolution=24)
    assert report.grasps == 2 and 0 < report.joint_error_mm < 1000


def test_reset_skeleton_restores_the_point_cloud_posterior() -> None:
    """``HandEncoder.reset_skeleton``: after a restart the skeleton MLP adds nothing (its
    last layer is zero), whatever its weights were; an encoder without one refuses."""
    import pytest

    from model.nets.pointnet import HandEncoder

    torch.manual_seed(0)
    enc = HandEncoder(8, 4, 16, num_blocks=2, skeleton=True)
    with torch.no_grad():
        for p in enc.skeleton_net.parameters():
            p.normal_()
    pts, code, joints = torch.randn(2, 32, 3), torch.randn(2, 4), torch.randn(2, 21, 3)
    plain = enc.net(pts, code)
    mu, _ = enc(pts, code, joints)
    assert not torch.allclose(mu, plain[:, :8])
    enc.reset_skeleton()
    mu, _ = enc(pts, code, joints)
    assert torch.equal(mu, plain[:, :8])
    with pytest.raises(ValueError, match="no skeleton"):
        HandEncoder(8, 4, 16, num_blocks=2).reset_skeleton()
