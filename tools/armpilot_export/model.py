"""PyTorch reference networks (Rahmatizadeh et al., section III "Neural Network Architecture").

Three parts:

* ``Encoder``: the VAE-GAN encoder shared with the controller. 128x128 RGB in, the
  256-d latent mean and log-variance out. The runtime only ever uses the mean
  (``EncoderMean`` is the exported wrapper).
* ``Controller``: ONE autoregressive step of the 3-layer layer-normalised LSTM with
  skip connections from the input to every layer, and the MDN head on the
  concatenation of all layers' outputs. The recurrent state is explicit
  (inputs h0,c0,h1,c1,h2,c2 -> outputs h0_out..c2_out), so the runtime owns it.
* ``Generator``: latent -> image, for reconstructions during training. Not exported.

The encoder and generator live in ``vision.py``, the sizes and options in ``config.py``;
this module re-exports them. ``ArmPilotNet`` bundles them; its ``state_dict()`` (keys ``encoder.*``,
``controller.*``, ``generator.*``) is the checkpoint format ``--checkpoint`` reads.
"""


from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from .config import JOINTS, TASKS, Config
from .vision import Encoder, EncoderMean, Generator

# the tools import the networks and their config from here
__all__ = ["TASKS", "JOINTS", "Config", "Encoder", "EncoderMean", "Generator", "LayerNormLSTMCell",
           "Controller", "ArmPilotNet", "init_seeded"]


# --------------------------------------------------------------------------- controller


class LayerNormLSTMCell(nn.Module):
    """LSTM cell with layer normalisation (Ba et al. 2016).

    gates = LN_g(W_g [x, h])  for g in (i, f, g, o), each gate normalised separately
    c' = sigmoid(f) * c + sigmoid(i) * tanh(g)
    h' = sigmoid(o) * tanh(LN_c(c'))
    The carried cell state c' is the un-normalised one.
    """

    def __init__(self, input_size: int, hidden_size: int):
        super().__init__()
        self.hidden_size = hidden_size
        # No bias: the LayerNorm shifts (beta) play that role.
        self.linear = nn.Linear(input_size + hidden_size, 4 * hidden_size, bias=False)
        self.ln_gates = nn.ModuleList(nn.LayerNorm(hidden_size) for _ in range(4))
        self.ln_cell = nn.LayerNorm(hidden_size)

    def forward(self, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor,
                hoisted: torch.Tensor | None = None, skip: int = 0):
        """``hoisted``: the product of the first ``skip`` input columns (the latent, the
        same for a tick's six steps) computed once a tick by the context graph; the step
        multiplies only the other columns."""
        if hoisted is None:
            pre = self.linear(torch.cat([x, h], dim=1))
        else:
            pre = F.linear(torch.cat([x[:, skip:], h], dim=1), self.linear.weight[:, skip:]) + hoisted
        n = self.hidden_size
        gain = torch.stack([ln.weight for ln in self.ln_gates])
        shift = torch.stack([ln.bias for ln in self.ln_gates])
        z = (F.layer_norm(pre.reshape(-1, 4, n), (n,), eps=self.ln_gates[0].eps) * gain + shift).reshape(-1, 4 * n)
        s = torch.sigmoid(z)
        c_new = s[:, n:2 * n] * c + s[:, :n] * torch.tanh(z[:, 2 * n:3 * n])
        h_new = s[:, 3 * n:] * torch.tanh(self.ln_cell(c_new))
        return h_new, c_new


class Controller(nn.Module):
    """One step of the autoregressive controller.

    forward(features, h0, c0, h1, c1, h2, c2) ->
        (mu, sigma_raw, alpha_logits, h0_out, c0_out, h1_out, c1_out, h2_out, c2_out)

    features = [latent (256) | task one-hot (5) | previous joint value (1) | joint one-hot (6)].
    Layer 0 sees the features; layer k > 0 sees [features, h_{k-1}] (skip connections).
    The MDN head maps [h0, h1, h2] (300) to 3*m values: mu, raw sigma (sigma = exp(raw))
    and mixing logits (alpha = softmax(logits)); no activation is applied here.
    """

    def __init__(self, cfg: Config = Config()):
        super().__init__()
        self.cfg = cfg
        f, n = cfg.lstm_input_size, cfg.lstm_cells
        self.cells = nn.ModuleList(
            LayerNormLSTMCell(f if k == 0 else f + n, n) for k in range(cfg.lstm_layers)
        )
        self.dropout = nn.Dropout(cfg.dropout)
        self.head = nn.Linear(cfg.lstm_layers * n, 3 * cfg.components * cfg.head_mixtures)

    def forward(self, features: torch.Tensor, *state: torch.Tensor):
        return self.step(features, state, None)

    def context(self, features: torch.Tensor) -> torch.Tensor:
        """The per-tick share of every layer's input product: the latent block (the
        features' first ``latent_size`` values) times its columns of each layer's gate
        weights, (1, layers * 4 * cells). Computed once a tick (the bundle's context graph);
        ``step(features, state, context)`` then multiplies only the other columns."""
        lat = self.cfg.latent_size
        w = torch.cat([cell.linear.weight[:, :lat] for cell in self.cells], dim=0)
        return F.linear(features[:, :lat], w)

    def _hoisted(self, context: torch.Tensor | None, k: int) -> torch.Tensor | None:
        if context is None:
            return None
        n = 4 * self.cfg.lstm_cells
        return context[:, k * n:(k + 1) * n]

    def step(self, features: torch.Tensor, state, context: torch.Tensor | None):
        """One step; with ``context`` (see ``context``) the latent's share is not redone."""
        if not self.cfg.autoregressive:
            return self._forward_per_tick(features, state, context)
        lat = self.cfg.latent_size
        layers = len(self.cells)
        assert len(state) == 2 * layers + (1 if self.cfg.motion_input else 0)
        outs, new_state = [], []
        inp, motion = self.step_input(features, state[2 * layers] if self.cfg.motion_input else None)
        x = inp
        for k, cell in enumerate(self.cells):
            h, c = cell(x, state[2 * k], state[2 * k + 1], self._hoisted(context, k), lat)
            outs.append(h)
            new_state += [h, c]
            x = torch.cat([inp, h], dim=1)
        if motion is not None:
            new_state.append(motion)
        y = self.head(self.dropout(torch.cat(outs, dim=1)))
        m = self.cfg.components
        mu = y[:, :m]
        if self.cfg.pose_residual:  # (no Add of zeros in the graph without it)
            mu = mu + self.pose_offset(features)
        return (mu, y[:, m : 2 * m], y[:, 2 * m :], *new_state)

    def _forward_per_tick(self, features: torch.Tensor, state, context: torch.Tensor | None):
        """Not autoregressive, called once per joint as the runtime does: at the tick's
        first joint (one-hot 0) the LSTM steps; at the others its state is held (Mul/Add by
        the one-hot: the contract's ops) and the head's mixture of joint j is picked by the
        joint one-hot (a MatMul)."""
        cfg = self.cfg
        layers, nj, m = len(self.cells), cfg.num_joints, cfg.components
        onehot = features[:, cfg.feature_size - nj:]
        first = onehot[:, :1]
        rest = first * -1.0 + 1.0
        inp, motion = self.step_input(features, state[2 * layers] if cfg.motion_input else None)
        inp = inp[:, :cfg.lstm_input_size]  # without the joint one-hot
        outs, new_state = [], []
        x = inp
        for k, cell in enumerate(self.cells):
            h, c = cell(x, state[2 * k], state[2 * k + 1], self._hoisted(context, k),
                        cfg.latent_size)
            h = first * h + rest * state[2 * k]
            c = first * c + rest * state[2 * k + 1]
            outs.append(h)
            new_state += [h, c]
            x = torch.cat([inp, h], dim=1)
        if motion is not None:
            new_state.append(motion)
        y = self.head(self.dropout(torch.cat(outs, dim=1)))          # (1, J * 3M)
        y = torch.matmul(onehot.reshape(-1, 1, nj), y.reshape(-1, nj, 3 * m)).reshape(-1, 3 * m)
        mu = y[:, :m]
        if cfg.pose_residual:
            mu = mu + self.pose_offset(features)
        return (mu, y[:, m : 2 * m], y[:, 2 * m :], *new_state)

    def _pose_parts(self, features: torch.Tensor):
        at = self.cfg.latent_size + self.cfg.num_tasks
        nj = self.cfg.num_joints
        return features[..., :at], features[..., at:at + nj], features[..., at + nj:]

    def _conditioned(self, pose: torch.Tensor) -> torch.Tensor:
        cfg = self.cfg
        if cfg.pose_center == 0.0 and cfg.pose_gain == 1.0:
            return pose
        # Mul and Add, no Sub: the graph keeps to the ops the bundle contract lists
        return pose * cfg.pose_gain + (-cfg.pose_center * cfg.pose_gain)

    def step_input(self, features: torch.Tensor, motion_state: torch.Tensor | None):
        """One step's LSTM input from its features (the pose block conditioned, the motion
        block added) and the next motion state (None without ``motion_input``). The motion
        is taken at a tick's first step (joint one-hot 0) and held for its other steps."""
        cfg = self.cfg
        if not cfg.pose_input:
            return features, None
        head, pose, tail = self._pose_parts(features)
        parts = [head, self._conditioned(pose)]
        new_state = None
        if cfg.motion_input:
            nj = cfg.num_joints
            prev, held, started = (motion_state[:, :nj], motion_state[:, nj:2 * nj],
                                   motion_state[:, 2 * nj:2 * nj + 1])
            first = features[:, cfg.feature_size - nj:cfg.feature_size - nj + 1]
            rest = first * -1.0 + 1.0  # 1 at the tick's other steps (no Sub, as above)
            motion = first * started * (pose + prev * -1.0) * cfg.motion_gain + rest * held
            prev = first * pose + rest * prev
            started = started + first * (started * -1.0 + 1.0)
            parts.append(motion)
            new_state = torch.cat([prev, motion, started], dim=1)
        return torch.cat(parts + [tail], dim=1), new_state

    def sequence_input(self, features: torch.Tensor) -> torch.Tensor:
        """``step_input`` over whole sequences (B, S, F) from a zero state: S steps of
        ``num_joints`` per tick, the motion the pose's change since the previous tick."""
        cfg = self.cfg
        if not cfg.pose_input:
            return features
        head, pose, tail = self._pose_parts(features)
        parts = [head, self._conditioned(pose)]
        if cfg.motion_input:
            per_tick = cfg.num_joints if cfg.autoregressive else 1  # steps a tick
            before = torch.cat([pose[:, :per_tick], pose[:, :-per_tick]], dim=1)
            parts.append((pose - before) * cfg.motion_gain)
        return torch.cat(parts + [tail], dim=-1)

    def pose_offset(self, features: torch.Tensor) -> torch.Tensor:
        """With ``pose_residual``: the pose of the joint being predicted (the pose block
        times the joint one-hot, summed), shape (..., 1); else 0."""
        cfg = self.cfg
        if not cfg.pose_residual:
            return torch.zeros(features.shape[:-1] + (1,), dtype=features.dtype)
        at = cfg.latent_size + cfg.num_tasks
        nj = cfg.num_joints
        pose = features[..., at:at + nj]
        onehot = features[..., cfg.feature_size - nj:]
        # a MatMul with ones rather than ReduceSum: the exported graph keeps to the ops
        # the bundle contract lists
        return torch.matmul(pose * onehot, torch.ones(nj, 1, dtype=features.dtype))

    def zero_state(self, batch: int = 1) -> list[torch.Tensor]:
        out = [torch.zeros(batch, self.cfg.lstm_cells) for _ in range(2 * len(self.cells))]
        return out + ([torch.zeros(batch, self.cfg.motion_state_size)] if self.cfg.motion_input else [])


# --------------------------------------------------------------------------- whole net


class ArmPilotNet(nn.Module):
    def __init__(self, cfg: Config = Config()):
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        self.controller = Controller(cfg)
        self.generator = Generator(cfg)


def init_seeded(net: ArmPilotNet, seed: int) -> ArmPilotNet:
    """Deterministic, untrained but well-behaved weights for tests and the simulator demo.

    * LSTM weights uniform(-0.08, 0.08) (the paper); LayerNorm gains 1 + U(-0.08, 0.08) and
      shifts U(-0.08, 0.08), so that they are not the identity and the export exercises them.
    * Encoder: PyTorch's default conv init, a unit-scale latent-mean head, random BatchNorm
      affine parameters, and running statistics from a few random batches in train mode (so BN folding is exercised).
    * MDN head: weights U(-0.01, 0.01); mu biases U(0.70, 0.80) (pulse = 2000*y, about
      1400-1600 us, near the arm's home; with pose_residual U(-0.005, 0.005) and the mu
      rows' weights x0.1: "stay"), sigma_raw biases ln(0.02), alpha biases N(0, 0.5).
    """
    cfg = net.cfg
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    # PyTorch's default init (convs, the generator's layers), redone under the seed.
    for mod in net.modules():
        if mod is not net and hasattr(mod, "reset_parameters"):
            mod.reset_parameters()

    def uniform_(t: torch.Tensor, lo: float, hi: float) -> None:
        with torch.no_grad():
            t.copy_(torch.rand(t.shape, generator=g) * (hi - lo) + lo)

    # encoder / generator: default init from torch.manual_seed, then BN parameters.
    # The mean head gets std 1/sqrt(fan_in) so the latent is roughly unit scale, as the KL
    # prior makes it in a trained VAE; the log-variance head starts near 0 (unit variance).
    enc = net.encoder
    with torch.no_grad():
        enc.mean.weight.copy_(torch.randn(enc.mean.weight.shape, generator=g) / math.sqrt(cfg.conv_out))
        enc.mean.bias.zero_()
    uniform_(enc.logvar.weight, -1e-3, 1e-3)
    with torch.no_grad():
        enc.logvar.bias.zero_()
    for mod in list(net.encoder.modules()) + list(net.generator.modules()):
        if isinstance(mod, (nn.BatchNorm1d, nn.BatchNorm2d)):
            uniform_(mod.weight, 0.8, 1.2)
            uniform_(mod.bias, -0.1, 0.1)

    for cell in net.controller.cells:
        uniform_(cell.linear.weight, -0.08, 0.08)
        for ln in list(cell.ln_gates) + [cell.ln_cell]:
            uniform_(ln.weight, 0.92, 1.08)
            uniform_(ln.bias, -0.08, 0.08)

    m = cfg.components
    head = net.controller.head
    uniform_(head.weight, -0.01, 0.01)
    with torch.no_grad():
        for j in range(cfg.head_mixtures):  # each mixture's [mu | sigma_raw | alpha] rows
            b, w = head.bias[3 * m * j:3 * m * (j + 1)], head.weight[3 * m * j:3 * m * (j + 1)]
            if cfg.pose_residual:  # offsets from the pose: within about 20 us of "stay"
                b[:m].copy_((torch.rand(m, generator=g) - 0.5) * 0.01)
                w[:m].mul_(0.1)
            else:
                b[:m].copy_(torch.rand(m, generator=g) * 0.10 + 0.70)
            b[m : 2 * m].fill_(math.log(0.02))
            b[2 * m :].copy_(torch.randn(m, generator=g) * 0.5)

    # BatchNorm running statistics: random images in [-1, 1], train mode, no grad, as an
    # exact average over the batches (momentum None) rather than a decayed one.
    bns = [m for m in net.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    for bn in bns:
        bn.reset_running_stats()
        bn.momentum = None
    net.train()
    with torch.no_grad():
        for _ in range(8):
            img = torch.rand(16, 3, cfg.image_size, cfg.image_size, generator=g) * 2 - 1
            # a random per-image brightness/contrast so the batches are not all alike
            img = img * (torch.rand(16, 1, 1, 1, generator=g) * 0.8 + 0.2)
            img = img + (torch.rand(16, 1, 1, 1, generator=g) - 0.5) * 0.5
            mean, _ = net.encoder(img)
            net.generator(mean)
    for bn in bns:
        bn.momentum = 0.1
    net.eval()
    return net
