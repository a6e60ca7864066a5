"""The joint stage: the encoder trained through the controller, as in the paper.

Each step draws a batch of controller windows, encodes every picture of them with the
live encoder (its mean, what the exported encoder gives the runtime), and backpropagates
the MDN loss through the controller *into the encoder*. With the VAE-GAN (the paper's
full network) the same step also takes a VAE-GAN step on ``vae_batch`` of those pictures —
the encoder's KL and feature losses, the generator's, the discriminator's — so the latent
stays a VAE's while it learns what the controller needs. ``--no-vaegan`` (the paper's
ablation) runs this stage alone from a seeded encoder, with the MDN loss as the encoder's
only teacher.

Cost: every picture of every window goes through the encoder forward and backward, so a
step costs ``joint_batch × window`` encoder passes (a GPU job at the paper's sizes; on a
2-core CPU the sim-cpu encoder does a few hundred pictures a second).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from .batches import batch_of
from .data import Sequence
from . import vaegan
from .nets import mdn_nll
from .util import Progress, log


def _windows_as_batch(cuts, frames, dev):
    """The pictures of ``cuts`` (one tensor) and the windows renumbered to index a per-window
    latent list: window ``k`` is episode ``k``, its frames ``0..len``."""
    pairs = [(s.episode, int(f)) for s in cuts for f in s.frames]
    x = frames.images(pairs).to(dev)
    local = [Sequence(k, s.task, np.arange(len(s.frames)), s.targets, s.poses, s.valid, s.futures)
             for k, s in enumerate(cuts)]
    return x, local


def _latents_of(mean, cuts):
    out, at = [], 0
    for s in cuts:
        out.append(mean[at:at + len(s.frames)])
        at += len(s.frames)
    return out


def freeze_batchnorm(encoder) -> None:
    """Fine-tuning a trained encoder: its batch normalisation keeps the running statistics
    the controller's latents were computed with (eval mode) instead of normalising by a
    batch of a few correlated windows (the usual rule for fine-tuning on small batches; not
    measured apart from the learning rates and moments below, which were what threw the
    controller's NLL). Only a seeded encoder (``--no-vaegan`` from scratch) learns its
    statistics: one read back from a bundle (``--init-bundle``) has its BatchNorms folded
    into the convolutions, where batch statistics would be a different network."""
    for m in encoder.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.eval()


def validate(j, seqs):
    """Validation NLL and the heaviest component's error (µs) on the windows ``seqs``
    (``Split.val_windows``), pictures through the live encoder (no gradient); NaN where no
    step of them is the demonstrator's."""
    if not seqs:
        return float("nan"), float("nan")
    net, cfg = j.net, j.cfg
    net.eval()
    tot = err = n = 0.0
    with torch.no_grad():
        for i in range(0, len(seqs), j.batch):
            cuts = seqs[i:i + j.batch]
            x, local = _windows_as_batch(cuts, j.frames, j.dev)
            lat = _latents_of(net.encoder(x)[0], cuts)
            xb, y, m = batch_of(local, lat, cfg, j.task_vector)
            xb, y, m = xb.to(j.dev), y.to(j.dev), m.to(j.dev)
            h = j.seq.hidden(xb)
            mu, sr, al = j.seq.head_of(h, xb)
            tot += mdn_nll(mu, sr, al, y, m, j.floor).item() * m.sum().item()
            best = mu.gather(-1, al.argmax(-1, keepdim=True)).squeeze(-1)
            err += ((best - y).abs() * m).sum().item()
            n += m.sum().item()
    if n == 0:
        return float("nan"), float("nan")
    return tot / n, 2000.0 * err / n


def step(j, cuts, gen) -> dict:
    """One joint step on the windows ``cuts``; returns its losses."""
    net, disc, pr, cfg = j.net, j.disc, j.pr, j.cfg
    x, local = _windows_as_batch(cuts, j.frames, j.dev)
    mean, logvar = net.encoder(x)
    xb, y, m = batch_of(local, _latents_of(mean, cuts), cfg, j.task_vector, j.pose_noise, gen)
    xb, y, m = xb.to(j.dev), y.to(j.dev), m.to(j.dev)
    h = j.seq.hidden(xb)
    mu, sr, al = j.seq.head_of(h, xb)
    nll = mdn_nll(mu, sr, al, y, m, j.floor)
    out = {"nll": nll.item()}
    loss_e = nll
    loss_g = None
    if j.vaegan:
        pick = torch.randperm(x.shape[0], generator=gen)[: pr["vae_batch"]]
        loss_v, loss_g, stats = vaegan.losses(net, disc, j.bce, pr, x[pick], mean[pick],
                                              logvar[pick], j.opt_d, cfg.image_size, gen)
        loss_e = nll + loss_v
        out.update(stats)
    j.opt_c.zero_grad()
    j.opt_e.zero_grad()
    enc_ctl = list(net.encoder.parameters()) + list(net.controller.parameters())
    loss_e.backward(retain_graph=loss_g is not None, inputs=enc_ctl)
    if loss_g is not None:
        j.opt_g.zero_grad()
        loss_g.backward(inputs=list(net.generator.parameters()))
    torch.nn.utils.clip_grad_norm_(net.controller.parameters(), 1.0)
    torch.nn.utils.clip_grad_norm_(net.encoder.parameters(), 1.0)
    j.opt_c.step()
    j.opt_e.step()
    if loss_g is not None:
        j.opt_g.step()
    return out


def run(j, st, split, rng, epochs: int, checkpoint) -> None:
    """``epochs`` joint epochs (resumable: ``st["joint_epoch"]`` counts the done ones)."""
    t0 = time.time() - st["seconds"].get("joint", 0.0)
    for opt, lr in ((j.opt_c, j.pr["joint_lr"]), (j.opt_e, j.pr["joint_encoder_lr"]),
                    (j.opt_g, j.pr["joint_encoder_lr"]), (j.opt_d, j.pr["joint_encoder_lr"])):
        if st.get("joint_epoch", 0) == 0:
            # The earlier stages' moments were gathered on other batches (the controller's
            # 256 windows, the VAE-GAN's pictures): with them, the joint stage's first steps
            # on a few windows threw a trained controller's NLL from -4.1 to -3.9 (measured);
            # fresh moments held it.
            opt.state.clear()
        for g in opt.param_groups:
            g["lr"] = lr
    what = "with the VAE-GAN losses" if j.vaegan else "no VAE-GAN: the controller's loss alone"
    log(f"joint stage: encoder trained through the controller ({what}), {j.batch} windows of "
        f"{j.pr['window']} ticks a step, {epochs} epochs, learning rates: controller "
        f"{j.pr['joint_lr']:g}, encoder {j.pr['joint_encoder_lr']:g}")
    while st.get("joint_epoch", 0) < epochs:
        e = st.get("joint_epoch", 0)
        j.net.train()
        j.disc.train()
        if j.vaegan or j.trained_encoder:
            freeze_batchnorm(j.net.encoder)
        seqs = split.epoch(rng, j.pr["window"], j.per_episode)
        order = rng.permutation(len(seqs))
        gen = torch.Generator().manual_seed(j.seed * 104729 + e)
        bar = Progress(f"joint epoch {e + 1}/{epochs}", len(order))
        run_nll = 0.0
        for k, i in enumerate(range(0, len(order), j.batch)):
            out = step(j, [seqs[q] for q in order[i:i + j.batch]], gen)
            run_nll = out["nll"] if k == 0 else 0.95 * run_nll + 0.05 * out["nll"]
            bar.show(min(i + j.batch, len(order)), f"nll {run_nll:.3f}")
        st["joint_epoch"] = e + 1
        val, val_us = validate(j, split.val_windows(j.pr["window"]))
        st["history"].append({"stage": "joint", "epoch": e + 1, "train_nll": run_nll, "val_nll": val,
                              "val_mode_error_us": val_us, **{k: v for k, v in out.items() if k != "nll"}})
        log(f"joint epoch {e + 1}: train nll {run_nll:.3f}, validation nll {val:.3f} (whole episodes), "
            f"mode error {val_us:.0f} us")
        st["seconds"]["joint"] = time.time() - t0
        checkpoint()
