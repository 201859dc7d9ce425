"""Weight decay never acts on weight-norm directions (it would shrink |v| without bound)."""

from __future__ import annotations

import torch

from training.train import Trainer


class _Net(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.decoder = torch.nn.Sequential(
            torch.nn.utils.parametrizations.weight_norm(torch.nn.Linear(4, 8)),
            torch.nn.Linear(8, 1))
        self.encoder = torch.nn.Linear(3, 3)


def _groups(net: torch.nn.Module) -> dict[str, float]:
    trainer = Trainer.__new__(Trainer)
    trainer.net = net
    opt = trainer._make_optimizer({"lr": 1e-3, "decoder_weight_decay": 1e-4})
    ids = {id(p): name for name, p in net.named_parameters()}
    return {ids[id(p)]: g["weight_decay"] for g in opt.param_groups for p in g["params"]}


def test_direction_is_not_decayed_magnitude_and_plain_weights_are() -> None:
    decay = _groups(_Net())
    assert decay["decoder.0.parametrizations.weight.original1"] == 0.0  # v
    assert decay["decoder.0.parametrizations.weight.original0"] == 1e-4  # g
    assert decay["decoder.1.weight"] == 1e-4
    assert decay["encoder.weight"] == 0.0


def test_direction_norm_survives_steps_where_only_decay_would_act() -> None:
    """Zero loss gradient (the regime of a converged direction): |v| must not shrink.

    With v in the decayed group Adam turns the decay alone into a step of ~lr per
    coordinate, and 300 steps at 1e-3 take the rows (|v| ~ 0.2-0.65) most of the way to 0.
    """
    torch.manual_seed(0)
    net = _Net()
    layer = net.decoder[0]
    trainer = Trainer.__new__(Trainer)
    trainer.net = net
    opt = trainer._make_optimizer({"lr": 1e-3, "decoder_weight_decay": 1e-4})
    v0 = layer.parametrizations.weight.original1.detach().norm(dim=1).clone()
    x = torch.randn(64, 4)
    for _ in range(300):
        opt.zero_grad()
        (0.0 * net.decoder(x)).sum().backward()
        opt.step()
    v1 = layer.parametrizations.weight.original1.detach().norm(dim=1)
    assert torch.allclose(v1, v0)
