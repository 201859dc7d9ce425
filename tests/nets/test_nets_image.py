"""Image GF networks: shapes, torchvision-compatible names, local weight loading."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

from model.config import load_config
from model.nets import build_model
from model.nets.decoder import GraspFieldDecoder, TwoBranchDecoder
from model.nets.image import ImageGraspField, ResNet18Encoder, load_resnet18_weights

# torchvision.models.resnet18().state_dict() key layout (first and last keys of each kind).
TORCHVISION_KEYS = {
    "conv1.weight", "bn1.weight", "bn1.bias", "bn1.running_mean", "bn1.running_var",
    "bn1.num_batches_tracked", "layer1.0.conv1.weight", "layer1.1.bn2.bias",
    "layer2.0.downsample.0.weight", "layer2.0.downsample.1.running_var",
    "layer3.0.downsample.1.weight", "layer4.1.conv2.weight", "fc.weight", "fc.bias",
}


def _tiny(cfg_name: str) -> dict:
    cfg = load_config(cfg_name)
    cfg["model"]["image_encoder"] = {"base_width": 8}
    cfg["model"]["decoder"].update(width=32, num_layers=4, skip_layer=2, skip_width=400)
    return cfg


def test_resnet18_has_torchvision_layout_and_parameter_count() -> None:
    enc = ResNet18Encoder(code_dim=1000, base_width=64)
    keys = set(enc.state_dict())
    assert TORCHVISION_KEYS <= keys
    assert len(keys) == 122  # torchvision resnet18: 102 tensors + 20 num_batches_tracked
    # torchvision's resnet18 has 11,689,512 parameters with the 1000-way fc.
    assert sum(p.numel() for p in enc.parameters()) == 11_689_512
    assert enc(torch.rand(2, 3, 64, 64)).shape == (2, 1000)


@pytest.mark.parametrize("preset,decoder_type,latent", [
    ("gf-recon-cpu", GraspFieldDecoder, 256),
    ("gf-recon-2de-cpu", TwoBranchDecoder, 256),
    ("gf-recon-known-object-cpu", GraspFieldDecoder, 256),
])
def test_image_field_shapes(preset: str, decoder_type: type, latent: int) -> None:
    net = build_model(_tiny(preset))
    assert isinstance(net, ImageGraspField) and isinstance(net.decoder, decoder_type)
    assert net.latent_dim == latent
    image, q = torch.rand(2, 3, 64, 64), torch.rand(2, 50, 3) - 0.5
    obj = torch.rand(2, 40, 3) if net.needs_object else None
    out = net(image, q, obj)
    assert out["hand_sdf"].shape == (2, 50) and out["object_sdf"].shape == (2, 50)
    assert out["part_logits"].shape == (2, 50, 6)
    assert float(out["hand_sdf"].detach().abs().max()) < 0.1  # sdf_scale * tanh
    assert net.encode(image, obj).shape == (2, latent)


def test_known_object_variant_uses_the_object_and_requires_it() -> None:
    torch.manual_seed(0)
    net = build_model(_tiny("gf-recon-known-object-cpu")).eval()
    assert net.image_dim == 128 and net.object_dim == 128
    image = torch.rand(1, 3, 64, 64)
    a = net.encode(image, torch.rand(1, 40, 3))
    b = net.encode(image, torch.rand(1, 40, 3) + 1.0)
    assert torch.equal(a[:, :128], b[:, :128]) and not torch.equal(a[:, 128:], b[:, 128:])
    with pytest.raises(ValueError, match="object_points"):
        net.encode(image)


def test_hand_frame_decoder_is_refused() -> None:
    cfg = _tiny("gf-recon-cpu")
    cfg["model"]["decoder"]["hand_frame"] = True
    with pytest.raises(ValueError, match="hand-root-centric"):
        build_model(cfg)


def _torchvision_like_state(seed: int = 0) -> dict[str, torch.Tensor]:
    torch.manual_seed(seed)
    return {k: v.clone() for k, v in ResNet18Encoder(1000, 64).state_dict().items()}


def test_load_weights_from_safetensors_skips_fc(tmp_path: Path) -> None:
    state = _torchvision_like_state()
    state = {f"module.{k}": v for k, v in state.items()}  # a DDP-saved file
    path = tmp_path / "resnet18.safetensors"
    save_file(state, str(path))
    enc = ResNet18Encoder(256, 64)
    report = load_resnet18_weights(enc, path)
    assert "module.fc.weight" in report["skipped"] and len(report["loaded"]) == 120
    assert report["missing"] == ["fc.weight", "fc.bias"]
    assert torch.equal(enc.layer3[1].conv2.weight, state["module.layer3.1.conv2.weight"])


def test_load_weights_from_a_weights_only_torch_file(tmp_path: Path) -> None:
    state = _torchvision_like_state(1)
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    enc = ResNet18Encoder(256, 64)
    report = load_resnet18_weights(enc, path)
    assert len(report["loaded"]) == 120
    assert torch.equal(enc.conv1.weight, state["conv1.weight"])


class _Payload:
    def __reduce__(self):  # what a malicious "checkpoint" would run on unpickling
        return (print, ("pwned",))


def test_load_weights_refuses_pickled_code(tmp_path: Path) -> None:
    path = tmp_path / "evil.pth"
    with path.open("wb") as fh:
        pickle.dump({"conv1.weight": _Payload()}, fh)
    with pytest.raises(pickle.UnpicklingError):
        load_resnet18_weights(ResNet18Encoder(16, 64), path)


def test_pretrained_path_in_config_is_loaded(tmp_path: Path) -> None:
    state = _torchvision_like_state(2)
    path = tmp_path / "r18.safetensors"
    save_file(state, str(path))
    cfg = load_config("gf-recon-paper")
    cfg["model"]["image_encoder"]["pretrained"] = str(path)
    cfg["model"]["decoder"].update(width=32, num_layers=2, skip_layer=0)
    net = build_model(cfg)
    assert torch.equal(net.image_encoder.layer1[0].conv1.weight, state["layer1.0.conv1.weight"])


def test_joint_head_regresses_joints_from_the_image_code() -> None:
    cfg = _tiny("gf-recon-cpu")
    cfg["model"]["joint_head"] = {"hidden": 16}
    net = build_model(cfg)
    assert isinstance(net, ImageGraspField) and net.joint_head is not None
    image, queries = torch.rand(2, 3, 64, 64), torch.rand(2, 5, 3)
    out = net(image, queries)
    assert out["hand_joints"].shape == (2, 21, 3)
    latent = net.encode(image)
    torch.testing.assert_close(net.predict_joints(latent), out["hand_joints"])
    # The joint loss reaches the image encoder (the point of the head).
    out["hand_joints"].square().sum().backward()
    assert net.image_encoder.fc.weight.grad is not None
    assert float(net.image_encoder.fc.weight.grad.abs().sum()) > 0
    linear = _tiny("gf-recon-cpu")
    linear["model"]["joint_head"] = {}  # default: one linear layer (cannot die)
    head = build_model(linear).joint_head
    assert isinstance(head, torch.nn.Linear) and head.out_features == 63
    plain = build_model(_tiny("gf-recon-cpu"))
    assert "hand_joints" not in plain(image, queries)
    with pytest.raises(ValueError, match="joint_head"):
        plain.predict_joints(plain.encode(image))
