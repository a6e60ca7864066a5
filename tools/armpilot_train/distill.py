"""Fine-tuning that keeps what the network already does (``--distill-weight W``).

A takeover round fine-tunes the shipped controller on the new round's recordings; the
earlier rounds may be gone (another machine, or the robot's operator kept only the last
one). Trained on part of what it learnt from, the controller loses what only the missing
part taught (docs/results.md: every such fine-tune lost T4). Learning without forgetting
(Li & Hoiem, 2016) keeps it: the controller as the stage began is kept, frozen, as a
teacher, and beside the demonstrator's targets the loss adds the student's likelihood of
draws from the teacher's mixture at every step of the window, the policy's own (flagged)
steps included, weighted by ``W`` — a cross-entropy, least where the student's mixture
is the teacher's. ``--distill-skip DATASET`` leaves a dataset's windows out of it: a new
lesson (a missed grasp tried again) the teacher would vote down is learnt from its
demonstrator alone. Training only: the bundle is the same contract.
"""

from __future__ import annotations

import copy
import math
import os

import torch

from .nets import SeqController, mdn_nll

SAMPLES = 4  # draws from the teacher a step


def pad_mask(seqs, steps: int, skip=frozenset()) -> torch.Tensor:
    """(B, steps): 1 on every real step of each window (the flagged ones too), 0 on padding
    and on the windows of the episodes in ``skip`` (positions in the split)."""
    m = torch.zeros(len(seqs), steps)
    for k, s in enumerate(seqs):
        if s.episode not in skip:
            m[k, : len(s.targets)] = 1.0  # targets (T, J): T steps
    return m


def episodes_under(episodes, datasets) -> frozenset:
    """Positions of the split's ``episodes`` that lie in one of the ``datasets`` (dirs)."""
    roots = [os.path.realpath(d) + os.sep for d in datasets]
    return frozenset(i for i, e in enumerate(episodes)
                     if any(os.path.realpath(e.path).startswith(r) for r in roots))


class Distiller:
    """The teacher: a frozen copy of ``controller`` as it is now, saved at ``path`` (a
    ``fresh`` stage, any earlier run's file replaced), or the one saved there by the run's
    earlier part (a resumed stage), so a resumed run distils from the same network."""

    def __init__(self, controller, mu_scale: float, weight: float, path: str, fresh: bool,
                 skip=frozenset()):
        teacher = copy.deepcopy(controller)
        if fresh or not os.path.exists(path):
            torch.save(teacher.state_dict(), path)
        else:
            teacher.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
        teacher.eval()
        for p in teacher.parameters():
            p.requires_grad_(False)
        self.seq = SeqController(teacher, mu_scale)
        self.weight = weight
        self.skip = skip  # episodes (split positions) the teacher leaves out

    def loss(self, x, seqs, mu, sigma_raw, alpha_logits, floor: float, gen=None) -> torch.Tensor:
        """The student's NLL of ``SAMPLES`` draws from the teacher's mixture at every real
        step of the batch ``x`` (its windows ``seqs``): a cross-entropy, least where the
        student's mixture is the teacher's (the teacher's sigma floored as the loss floors
        the student's)."""
        with torch.no_grad():
            t_mu, t_sr, t_al = self.seq.head_of(self.seq.hidden(x), x)
            sigma = torch.exp(t_sr.clamp(min=math.log(floor), max=math.log(10.0)))
            b, s, k = t_mu.shape
            pick = torch.multinomial(torch.softmax(t_al, -1).reshape(-1, k), SAMPLES, replacement=True,
                                     generator=gen).reshape(b, s, SAMPLES)
            noise = torch.randn(b, s, SAMPLES, generator=gen)
            draws = t_mu.gather(-1, pick) + sigma.gather(-1, pick) * noise
        m = pad_mask(seqs, s, self.skip).to(x.device)
        return sum(mdn_nll(mu, sigma_raw, alpha_logits, draws[..., n], m, floor) for n in range(SAMPLES)) / SAMPLES
