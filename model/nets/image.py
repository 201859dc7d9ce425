"""Image-conditioned grasping field: ResNet-18 image encoder + the GF decoder.

The paper's reconstruction network (§3.3 and appendix): a ResNet-18 (ImageNet-pretrained
in the paper) whose last layer is replaced to give a 256-d code; the decoder
(:func:`model.nets.decoder.build_decoder`, one branch or the two-branch "2De") maps a
query point and the code to the hand SDF, the object SDF and 6 part logits. With a known
object (the paper's FHB setting) the image code is 128-d and a ResNet-PointNet encodes the
object's surface points (in its own normalised pose) into another 128-d code; the decoder
latent is their concatenation.

Frame: reconstruction is **hand-root-centric**. Query points are in the camera frame
(OpenCV axes: x right, y down, z forward), relative to the hand's root joint (the wrist),
in metres × ``GF_SCALE``; SDFs in GF units. The image is the crop around hand and object
(:mod:`model.pipeline.image_io`), RGB in [0, 1], ``(B, 3, S, S)``.

Pretrained weights: :func:`load_resnet18_weights` reads a torchvision-format ResNet-18
state dict from a **local** file (``.safetensors``, or a ``torch.save`` file read with
``weights_only=True``, which refuses pickled code). Nothing is ever downloaded.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from model.nets.decoder import NUM_JOINTS, build_decoder
from model.nets.pointnet import ResnetPointnet

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def _conv3x3(c_in: int, c_out: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, kernel_size=3, stride=stride, padding=1, bias=False)


class BasicBlock(nn.Module):
    """torchvision's ResNet ``BasicBlock`` (same attribute names, so weights load)."""

    expansion = 1

    def __init__(self, c_in: int, c_out: int, stride: int = 1):
        super().__init__()
        self.conv1 = _conv3x3(c_in, c_out, stride)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = _conv3x3(c_out, c_out)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.downsample: nn.Module | None = None
        if stride != 1 or c_in != c_out:
            self.downsample = nn.Sequential(
                nn.Conv2d(c_in, c_out, kernel_size=1, stride=stride, bias=False),
                nn.BatchNorm2d(c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, c_in, H, W) -> (B, c_out, H / stride, W / stride)."""
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18Encoder(nn.Module):
    """ResNet-18 with its classifier replaced by a ``code_dim`` linear layer.

    Module names follow ``torchvision.models.resnet18`` (``conv1``, ``bn1``, ``layer1`` …
    ``layer4``, ``fc``), so a torchvision state dict loads into every layer but ``fc``.

    Parameters
    ----------
    code_dim : int
        Output code width (256; 128 with a known object).
    base_width : int
        Channels of the first stage (64 as in ResNet-18; the stages have 1, 2, 4, 8 ×).
        Only 64 can take ImageNet weights; smaller widths are for CPU-sized models.
    """

    def __init__(self, code_dim: int = 256, base_width: int = 64):
        super().__init__()
        w = int(base_width)
        self.base_width = w
        self.conv1 = nn.Conv2d(3, w, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(w)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self.layer1 = nn.Sequential(BasicBlock(w, w), BasicBlock(w, w))
        self.layer2 = nn.Sequential(BasicBlock(w, 2 * w, 2), BasicBlock(2 * w, 2 * w))
        self.layer3 = nn.Sequential(BasicBlock(2 * w, 4 * w, 2), BasicBlock(4 * w, 4 * w))
        self.layer4 = nn.Sequential(BasicBlock(4 * w, 8 * w, 2), BasicBlock(8 * w, 8 * w))
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(8 * w, code_dim)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).reshape(1, 3, 1, 1),
                             persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).reshape(1, 3, 1, 1),
                             persistent=False)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        for m in self.modules():  # torchvision's zero_init_residual: blocks start as identity
            if isinstance(m, BasicBlock):
                nn.init.zeros_(m.bn2.weight)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """RGB (B, 3, H, W) in [0, 1] -> code (B, code_dim); ImageNet normalisation inside."""
        x = (image - self.mean) / self.std
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return self.fc(torch.flatten(self.avgpool(x), 1))


def load_resnet18_weights(encoder: ResNet18Encoder, path: str | Path) -> dict[str, list[str]]:
    """Load a torchvision-format ResNet-18 state dict (e.g. ImageNet weights) from a local file.

    ``fc.*`` (the 1000-way classifier) and keys of other shapes are skipped; a
    ``module.`` prefix (DDP) is removed. ``.safetensors`` files are read with safetensors;
    anything else with ``torch.load(..., weights_only=True)``, which refuses pickled code.

    Parameters
    ----------
    encoder : ResNet18Encoder
        Must have ``base_width == 64`` for the shapes to match.
    path : str or Path
        Local file; nothing is downloaded.

    Returns
    -------
    dict
        ``loaded``, ``skipped`` (in the file, not loaded) and ``missing`` (in the encoder,
        not in the file) key lists.
    """
    path = Path(path)
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        state = load_file(str(path), device="cpu")
    else:
        # weights_only=True: tensors and plain containers only, never pickled code.
        state = torch.load(str(path), map_location="cpu", weights_only=True)  # noqa: TID251
        if isinstance(state, Mapping) and "state_dict" in state:
            state = state["state_dict"]
    if not isinstance(state, Mapping):
        raise ValueError(f"{path}: expected a state dict, got {type(state).__name__}")
    own = encoder.state_dict()
    usable, skipped = {}, []
    for key, value in state.items():
        name = key[len("module."):] if key.startswith("module.") else key
        if (name.startswith("fc.") or name not in own or not torch.is_tensor(value)
                or own[name].shape != value.shape):
            skipped.append(key)
            continue
        usable[name] = value
    encoder.load_state_dict(usable, strict=False)
    missing = [k for k in own if k not in usable]
    return {"loaded": sorted(usable), "skipped": sorted(skipped), "missing": missing}


class ImageGraspField(nn.Module):
    """The image GF: one RGB crop (and optionally a known object) -> grasping field.

    Parameters
    ----------
    image_dim : int
        Image code width (256; 128 with a known object).
    image_encoder : mapping, optional
        ``base_width`` (64) of :class:`ResNet18Encoder`; ``pretrained`` (a local path to
        torchvision ResNet-18 weights, loaded at construction when given).
    known_object : mapping, optional
        With it, an object encoder (ResNet-PointNet: ``code_dim`` 128, ``hidden_dim`` 128,
        ``num_blocks`` 5) reads the object's surface points; the decoder latent is
        ``[image code, object code]``. None: image only (the paper's ObMan setting).
    decoder : mapping, optional
        :func:`model.nets.decoder.build_decoder` config (``branches`` 1 or 2 = "2De").
        ``hand_frame`` is not supported here (the frame is already hand-root-centric).
    joint_head : mapping, optional
        With it, a linear layer (``hidden`` 0, the default; > 0: an MLP with one ReLU layer
        that wide) regresses the 21 hand joints (GF units, hand-root camera frame) from the
        image code, output ``hand_joints``: the trainer's
        joint loss (``losses.joints``) then supervises the image encoder directly with the
        hand pose, a denser signal than the SDFs alone. The decoder's linear part head is
        kept (the decoder's own ``part_joints`` head also reads the latent, but its
        skeleton-aware part features cost ~35 % of a CPU training step). Measured: a
        two-hidden-layer MLP head died (all ReLUs off, zero gradient into the encoder) within
        the first 1,000 steps at lr 1e-3 and 2e-3; the linear head cannot.
    """

    def __init__(self, image_dim: int = 256, image_encoder: Mapping[str, Any] | None = None,
                 known_object: Mapping[str, Any] | None = None,
                 decoder: Mapping[str, Any] | None = None,
                 joint_head: Mapping[str, Any] | None = None):
        super().__init__()
        enc = dict(image_encoder or {})
        self.image_dim = int(image_dim)
        self.image_encoder = ResNet18Encoder(self.image_dim, int(enc.get("base_width", 64)))
        if enc.get("pretrained"):
            load_resnet18_weights(self.image_encoder, enc["pretrained"])
        self.object_dim = 0
        self.object_encoder: ResnetPointnet | None = None
        if known_object:
            obj = dict(known_object)
            self.object_dim = int(obj.get("code_dim", 128))
            self.object_encoder = ResnetPointnet(self.object_dim, int(obj.get("hidden_dim", 128)),
                                                 num_blocks=int(obj.get("num_blocks", 5)))
        dec = dict(decoder or {})
        if dec.pop("hand_frame", False):
            raise ValueError("the image GF is hand-root-centric; decoder.hand_frame is not "
                             "supported")
        self.latent_dim = self.image_dim + self.object_dim
        self.decoder = build_decoder(self.latent_dim, dec)
        self.joint_head: nn.Module | None = None
        if joint_head is not None:
            hidden = int(dict(joint_head).get("hidden", 0))
            self.joint_head = (nn.Linear(self.latent_dim, 3 * NUM_JOINTS) if hidden <= 0 else
                               nn.Sequential(nn.Linear(self.latent_dim, hidden), nn.ReLU(),
                                             nn.Linear(hidden, 3 * NUM_JOINTS)))

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> ImageGraspField:
        """Build from a ``model`` config section (``type: gf_image``)."""
        return cls(image_dim=int(cfg.get("image_dim", 256)),
                   image_encoder=cfg.get("image_encoder"),
                   known_object=cfg.get("known_object"),
                   decoder=cfg.get("decoder"), joint_head=cfg.get("joint_head"))

    @property
    def needs_object(self) -> bool:
        """True for the known-object variant (``object_points`` required)."""
        return self.object_encoder is not None

    def encode(self, image: torch.Tensor, object_points: torch.Tensor | None = None
               ) -> torch.Tensor:
        """Decoder latent of an image (and the known object).

        Parameters
        ----------
        image : (B, 3, S, S) float, RGB in [0, 1], the crop around hand and object
        object_points : (B, N, 3) float, GF units, optional
            Object surface points in the object's own (normalised) frame; required by the
            known-object variant, ignored otherwise.

        Returns
        -------
        (B, latent_dim) float
        """
        code = self.image_encoder(image)
        if self.object_encoder is None:
            return code
        if object_points is None:
            raise ValueError("this checkpoint is the known-object variant: pass object_points")
        return torch.cat([code, self.object_encoder(object_points.to(code))], dim=1)

    def decode(self, query_points: torch.Tensor, latent: torch.Tensor) -> dict[str, torch.Tensor]:
        """``hand_sdf``, ``object_sdf`` (B, Q) GF units and ``part_logits`` (B, Q, 6) at
        query points (B, Q, 3) of the hand-root-centric camera frame (GF units)."""
        return self.decoder(query_points, latent)

    def predict_joints(self, latent: torch.Tensor) -> torch.Tensor:
        """(B, latent_dim) -> (B, 21, 3) hand joints, GF units, hand-root camera frame
        (needs ``joint_head``)."""
        if self.joint_head is None:
            raise ValueError("this network has no joint_head")
        return self.joint_head(latent).reshape(latent.shape[0], NUM_JOINTS, 3)

    def forward(self, image: torch.Tensor, query_points: torch.Tensor,
                object_points: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Training pass: :meth:`encode` then :meth:`decode` (same shapes and units), plus
        ``hand_joints`` (B, 21, 3) with a ``joint_head``."""
        latent = self.encode(image, object_points)
        out = dict(self.decode(query_points, latent))
        if self.joint_head is not None and "hand_joints" not in out:
            out["hand_joints"] = self.predict_joints(latent)
        return out
