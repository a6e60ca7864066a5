"""Controller batches: a sequence's features (one step per joint, in the manifest's block
order), padded batches with their loss masks, and widening a controller for a pose block."""

from __future__ import annotations

import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_export.model import Config  # noqa: E402


def features_of(latents: torch.Tensor, task: int, targets: torch.Tensor, cfg: Config,
                task_vector: bool = True, poses: torch.Tensor | None = None) -> torch.Tensor:
    """One sequence's controller inputs: per tick, one step per joint, in the order of
    ``cfg.feature_blocks``: [latent | task one-hot | pose (cfg.pose_input: the tick's
    commanded joints, repeated for its steps) | previous joint value (teacher forced) |
    joint one-hot]. Not ``cfg.autoregressive``: one step per tick, [latent | task one-hot |
    pose] (the LSTM's input; the exported graph's joint one-hot only picks the mixture)."""
    t, j = targets.shape
    rows = t * j if cfg.autoregressive else t
    lat = latents.repeat_interleave(j, dim=0) if cfg.autoregressive else latents
    onehot_task = torch.zeros(rows, cfg.num_tasks)
    if task_vector:
        onehot_task[:, task] = 1.0
    blocks = [lat, onehot_task]
    if cfg.pose_input:
        if poses is None:
            raise ValueError("cfg.pose_input needs the sequence's poses")
        blocks.append(poses.repeat_interleave(j, dim=0) if cfg.autoregressive else poses)
    if not cfg.autoregressive:
        return torch.cat(blocks, dim=1)
    flat = targets.reshape(-1)
    prev = torch.cat([flat.new_zeros(1), flat[:-1]])
    onehot_joint = torch.eye(j).repeat(t, 1)
    return torch.cat(blocks + [prev.unsqueeze(1), onehot_joint], dim=1)


def batch_of(seqs, latents, cfg, task_vector=True, pose_noise=0.0, gen=None, latent_noise=None):
    """Padded batch (x, y, mask) of sequences (mask 0 on padding and on ticks whose target
    is a pushed command, ``Sequence.valid``); ``pose_noise`` (model units) is Gaussian
    noise added to the pose block (training only: the arm is never exactly where it was
    commanded, and a policy must not learn to copy its input); ``latent_noise`` (a
    ``latent_size`` vector of standard deviations) is Gaussian noise on each tick's latent,
    the same for the tick's joint steps (training only)."""
    feats = []
    for s in seqs:
        poses = torch.from_numpy(s.poses)
        if pose_noise > 0:
            poses = poses + pose_noise * torch.randn(poses.shape, generator=gen)
        lat = latents[s.episode][torch.from_numpy(s.frames)]
        if latent_noise is not None:
            lat = lat + latent_noise * torch.randn(lat.shape, generator=gen)
        feats.append(features_of(lat, s.task, torch.from_numpy(s.targets), cfg, task_vector, poses))
    targ = [torch.from_numpy(s.targets).reshape(-1) for s in seqs]
    b = len(seqs)
    x = torch.zeros(b, max(f.shape[0] for f in feats), feats[0].shape[1])
    steps = max(t.shape[0] for t in targ)  # joint steps (a tick's J rows share one x row
    y = torch.zeros(b, steps)              # when not autoregressive)
    m = torch.zeros(b, steps)
    for k, (f, t, s) in enumerate(zip(feats, targ, seqs)):
        x[k, : f.shape[0]] = f
        y[k, : t.shape[0]] = t
        # A tick whose target was a pushed command (DART) is an input only.
        m[k, : t.shape[0]] = torch.from_numpy(s.valid.astype(np.float32)).repeat_interleave(s.targets.shape[1])
    return x, y, m


def latent_spread(latents, seqs) -> torch.Tensor:
    """Each latent dimension's standard deviation over the pictures of ``seqs``' episodes
    (each episode once: the training split's), the scale of ``--latent-noise``."""
    n, s1, s2 = 0, 0.0, 0.0
    for e in sorted({s.episode for s in seqs}):
        x = latents[e].double()
        n, s1, s2 = n + x.shape[0], s1 + x.sum(0), s2 + (x * x).sum(0)
    mean = s1 / n
    return ((s2 / n - mean * mean).clamp(min=0.0) * n / max(n - 1, 1)).sqrt().float()


def keyframe_weights(seqs, steps: int, gain: float) -> torch.Tensor:
    """Per-step loss weights (B, steps) aligned with :func:`batch_of`'s mask: a tick weighs
    ``1 + gain * c / mean(c)``, where ``c`` is how far its motion (target - pose) departs
    from the last tick's (pose - previous pose) — the ticks where the demonstrator starts,
    stops or turns, which a policy copying its last motion gets wrong (the "copycat"
    shortcut of behaviour cloning from histories; keyframe-focused imitation upweights
    them). The mean is over the batch's valid ticks; padding and pushed targets weigh 0."""
    j = seqs[0].targets.shape[1]
    change = []
    for s in seqs:
        last = np.concatenate([np.zeros((1, j)), s.poses[1:] - s.poses[:-1]])
        change.append(np.abs((s.targets - s.poses) - last).sum(1) * s.valid)
    mean = np.concatenate([c[s.valid] for c, s in zip(change, seqs)]).mean() if any(
        s.valid.any() for s in seqs) else 1.0
    out = torch.zeros(len(seqs), steps)
    for k, (c, s) in enumerate(zip(change, seqs)):
        w = (1.0 + gain * c / max(mean, 1e-9)) * s.valid
        r = torch.from_numpy(w.astype(np.float32)).repeat_interleave(j)
        out[k, : r.shape[0]] = r
    return out


def futures_batch(seqs, steps: int) -> torch.Tensor:
    """The sequences' ``futures`` as a padded (B, steps, H*J) batch aligned with
    :func:`batch_of`'s steps: each tick's row repeated for its joints' steps."""
    j = seqs[0].targets.shape[1]
    out = torch.zeros(len(seqs), steps, seqs[0].futures.shape[1])
    for k, s in enumerate(seqs):
        f = torch.from_numpy(s.futures).repeat_interleave(j, dim=0)
        out[k, : f.shape[0]] = f
    return out


def widen_for_pose(model: dict, opt_state: dict, net, cfg: Config):
    """A controller state (and its RMSprop state) without a pose block, made to take one:
    every LSTM layer's input weights get ``num_joints`` zero columns where the pose block
    sits (after latent and task), so the widened network computes exactly what the old one
    did; the new columns' RMSprop averages start at their row's mean (not zero: a zero
    average would make the first steps on them huge)."""
    at = cfg.latent_size + cfg.num_tasks
    nj = cfg.num_joints

    def widen(w: torch.Tensor, fill: torch.Tensor) -> torch.Tensor:
        return torch.cat([w[:, :at], fill.expand(w.shape[0], nj), w[:, at:]], dim=1)

    model = dict(model)
    wide = set()
    for k in range(cfg.lstm_layers):
        key = f"controller.cells.{k}.linear.weight"
        model[key] = widen(model[key], model[key].new_zeros(1, 1))
        wide.add(f"cells.{k}.linear.weight")
    names = [n for n, _ in net.controller.named_parameters()]
    state = {}
    for i, st in opt_state["state"].items():
        st = dict(st)
        if names[int(i)] in wide and "square_avg" in st:
            sq = st["square_avg"]
            st["square_avg"] = widen(sq, sq.mean(dim=1, keepdim=True))
        state[i] = st
    return model, {"state": state, "param_groups": opt_state["param_groups"]}
