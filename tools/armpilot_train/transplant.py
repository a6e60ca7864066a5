"""A bundle's controller on another encoder (``--init-bundle DIR --encoder-from STATE``).

A new encoder (a longer VAE-GAN, say) has a latent space of its own: a controller trained
on the bundle's latents reads it as noise, and one trained from the start costs hours on a
CPU (docs/results.md). This starts from the bundle's controller instead, with the latent's
columns of every LSTM layer's gate weights mapped onto the new latent:

1. ``pictures`` pictures of the training data (drawn evenly with the run's seed) through
   both encoders (the bundle's and the checkpoint's, each in evaluation mode, the mean);
   when the new encoder reads another crop of the camera frame than the bundle's (a
   dataset recorded with ``--crop``), the bundle's encoder reads the same frames of a
   *twin* dataset instead — the same episodes recorded again with the bundle's crop
   (``--twin-data``; the simulator's recordings are the same trial for trial, only the
   stored pictures differ), checked episode by episode (task, seed, frames);
2. a ridge regression ``z_old ≈ M^T z_new`` (no intercept: the gates have no bias to take
   one; fitted on four fifths, its R² reported on the rest);
3. each layer's latent columns ``W[:, :latent]`` become ``W[:, :latent] @ M^T``, so the
   controller starts as the bundle's would on the part of its latent the new one explains;
4. the encoder (and the generator, for the recon grids and the joint stage) become the
   checkpoint's.

The controller stage then trains as usual on the new encoder's latents (the latents stage
encodes every episode again; a ``--latents-from`` must be of the same encoder).

With a twin and ``--distill-weight``, the teacher is the bundle as it was (its controller
before step 3) reading its own encoder's latents of the twin's frames (:func:`encode_all`,
or ``--twin-latents-from``), not the moved controller: the student on the new view is
pulled towards what the shipped policy does on the view it learnt, at the same moment of
the same trial, rather than towards the map's approximation of it.
"""

from __future__ import annotations

import os

import numpy as np
import torch

from dataclasses import replace

from armpilot_export.model import ArmPilotNet

from . import from_bundle
from .args import ENC_DEFAULTS, WHOLE, data_crop
from .batches import batch_of
from .util import Frames, aligned_latents, encode_episode, episode_key, log, save

RIDGE = 1e-3  # times the mean squared latent value, per dimension


def _encode(encoder, frames, pairs, dev) -> np.ndarray:
    out = []
    with torch.no_grad():
        for i in range(0, len(pairs), 256):
            x = frames.images(pairs[i:i + 256]).to(dev)
            out.append(encoder(x)[0].cpu().numpy().astype(np.float64))
    return np.concatenate(out)


def fit(z_new: np.ndarray, z_old: np.ndarray, held_out: float = 0.2) -> tuple[np.ndarray, float]:
    """``M`` with ``z_old ≈ z_new @ M`` (ridge, no intercept) and the held-out R² (1 − the
    residual's sum of squares over the old latents' about their mean), fitted on the rest;
    then refitted on all rows."""
    n = len(z_new)
    k = max(1, int(n * (1 - held_out)))

    def solve(a, b):
        lam = RIDGE * float((a * a).mean()) * len(a)
        return np.linalg.solve(a.T @ a + lam * np.eye(a.shape[1]), a.T @ b)

    r2 = float("nan")
    if k < n:
        m = solve(z_new[:k], z_old[:k])
        res = z_old[k:] - z_new[k:] @ m
        tot = z_old[k:] - z_old[k:].mean(0)
        r2 = 1.0 - float((res * res).sum() / max((tot * tot).sum(), 1e-12))
    return solve(z_new, z_old), r2


def encode_all(encoder, frames, dev) -> list:
    """Every picture of ``frames``' episodes through ``encoder`` (evaluation mode, the
    mean): one [frames, latent] tensor an episode, in the split's order."""
    encoder.eval()
    with torch.no_grad():
        return [encode_episode(encoder, frames, e, dev) for e in range(len(frames.split.episodes))]


def teacher_view(x, seqs, twin_latents, cfg, task_vector) -> torch.Tensor:
    """The batch ``x`` with its latent block replaced by the twin's latents of the same
    frames (the teacher's input; the rest — task, pose, joints — is the same)."""
    xt = x.clone()
    lat = cfg.latent_size
    xt[..., :lat] = batch_of(seqs, twin_latents, cfg, task_vector)[0][..., :lat].to(x.device)
    return xt


def twin_frames(paths, split, crop: tuple, load):
    """The pictures of ``paths`` (``load(paths)``: a split made as the run's) beside the
    run's ``split``, frame for frame: the same episodes in the same order (task, seed and
    length each), their pictures cropped to ``crop``; anything else is an error naming the
    twin."""
    got = data_crop(paths[0])
    if got != tuple(crop):
        raise SystemExit(f"--twin-data {paths[0]}: its pictures are cropped to {list(got)}, the "
                         f"bundle's encoder reads {list(crop)}: record the twin with the bundle's crop")
    other = load(paths)
    if len(other.episodes) != len(split.episodes):
        raise SystemExit(f"--twin-data {' '.join(paths)}: {len(other.episodes)} episodes to train on, "
                         f"--data has {len(split.episodes)}: expected the same recordings")
    for mine, theirs in zip(split.episodes, other.episodes):
        a = (mine.meta.get("task"), mine.meta.get("seed"), len(mine))
        b = (theirs.meta.get("task"), theirs.meta.get("seed"), len(theirs))
        if a != b:
            raise SystemExit(f"--twin-data: episode {theirs.path} (task, seed, frames) {b} stands beside "
                             f"{mine.path}'s {a}: expected the same recordings with another crop")
    return Frames(other)


def encoder_options(config: dict | None) -> dict:
    """The encoder options (``ENC_DEFAULTS``' keys) a checkpoint's saved config gives."""
    return {k: (config or {}).get(k, v) for k, v in ENC_DEFAULTS.items()}


def run(net: ArmPilotNet, state_path: str, frames, seed: int, dev, pictures: int = 4096,
        twin=None) -> dict:
    """Move ``net`` (filled from a bundle) onto the encoder of the checkpoint ``state_path``
    (see the module docs); returns what was done, for the run's state."""
    try:
        saved = torch.load(state_path, map_location=dev, weights_only=False)
        model = saved["model"]
    except Exception as e:  # missing, not a pickle, not torch's, no weights: all the same to the user
        raise SystemExit(f"--encoder-from {state_path}: not a training checkpoint (state.pt) ({e})")
    crop = tuple((saved.get("config") or {}).get("crop", WHOLE))
    if crop != tuple(net.cfg.crop):
        raise SystemExit(f"--encoder-from {state_path}: its encoder learnt pictures cropped to "
                         f"{list(crop)}, --data's are cropped to {list(net.cfg.crop)}")
    enc = {k[len("encoder."):]: v for k, v in model.items() if k.startswith("encoder.")}
    gen = {k[len("generator."):]: v for k, v in model.items() if k.startswith("generator.")}
    # the encoder's own options (--coord-conv, --keypoints) come with it
    cfg = replace(net.cfg, **encoder_options(saved.get("config")))
    new = type(net.encoder)(cfg).to(dev)
    try:
        new.load_state_dict(enc)
        if gen:
            net.generator.load_state_dict(gen)
    except RuntimeError as e:
        raise SystemExit(f"--encoder-from {state_path}: its encoder is not this preset's "
                         f"(--preset differs?): {str(e).splitlines()[0]}")
    net.encoder.eval()
    new.eval()
    rng = np.random.default_rng(seed)
    take = rng.choice(len(frames.index), size=min(pictures, len(frames.index)), replace=False)
    pairs = [frames.index[i] for i in sorted(take)]
    order = rng.permutation(len(pairs))  # the held-out fifth from all over the data
    z_old = _encode(net.encoder, frames if twin is None else twin, pairs, dev)[order]
    z_new = _encode(new, frames, pairs, dev)[order]
    m, r2 = fit(z_new, z_old)
    lat = net.cfg.latent_size
    mt = torch.from_numpy(m.T).to(dtype=torch.float32, device=dev)
    with torch.no_grad():
        for cell in net.controller.cells:
            w = cell.linear.weight
            w[:, :lat] = w[:, :lat] @ mt
    if cfg == net.cfg:
        net.encoder.load_state_dict(new.state_dict())
    else:  # another kind of encoder: the module itself (the caller rebinds its optimiser)
        net.encoder, net.cfg = new, cfg
    return {"encoder_from": state_path, "pictures": len(pairs), "r2": r2, "twin": twin is not None,
            "vaegan_images": saved.get("run", {}).get("images")}


def start(a, net: ArmPilotNet, split, frames, st: dict, dev, load) -> None:
    """The run's transplant, once (``--encoder-from``; ``a`` the parsed arguments,
    ``load(paths)`` a split made as the run's): the twin checked, with ``--distill-weight``
    the teacher and its latents of the twin saved in the run directory (``teacher.pt``,
    ``twin_latents.pt``), then :func:`run`; what was done goes into ``st``."""
    twin = None
    theirs = from_bundle.crop_of(a.init_bundle)
    if a.twin_data:
        twin = twin_frames(a.twin_data, split, theirs, load)
    elif theirs != tuple(net.cfg.crop):
        raise SystemExit(f"--encoder-from: the bundle's encoder reads pictures cropped to {list(theirs)}, "
                         f"--data's are cropped to {list(net.cfg.crop)}: give --twin-data, the same "
                         "episodes recorded with the bundle's crop")
    if twin is not None and a.distill_weight > 0:
        # the teacher: the bundle as it is now, reading its own encoder's latents of the
        # twin's frames; saved before the map changes the controller
        save(os.path.join(a.out, "teacher.pt"), net.controller.state_dict())
        if a.twin_latents_from:
            tl = aligned_latents(torch.load(a.twin_latents_from, weights_only=False), twin.split,
                                 lambda: twin.split.episodes)
            if any(len(z) != len(ep) for z, ep in zip(tl, twin.split.episodes)):
                raise SystemExit(f"--twin-latents-from {a.twin_latents_from}: its latents do not "
                                 "match the twin's frames (another recording?)")
        else:
            tl = encode_all(net.encoder, twin, dev)
        save(os.path.join(a.out, "twin_latents.pt"),
             {"latents": tl, "episodes": [episode_key(ep) for ep in twin.split.episodes]})
        st["twin_teacher"] = True
        log("the teacher: the bundle's controller on its own encoder's latents of --twin-data")
    st["transplant"] = run(net, a.encoder_from, frames, a.seed, dev, twin=twin)
    log(f"the bundle's controller moved onto the encoder of {a.encoder_from} "
        f"({st['transplant']['pictures']} pictures: the new latent explains "
        f"R² {st['transplant']['r2']:.3f} of the bundle's)")
