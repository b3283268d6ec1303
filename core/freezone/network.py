"""FZNet: the free-zone network (docs/method.md, section A), torch only.

Two ResNet-PointNet encoders (Occupancy-Networks style) and a DeepSDF-style decoder:

* scene encoder: scene surface points (B, Ns, 3) -> scene latent (B, latent);
* body encoder: scanned body points (B, Nb, 3), conditioned on the scene latent (broadcast and
  concatenated to every point feature right after the input layer) -> body latent (B, latent);
* decoder: [scene latent, body latent, xyz] -> 2 channels per query, weight-norm linear layers,
  ReLU, dropout in training, one skip connection that re-concatenates the input, tanh output.

All coordinates are in the world frame's axes, centred on the pelvis (``centre_world``), metres,
not scaled. Output channels (see ``FZNetConfig``): 0 = SIGNED distance to the body surface
(negative inside the body), 1 = SIGNED distance to the scene (negative inside furniture), metres;
the training loss truncates both to [-clamp, clamp] (DeepSDF), so values beyond mean only
"at least that far outside / inside".

The decoder's first and skip layers see ``[latent, xyz]``; the latent part of those products is
the same for every query of a sample, so it is computed once per sample (``Decoder.forward``),
which is exactly the concatenation but (latent + 3) / 3 times cheaper for those layers.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import cast

import torch
from torch import nn
from torch.nn import functional as F

from ..errors import ParameterError


def check_config_keys(cls, d: dict, what: str) -> None:
    """``ParameterError`` naming the keys of ``d`` that are not fields of the dataclass ``cls``."""
    unknown = set(d) - {f.name for f in fields(cls)}
    if unknown:
        raise ParameterError(f"unknown {what} keys: {', '.join(sorted(unknown))}")


@dataclass
class FZNetConfig:
    """Sizes of the network and of its inputs. The reference's sizes are in
    brackets; the defaults are CPU sizes (see assets/fznet/MODEL_CARD.md for the trade-off).

    hidden: ResNet-PointNet hidden width [256]. latent: each encoder's output size [256].
    blocks: ResNet-FC blocks per encoder [5].
    dec_width: decoder width [512]. dec_layers: hidden decoder layers [8].
    skip_at: index of the decoder layer that re-concatenates the input [4].
    dropout: decoder dropout in training [0.2].
    scene_points / body_points: encoder input sizes [4096 / 1024].
    clamp: the loss compares distances clamped to [-clamp, clamp] (signed) or min(., clamp)
    (unsigned), metres (the reference clamps SQUARED distances at 0.1 m^2).
    signed: channels are signed distances (negative inside the body / the scene); the
    reference uses unsigned squared distances.
    pe_freqs: Fourier features of the query xyz for the decoder, sin / cos(2^k pi xyz) for
    k < pe_freqs (0: plain xyz as in DeepSDF); they counter the spectral bias of a small MLP.
    """

    hidden: int = 128
    latent: int = 128
    blocks: int = 5
    dec_width: int = 256
    dec_layers: int = 4
    skip_at: int = 2
    dropout: float = 0.2
    scene_points: int = 2048
    body_points: int = 512
    clamp: float = 0.1
    signed: bool = True
    pe_freqs: int = 6
    version: int = 1

    def __post_init__(self):
        for name in ("hidden", "latent", "blocks", "dec_width", "dec_layers", "scene_points", "body_points"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ParameterError(f"FZNetConfig.{name} must be a positive integer, got {v!r}")
        if not (0 <= int(self.skip_at) < int(self.dec_layers)) and self.skip_at != -1:
            raise ParameterError(f"FZNetConfig.skip_at must be in [0, dec_layers) or -1, got {self.skip_at}")
        if not (0.0 <= float(self.dropout) < 1.0):
            raise ParameterError(f"FZNetConfig.dropout must be in [0, 1), got {self.dropout}")
        if isinstance(self.pe_freqs, bool) or not isinstance(self.pe_freqs, int) or not (0 <= self.pe_freqs <= 12):
            raise ParameterError(f"FZNetConfig.pe_freqs must be an integer in [0, 12], got {self.pe_freqs!r}")
        if not (float(self.clamp) > 0.0):
            raise ParameterError(f"FZNetConfig.clamp must be > 0, got {self.clamp}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "FZNetConfig":
        check_config_keys(cls, d, "FZNet config")
        return cls(**d)


# -- encoders ----------------------------------------------------------------------------------
class ResnetBlockFC(nn.Module):
    """Pre-activation residual block: x_s + fc_1(relu(fc_0(relu(x)))), fc_1 initialised to zero,
    a linear (bias-free) shortcut when the sizes differ."""

    def __init__(self, size_in: int, size_out: int, size_h: int | None = None):
        super().__init__()
        size_h = size_h or min(size_in, size_out)
        self.fc_0 = nn.Linear(size_in, size_h)
        self.fc_1 = nn.Linear(size_h, size_out)
        nn.init.zeros_(self.fc_1.weight)
        self.shortcut = nn.Linear(size_in, size_out, bias=False) if size_in != size_out else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        net = self.fc_0(F.relu(x))
        dx = self.fc_1(F.relu(net))
        x_s = self.shortcut(x) if self.shortcut is not None else x
        return x_s + dx


class ResnetPointNet(nn.Module):
    """ResNet-PointNet (Occupancy Networks): fc_pos 3 -> 2h, ``blocks`` ResNet-FC blocks 2h -> h
    with max-pool + concat after every block but the last, a final max-pool, fc_c h -> c_dim.

    cond_dim > 0: a (B, cond_dim) conditioning vector is broadcast and concatenated to every
    point feature right after fc_pos (the body encoder gets the scene latent this way).
    """

    def __init__(self, c_dim: int, hidden: int, blocks: int = 5, cond_dim: int = 0):
        super().__init__()
        self.cond_dim = int(cond_dim)
        self.fc_pos = nn.Linear(3, 2 * hidden)
        self.blocks = nn.ModuleList([ResnetBlockFC(2 * hidden + (self.cond_dim if i == 0 else 0), hidden)
                                     for i in range(blocks)])
        self.fc_c = nn.Linear(hidden, c_dim)

    def forward(self, points: torch.Tensor, cond: torch.Tensor | None = None) -> torch.Tensor:
        """points: (B, N, 3) centred world-axis coordinates, metres; cond: (B, cond_dim) or None.
        Returns (B, c_dim)."""
        net = self.fc_pos(points)
        if self.cond_dim:
            if cond is None:
                raise ParameterError("this encoder is conditioned: pass cond (B, cond_dim)")
            net = torch.cat([net, cond[:, None, :].expand(-1, net.shape[1], -1)], dim=-1)
        for i, block in enumerate(self.blocks):
            if i > 0:
                pooled = net.max(dim=1, keepdim=True)[0].expand_as(net)
                net = torch.cat([net, pooled], dim=-1)
            net = block(net)
        return self.fc_c(F.relu(net.max(dim=1)[0]))


# -- decoder -----------------------------------------------------------------------------------
class WNLinear(nn.Module):
    """Weight-normalised linear layer: W = g * v / ||v||_row (Salimans & Kingma), plain params
    ``v`` (out, in), ``g`` (out,), ``bias`` (out,)."""

    def __init__(self, size_in: int, size_out: int):
        super().__init__()
        lin = nn.Linear(size_in, size_out)
        self.v = nn.Parameter(lin.weight.detach().clone())
        self.g = nn.Parameter(lin.weight.detach().norm(dim=1).clone())
        self.bias = nn.Parameter(lin.bias.detach().clone())

    def weight(self) -> torch.Tensor:
        return self.g[:, None] * self.v / self.v.norm(dim=1, keepdim=True).clamp_min(1e-12)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.linear(x, self.weight(), self.bias)


class Decoder(nn.Module):
    """DeepSDF-style decoder on [latent (L), xyz (3)]: ``layers`` hidden weight-norm layers of
    ``width``, layer ``skip_at`` takes [previous, latent, xyz], ReLU + dropout after each hidden
    layer (dropout only in training), a weight-norm output layer width -> out_dim, tanh."""

    freqs: torch.Tensor  # a buffer (register_buffer), declared for the type checker

    def __init__(self, latent_dim: int, width: int, layers: int, skip_at: int, dropout: float, out_dim: int = 2,
                 pe_freqs: int = 0):
        super().__init__()
        self.latent_dim, self.skip_at, self.dropout = int(latent_dim), int(skip_at), float(dropout)
        self.pe_freqs = int(pe_freqs)
        self.register_buffer("freqs", (2.0 ** torch.arange(self.pe_freqs)) * math.pi, persistent=False)
        in_dim = latent_dim + 3 + 6 * self.pe_freqs
        self.hidden = nn.ModuleList()
        for i in range(layers):
            size_in = in_dim if i == 0 else width + (in_dim if i == self.skip_at and i > 0 else 0)
            self.hidden.append(WNLinear(size_in, width))
        self.out = WNLinear(width, out_dim)

    def _input_layer(self, layer: WNLinear, latent: torch.Tensor, xyz: torch.Tensor, prev: torch.Tensor | None):
        """layer([prev, latent, xyz]) with the latent product computed once per sample."""
        w = layer.weight()
        k = 0 if prev is None else prev.shape[-1]
        w_prev, w_lat, w_xyz = w[:, :k], w[:, k:k + self.latent_dim], w[:, k + self.latent_dim:]
        const = F.linear(latent, w_lat, layer.bias)[:, None, :]          # (B, 1, width)
        out = torch.matmul(xyz, w_xyz.t()) + const
        if prev is not None:
            out = out + torch.matmul(prev, w_prev.t())
        return out

    def encode_xyz(self, xyz: torch.Tensor) -> torch.Tensor:
        """xyz, plus its Fourier features when ``pe_freqs`` > 0."""
        if not self.pe_freqs:
            return xyz
        a = (xyz[..., None] * self.freqs).flatten(-2)
        return torch.cat([xyz, torch.sin(a), torch.cos(a)], dim=-1)

    def forward(self, latent: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        """latent: (B, L); xyz: (B, Q, 3) -> (B, Q, out_dim) in (-1, 1)."""
        xyz = self.encode_xyz(xyz)
        x = None
        for i, layer in enumerate(self.hidden):
            if i == 0:
                x = self._input_layer(cast(WNLinear, layer), latent, xyz, None)
            elif i == self.skip_at:
                x = self._input_layer(cast(WNLinear, layer), latent, xyz, x)
            else:
                x = layer(x)
            x = F.relu(x)
            if self.dropout > 0 and self.training:
                x = F.dropout(x, p=self.dropout, training=True)
        return torch.tanh(self.out(x))


class FZNet(nn.Module):
    """The free-zone network. Inputs and queries: (B, N, 3) pelvis-centred coordinates in the
    world frame's axes, metres. ``forward`` -> (B, Q, 2): signed distance to the body and to the
    scene (see module docstring)."""

    # set by ``inference.load_fznet`` on a loaded model: the weights file's info block and path
    info: dict
    weights_path: Path

    def __init__(self, config: FZNetConfig | None = None):
        super().__init__()
        self.config = config or FZNetConfig()
        c = self.config
        self.scene_encoder = ResnetPointNet(c.latent, c.hidden, c.blocks)
        self.body_encoder = ResnetPointNet(c.latent, c.hidden, c.blocks, cond_dim=c.latent)
        self.decoder = Decoder(2 * c.latent, c.dec_width, c.dec_layers, c.skip_at, c.dropout, pe_freqs=c.pe_freqs)

    def encode_scene(self, scene_points: torch.Tensor) -> torch.Tensor:
        return self.scene_encoder(scene_points)

    def encode_body(self, body_points: torch.Tensor, scene_latent: torch.Tensor) -> torch.Tensor:
        return self.body_encoder(body_points, scene_latent)

    def latent(self, scene_points: torch.Tensor, body_points: torch.Tensor) -> torch.Tensor:
        """(B, 2 * latent) = [scene latent, body latent]."""
        zs = self.encode_scene(scene_points)
        return torch.cat([zs, self.encode_body(body_points, zs)], dim=-1)

    def decode(self, latent: torch.Tensor, queries: torch.Tensor) -> torch.Tensor:
        return self.decoder(latent, queries)

    def forward(self, scene_points, body_points, queries) -> torch.Tensor:
        return self.decode(self.latent(scene_points, body_points), queries)


def fz_loss(pred: torch.Tensor, target: torch.Tensor, clamp: float, symmetric: bool = True) -> torch.Tensor:
    """L1 between the clamped prediction and the clamped target, both channels, mean over
    batch x queries x channels. ``symmetric`` (signed distances): clamp to [-clamp, clamp]
    (DeepSDF's truncation); otherwise min(., clamp) only (the reference's unsigned distances)."""
    lo = -clamp if symmetric else None
    return (torch.clamp(pred, min=lo, max=clamp) - torch.clamp(target, min=lo, max=clamp)).abs().mean()


def count_parameters(model: nn.Module) -> int:
    return int(sum(p.numel() for p in model.parameters()))


__all__ = ["FZNet", "FZNetConfig", "ResnetPointNet", "ResnetBlockFC", "Decoder", "WNLinear", "fz_loss",
           "count_parameters"]

