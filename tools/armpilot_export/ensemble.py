"""Several trained controllers as one bundle: an ensemble whose head holds every member's
mixture side by side (the manifest's ``[mdn] members``).

The members share the encoder (fine-tunes of one network, as every takeover round is) and
see the same features; each keeps its own LSTM state. In the bundle they are one graph:
each state tensor is the members' ones concatenated (``h0`` of two 100-cell members is
200 values), the context graph's output likewise, and ``mu``, ``sigma_raw`` and
``alpha_logits`` are the members' heads in turn (two 50-component members: 100). The
motion state is computed from the features without weights, so it is the same in every
member and kept once. Nothing new runs on the robot but the sampler's step
(``policy::mdn::Mixture::from_members``): each member's logits are normalised on their
own, then the bias b is applied over all components, so a joint's value comes from the
member that is surer of it, more often the surer it is.
"""

from __future__ import annotations

from dataclasses import replace

import torch
from torch import nn

from .model import Config, Controller


class EnsembleController(nn.Module):
    """``members`` Controllers with one config, exported as one (see the module docs).
    ``cfg`` is the bundle's view: cells and components summed, ``members`` set."""

    def __init__(self, members: list[Controller]):
        super().__init__()
        if len(members) < 2:
            raise ValueError("an ensemble needs two or more controllers")
        base = members[0].cfg
        for i, m in enumerate(members[1:], 1):
            if m.cfg != base:
                raise ValueError(f"member {i}'s network differs from member 0's: {m.cfg} vs {base}")
        self.members = nn.ModuleList(members)
        self.member_cfg: Config = base
        self.cfg = replace(base, lstm_cells=len(members) * base.lstm_cells,
                           components=len(members) * base.components, members=len(members))

    def forward(self, features: torch.Tensor, *state: torch.Tensor):
        return self.step(features, state, None)

    def context(self, features: torch.Tensor) -> torch.Tensor:
        return torch.cat([m.context(features) for m in self.members], dim=1)

    def step(self, features: torch.Tensor, state, context: torch.Tensor | None):
        base = self.member_cfg
        n, lstm = base.lstm_cells, 2 * base.lstm_layers
        width = base.lstm_layers * 4 * n  # one member's context
        assert len(state) == lstm + (1 if base.motion_input else 0)
        heads = ([], [], [])
        lstm_out = [[] for _ in range(lstm)]
        motion = ()
        for i, m in enumerate(self.members):
            own = [s[:, i * n:(i + 1) * n] for s in state[:lstm]] + list(state[lstm:])
            ctx = None if context is None else context[:, i * width:(i + 1) * width]
            out = m.step(features, own, ctx)
            for h, o in zip(heads, out[:3]):
                h.append(o)
            for k in range(lstm):
                lstm_out[k].append(out[3 + k])
            motion = out[3 + lstm:]  # the same in every member (no weights)
        return (*(torch.cat(h, dim=1) for h in heads), *(torch.cat(s, dim=1) for s in lstm_out), *motion)

    def zero_state(self, batch: int = 1) -> list[torch.Tensor]:
        out = [torch.zeros(batch, self.cfg.lstm_cells) for _ in range(2 * self.cfg.lstm_layers)]
        return out + ([torch.zeros(batch, self.cfg.motion_state_size)] if self.cfg.motion_input else [])
