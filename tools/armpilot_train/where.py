"""The "where" loss: the VAE-GAN's encoder asked where the demonstrator will take the arm.

``--where-weight W`` (the VAE-GAN stage only; training only, never exported). A VAE-GAN
learns what makes a picture look right; a 40 mm wrap or the pliers' handles are a few
pixels of it, and at this machine's sizes the reconstructions blur them (docs/results.md),
so the latent holds their place loosely — the size of T1's misses. This adds a linear
head from each picture's latent (the encoder's mean, as the controller reads it) to the
demonstrator's commanded pose ``--where-seconds`` later (2, 4 and 8 s by default; past
the episode's end, its last command) as an offset from the training pictures' mean label,
with its L1 loss in units of 40 us, W times, on the encoder's loss. Where the demonstrator
goes in the next seconds is where the task's objects are, so the encoder is rewarded for
putting them in the latent, linearly.

``--where-objects S`` asks the head instead where the task's objects and tape marks stood
(the dataset's ``objects``: the simulator's recordings say it), on each training episode's
pictures of its first S seconds (before the arm has moved them), in units of 10 mm, as an
offset from the training episodes' per-task mean place: the place itself, not the pose
that reaches it (the shipped encoder's first latent reads T1's wrap to 27 mm and its plate
to 6, docs/results.md, thirty-fourth session). The trainer's ``--scenes`` (short
unmarked episodes, ``armpilot record --sim --scene-seconds``) add scenes to it: every
picture of theirs is labelled (``data.with_scenes``; the pose labels leave them out).

Only the training episodes' pictures carry the loss (the trainer's split; the validation
episodes stay unseen by it, so ``probe_where`` on them stays honest); the rest of each
batch trains the VAE-GAN as before. The head has an Adam of its own and is checkpointed
with the run (``where`` in ``state.pt``).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

UNIT = 0.02  # model units (40 us)
OBJECT_UNIT_MM = 10.0  # --where-objects: the head's unit
OBJECT_SLOTS = 4  # places a task may have (objects, then tape marks); the rest masked


class WhereHead(nn.Module):
    """A linear map of the latent, standardised over its dimensions (a layer norm without
    weights), to ``len(seconds)`` poses of ``joints`` joints, in ``UNIT``s. Standardised,
    because a linear head on the raw latent is served as well by a latent scaled up: the
    KL term is too weak to stop it, and the first run's latents grew elevenfold
    (docs/results.md, thirtieth session)."""

    def __init__(self, latent: int, joints: int, seconds):
        super().__init__()
        self.seconds = tuple(seconds)
        self.lin = nn.Linear(latent, joints * len(self.seconds))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.lin(nn.functional.layer_norm(z, z.shape[-1:]))


def labels(split, seconds) -> tuple[list, np.ndarray]:
    """Per episode of ``split``, the commanded pose ``seconds`` later of each of its steps,
    (steps, len(seconds) * J) float32 in model units, less the training steps' mean (a
    head starting at zero cannot walk its bias to a pose of 0.75 model units, 37 of its
    units, in one VAE-GAN stage); and which episodes train (bool per episode)."""
    out = []
    for ep in split.episodes:
        t = np.asarray(ep.t_s, dtype=np.float64)
        y = np.asarray(ep.y, dtype=np.float32)
        cols = [y[np.minimum(np.searchsorted(t, t + s - 1e-9), len(t) - 1)] for s in seconds]
        out.append(np.concatenate(cols, axis=1))
    train = np.zeros(len(split.episodes), dtype=bool)
    for copies in split.train:
        train[copies[0].episode] = True
    if train.any():
        centre = np.concatenate([t for t, k in zip(out, train) if k]).mean(0).astype(np.float32)
        out = [t - centre for t in out]
    return out, train


def object_labels(split, seconds: float) -> tuple[list, np.ndarray]:
    """Per episode of ``split``, (steps, 2 * OBJECT_SLOTS) float32: where its objects and tape
    marks stood (x, y of each, in ``OBJECT_UNIT_MM``), less the training episodes' mean for
    its task, on its steps before ``seconds``; NaN on later steps, in slots the task has no
    place for, and in every step of an episode that does not say (``objects`` empty). And
    which episodes train (bool per episode): the training split's, and every scene
    (``split.scenes``, the last episodes)."""
    train = np.zeros(len(split.episodes), dtype=bool)
    for copies in split.train:
        train[copies[0].episode] = True
    if split.scenes:
        train[len(split.episodes) - split.scenes:] = True
    places, tasks = [], []
    for ep in split.episodes:
        v = np.full(2 * OBJECT_SLOTS, np.nan, np.float32)
        for k, o in enumerate(ep.objects[:OBJECT_SLOTS]):
            v[2 * k:2 * k + 2] = np.asarray(o["at_mm"], np.float32) / OBJECT_UNIT_MM
        places.append(v)
        tasks.append(int(ep.meta["task"]))
    places, tasks = np.array(places), np.array(tasks)
    for t in set(tasks.tolist()):
        of = (tasks == t) & train & ~np.isnan(places).all(1)
        if of.any():  # the task's slots it has places in (the rest stay NaN)
            cols = ~np.isnan(places[of]).all(0)
            places[np.ix_(tasks == t, cols)] -= np.nanmean(places[of][:, cols], axis=0)
    out = []
    for ep, v in zip(split.episodes, places):
        rows = np.tile(v, (len(ep.t_s), 1))
        rows[np.asarray(ep.t_s) >= seconds] = np.nan
        out.append(rows)
    return out, train


class Where:
    """The head, its optimiser and the labels of one run: the pose ``seconds`` later, or
    (``objects_s`` > 0) where the objects stood."""

    def __init__(self, split, latent: int, joints: int, seconds, weight: float, dev, lr: float = 1e-3,
                 objects_s: float = 0.0):
        self.weight, self.dev = weight, dev
        if objects_s > 0:
            self.table, self.train = object_labels(split, objects_s)
            self.head = WhereHead(latent, 2 * OBJECT_SLOTS, (0.0,)).to(dev)
            self.scale, self.report = 1.0, OBJECT_UNIT_MM  # labels in head units; reported in mm
        else:
            self.table, self.train = labels(split, seconds)
            self.head = WhereHead(latent, joints, seconds).to(dev)
            self.scale, self.report = UNIT, 2000.0 * UNIT  # labels in model units; reported in us
        self.opt = torch.optim.Adam(self.head.parameters(), lr)

    def state(self) -> dict:
        return {"head": self.head.state_dict(), "opt": self.opt.state_dict()}

    def load(self, s: dict) -> None:
        self.head.load_state_dict(s["head"])
        self.opt.load_state_dict(s["opt"])

    def loss(self, mean: torch.Tensor, pairs) -> tuple[torch.Tensor, float]:
        """W x the head's mean L1 (in its units) over the labelled values of the pictures of
        training episodes among ``pairs`` (episode, step), and that error in microseconds
        (the pose) or mm (the objects); NaN when none is labelled."""
        keep = [k for k, (e, i) in enumerate(pairs) if self.train[e] and not np.isnan(self.table[e][i]).all()]
        if not keep:
            return mean.sum() * 0.0, float("nan")
        y = torch.from_numpy(np.stack([self.table[pairs[k][0]][pairs[k][1]] for k in keep])).to(self.dev)
        known = ~torch.isnan(y)
        err = (self.head(mean[keep]) - y / self.scale)[known].abs().mean()
        return self.weight * err, self.report * err.item()
