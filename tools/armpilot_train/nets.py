"""Training-only networks and losses: the VAE-GAN discriminator, a sequence form of the
controller (TorchScript, sharing the exported controller's parameters), the MDN loss."""

from __future__ import annotations

import math
import os
import sys
from typing import List

import torch
from torch import nn

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_export.model import Controller  # noqa: E402


class Discriminator(nn.Module):
    """Larsen et al.'s discriminator: 4 convs 5x5 (stride 1, 2, 2, 2) then a linear layer.
    ``features`` is the third conv's output, where the reconstruction is compared."""

    def __init__(self, channels=(32, 128, 256, 256), image_size: int = 128):
        super().__init__()
        c = channels
        self.c1 = nn.Sequential(nn.Conv2d(3, c[0], 5, 1, 2), nn.ReLU())
        self.c2 = nn.Sequential(nn.Conv2d(c[0], c[1], 5, 2, 2), nn.BatchNorm2d(c[1]), nn.ReLU())
        self.c3 = nn.Sequential(nn.Conv2d(c[1], c[2], 5, 2, 2), nn.BatchNorm2d(c[2]), nn.ReLU())
        self.c4 = nn.Sequential(nn.Conv2d(c[2], c[3], 5, 2, 2), nn.BatchNorm2d(c[3]), nn.ReLU())
        side = image_size // 8
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(c[3] * side * side, 512), nn.ReLU(), nn.Linear(512, 1))

    def forward(self, x: torch.Tensor):
        f3 = self.c3(self.c2(self.c1(x)))
        return self.fc(self.c4(f3)), f3


@torch.jit.script
def _sequence(features: torch.Tensor, ws: List[torch.Tensor], gate_w: List[torch.Tensor],
              gate_b: List[torch.Tensor], cell_w: List[torch.Tensor], cell_b: List[torch.Tensor],
              n: int, f: int) -> torch.Tensor:
    """The LSTM layers over all steps: (B, S, F) -> the concatenated layer outputs (B, S, L*n).
    Per layer: the input weight ``ws[k]`` (4n, F [+ n] + n), the four gate LayerNorms'
    gains and shifts stacked as (4, n), the cell LayerNorm's (n,). The four gates are
    normalised in one call, and a layer's [below, h] projection is one matmul (measured
    ~12 % faster than a call per gate on one core, same numbers to 1e-6)."""
    b, s = features.shape[0], features.shape[1]
    layers = len(ws)
    xw: List[torch.Tensor] = []
    rec: List[torch.Tensor] = []
    hs: List[torch.Tensor] = []
    cs: List[torch.Tensor] = []
    for k in range(layers):
        xw.append(torch.matmul(features, ws[k][:, :f].t()))
        rec.append(ws[k][:, f:].t().contiguous())
        hs.append(features.new_zeros(b, n))
        cs.append(features.new_zeros(b, n))
    outs: List[torch.Tensor] = []
    for t in range(s):
        below = features.new_zeros(b, n)
        layer_out: List[torch.Tensor] = []
        for k in range(layers):
            if k > 0:
                pre = xw[k][:, t] + torch.matmul(torch.cat([below, hs[k]], 1), rec[k])
            else:
                pre = xw[k][:, t] + torch.matmul(hs[k], rec[k])
            g = torch.layer_norm(pre.view(b, 4, n), [n], None, None, 1e-5) * gate_w[k] + gate_b[k]
            sg = torch.sigmoid(g)
            c_new = sg[:, 1] * cs[k] + sg[:, 0] * torch.tanh(g[:, 2])
            h_new = sg[:, 3] * torch.tanh(torch.layer_norm(c_new, [n], cell_w[k], cell_b[k], 1e-5))
            hs[k] = h_new
            cs[k] = c_new
            layer_out.append(h_new)
            below = h_new
        outs.append(torch.cat(layer_out, dim=1))
    return torch.stack(outs, dim=1)


class SeqController(nn.Module):
    """The controller run over whole sequences of steps, sharing ``ctl``'s parameters.

    features (B, S, F) -> mu, sigma_raw, alpha_logits (B, S, M), the same maths as S calls
    of ``Controller.forward`` from a zero state (``tests/test_train.py`` checks it). The
    features' share of every layer's input projection is computed for all steps at once;
    only the recurrent part loops, in TorchScript.

    ``mu_scale`` (with ``pose_residual``) trains the means' rows of the head in units of
    ``mu_scale`` model units: mu = pose + mu_scale * head. The offsets a residual head
    predicts are a few tens of microseconds (~0.01 model units), a thousandth of what one
    optimiser step moves an output of unit scale; trained at their own scale they fit
    (measured in docs/results.md). :func:`fold_mu_scale` writes the scale into the head's
    weights for the export, so the bundle's graph is the plain residual one.
    """

    def __init__(self, ctl: Controller, mu_scale: float = 1.0):
        super().__init__()
        self.ctl = ctl
        self.mu_scale = mu_scale

    def forward(self, features: torch.Tensor):
        return self.head_of(self.hidden(features), features)

    def hidden(self, features: torch.Tensor) -> torch.Tensor:
        """The LSTM layers' outputs at every step, concatenated: (B, S, L*n), what the MDN
        head (and a training-only :class:`FutureHead`) reads."""
        ctl = self.ctl
        cells = list(ctl.cells)
        ws = [c.linear.weight for c in cells]
        gate_w = [torch.stack([g.weight for g in c.ln_gates]) for c in cells]
        gate_b = [torch.stack([g.bias for g in c.ln_gates]) for c in cells]
        cell_w = [c.ln_cell.weight for c in cells]
        cell_b = [c.ln_cell.bias for c in cells]
        return _sequence(ctl.sequence_input(features), ws, gate_w, gate_b, cell_w, cell_b,
                         ctl.cfg.lstm_cells, ctl.cfg.lstm_input_size)

    def head_of(self, h: torch.Tensor, features: torch.Tensor):
        """mu, sigma_raw, alpha_logits from :meth:`hidden`'s output, one mixture per joint
        step (B, T*J, M) whether or not the controller is autoregressive (then the head
        predicts a tick's J mixtures from its one step)."""
        ctl, cfg = self.ctl, self.ctl.cfg
        y = ctl.head(ctl.dropout(h))
        m = cfg.components
        if cfg.autoregressive:
            offset = ctl.pose_offset(features)
        else:
            b, t, nj = y.shape[0], y.shape[1], cfg.num_joints
            y = y.reshape(b, t * nj, 3 * m)
            offset = y.new_zeros(b, t * nj, 1)
            if cfg.pose_residual:  # the tick's pose block, joint by joint
                at = cfg.latent_size + cfg.num_tasks
                offset = features[..., at:at + nj].reshape(b, t * nj, 1)
        return (self.mu_scale * y[..., :m] + offset, y[..., m:2 * m], y[..., 2 * m:])

    def per_step(self, h: torch.Tensor) -> torch.Tensor:
        """:meth:`hidden`'s output at every joint step (B, T*J, L*n): as it is, or each
        tick's repeated for its joints when not autoregressive."""
        cfg = self.ctl.cfg
        return h if cfg.autoregressive else h.repeat_interleave(cfg.num_joints, dim=1)


class FutureHead(nn.Module):
    """Training only, never exported: where each joint will be ``horizons`` ticks ahead,
    as offsets from the tick's pose in units of ``unit`` model units, read linearly from
    the LSTM's layer outputs at every step. The next tick's motion is mostly where the arm
    is and how it last moved (docs/results.md); where it will be in a second or two is
    where the objects are, so this loss rewards reading them from the picture's latent
    into the state the MDN head reads too."""

    def __init__(self, hidden: int, joints: int, horizons, unit: float = 0.02):
        super().__init__()
        self.horizons, self.joints, self.unit = tuple(horizons), joints, unit
        self.lin = nn.Linear(hidden, joints * len(self.horizons))

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.lin(h)

    def loss(self, h: torch.Tensor, target: torch.Tensor, mask: torch.Tensor):
        """Mean abs error in units of ``unit`` over the steps where ``mask`` is 1 (target:
        (B, S, H*J) in model units), and the same in microseconds (pulse = 2000 y)."""
        err = (self(h) - target / self.unit).abs().mean(-1)
        n = mask.sum().clamp(min=1.0)
        loss = (err * mask).sum() / n
        return loss, 2000.0 * self.unit * loss.detach()


def fold_mu_scale(ctl: Controller, scale: float) -> None:
    """Multiply the head's mean rows by ``scale`` in place (``scale`` 1/s undoes it): the
    plain controller then computes what ``SeqController(ctl, s)`` did."""
    m = ctl.cfg.components
    with torch.no_grad():
        for j in range(ctl.cfg.head_mixtures):  # each mixture's mean rows
            ctl.head.weight[3 * m * j:3 * m * j + m] *= scale
            ctl.head.bias[3 * m * j:3 * m * j + m] *= scale


def mdn_nll(mu, sigma_raw, alpha_logits, target, mask, sigma_floor: float = 1e-4):
    """Mean negative log-likelihood of ``target`` (B, S) under the mixture (sigma = exp(raw),
    alpha = softmax(logits)), over the steps where ``mask`` is 1. Sigma is clamped to
    ``sigma_floor``..10 model units: with a floor of a few microseconds a component on the
    ticks where a joint holds exactly still cannot buy an unbounded likelihood (each
    halving of its sigma gains log 2 a step) while the moving ticks go unlearnt."""
    sigma_raw = sigma_raw.clamp(min=math.log(sigma_floor), max=math.log(10.0))
    log_alpha = torch.log_softmax(alpha_logits, dim=-1)
    z = (target.unsqueeze(-1) - mu) * torch.exp(-sigma_raw)
    log_n = -0.5 * z * z - sigma_raw - 0.5 * math.log(2 * math.pi)
    nll = -torch.logsumexp(log_alpha + log_n, dim=-1)
    return (nll * mask).sum() / mask.sum().clamp(min=1.0)


def kl_loss(mean, logvar, image_size: int):
    """The paper's KL term: the Gaussian KL summed over the latent, batch mean, divided by
    image_size^2 * 3 * 60 (roboinstruct-2's scaling)."""
    kl = -0.5 * torch.sum(1 + logvar - mean.pow(2) - logvar.exp(), dim=1).mean()
    return kl / (image_size * image_size * 3 * 60)


def drop_task_vector(ctl: Controller) -> None:
    """Zero every LSTM layer's weights on the task block, in place: a ``--single-task``
    controller was trained with that block all zeros, so its (seeded, never trained)
    weights there must not act when the runtime writes the task's one-hot."""
    lat, tasks = ctl.cfg.latent_size, ctl.cfg.num_tasks
    with torch.no_grad():
        for cell in ctl.cells:
            cell.linear.weight[:, lat:lat + tasks] = 0.0
