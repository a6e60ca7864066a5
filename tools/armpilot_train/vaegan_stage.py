"""The VAE-GAN stage of a run (stage 1, ``train.py``): its pictures and its loop.

:func:`inputs` gathers what the stage trains on: the run's pictures, and with ``--scenes``
those of the scene datasets too (``data.with_scenes``: pictures alone, never the
controller's); with ``--where-weight`` the where head (``where.py``) on them. Both are
checked against a resumed run's (``--resume`` in this stage needs the same scenes, weight
and target). :func:`run` trains the VAE-GAN (``vaegan.losses``) from ``st["images"]`` to
the preset's ``vaegan_images``, batches drawn with the run's ``rng``, a reconstruction grid
per epoch, a checkpoint every two minutes.
"""

from __future__ import annotations

import os
import time

import numpy as np
import torch

from . import data, vaegan, where
from .util import Frames, Progress, log, save_grid


def inputs(a, st: dict, split, frames, ckpt: str, where_saved, only, dev):
    """The VAE-GAN stage's split and frames (``split``'s, or with the scenes appended) and
    its where head (``None`` without ``--where-weight`` or past this stage)."""
    vsplit, vframes = split, frames  # the VAE-GAN stage's pictures: --scenes add to them
    if a.scenes and st["stage"] == "vaegan":
        if a.resume and st.get("scenes", []) != [os.path.realpath(d) for d in a.scenes]:
            raise SystemExit(f"--resume: {ckpt} trained its VAE-GAN with --scenes "
                             f"{' '.join(st.get('scenes', [])) or '(none)'}, not {' '.join(a.scenes)}")
        vsplit = data.with_scenes(split, a.scenes, a.data[0], only_task=only)
        vframes = Frames(vsplit)
        st["scenes"] = [os.path.realpath(d) for d in a.scenes]
    elif a.resume and st["stage"] == "vaegan" and st.get("scenes"):
        raise SystemExit(f"--resume: {ckpt} trained its VAE-GAN with --scenes {' '.join(st['scenes'])}: "
                         "name them again")
    wh = None
    was = st.get("where", {})
    if a.resume and st["stage"] == "vaegan" and (was.get("weight", 0.0), was.get("objects", 0.0)) != (
            a.where_weight, a.where_objects):
        raise SystemExit(f"--resume: {ckpt} trained its VAE-GAN with --where-weight {was.get('weight', 0.0)} "
                         f"--where-objects {was.get('objects', 0.0)}, not --where-weight {a.where_weight} "
                         f"--where-objects {a.where_objects}")
    if a.where_weight > 0 and st["stage"] == "vaegan":  # the VAE-GAN stage's "where" loss (where.py)
        wh = where.Where(vsplit, a.cfg.latent_size, a.cfg.num_joints, a.where_seconds, a.where_weight, dev,
                         objects_s=a.where_objects)
        if a.where_objects > 0 and all(np.isnan(t).all() for t, k in zip(wh.table, wh.train) if k):
            raise SystemExit(f"--where-objects {a.where_objects}: no training episode of {a.data} (nor scene of "
                             f"{a.scenes or 'no --scenes'}) says where "
                             "its objects stood (episode.json objects: datasets the simulator recorded "
                             "since the thirty-fourth session)")
        if where_saved:
            wh.load(where_saved)
        st["where"] = {"weight": a.where_weight, "seconds": list(a.where_seconds), "objects": a.where_objects}
    return vsplit, vframes, wh


def run(a, st: dict, net, disc, opts, wh, vframes, rng, bce, dev, checkpoint) -> None:
    """The stage from where ``st`` stands to its end (``st["seconds"]["vaegan"]`` its time);
    the caller marks it done."""
    pr = a.pr
    opt_e, opt_g, opt_d = opts
    t0 = time.time() - st["seconds"].get("vaegan", 0.0)
    total, bs = pr["vaegan_images"], pr["vae_batch"]
    bar = Progress("vaegan images", total)
    last_ckpt = time.time()
    net.train()
    disc.train()
    # channels-last convolutions: 1.3x the pictures a second on a 2-core CPU (2.0 against
    # 2.7 s a batch of 32, docs/results.md); the same function, back to contiguous after
    for m in (net.encoder, net.generator, disc):
        m.to(memory_format=torch.channels_last)
    while st["images"] < total:
        pairs = [vframes.index[i] for i in rng.integers(0, len(vframes.index), bs)]
        x = vframes.images(pairs).to(dev).contiguous(memory_format=torch.channels_last)
        mean, logvar = net.encoder(x)
        loss_e, loss_g, stats = vaegan.losses(net, disc, bce, pr, x, mean, logvar, opt_d, a.cfg.image_size)
        params = list(net.encoder.parameters())
        if wh is not None:
            lw, stats["where_us"] = wh.loss(mean, pairs)
            loss_e = loss_e + lw
            params += list(wh.head.parameters())
            wh.opt.zero_grad()
        opt_e.zero_grad()
        opt_g.zero_grad()
        loss_e.backward(retain_graph=True, inputs=params)
        loss_g.backward(inputs=list(net.generator.parameters()))
        opt_e.step()
        opt_g.step()
        if wh is not None:
            wh.opt.step()
        before = st["images"]
        st["images"] += bs
        info = (f"D {stats['loss_d']:.3f} feat {stats['feature_mse']:.4f} pix {stats['pixel_mse']:.4f} "
                f"G {stats['gan']:.3f}" + (f" where {stats['where_us']:.0f} {'mm' if a.where_objects else 'us'}"
                                             if wh else ""))
        st["history"].append({"stage": "vaegan", "images": st["images"], **stats})
        bar.show(st["images"], info)
        if st["images"] // pr["epoch_images"] > before // pr["epoch_images"]:
            st["epoch"] += 1
            save_grid(os.path.join(a.out, "recon", f"vaegan_{st['epoch']:03d}.png"), x.detach().cpu(),
                      net.generator(mean).detach().cpu())
            log(f"vaegan epoch {st['epoch']}: {info}")
        if time.time() - last_ckpt > 120:
            st["seconds"]["vaegan"] = time.time() - t0
            checkpoint()
            last_ckpt = time.time()
    for m in (net.encoder, net.generator, disc):
        m.to(memory_format=torch.contiguous_format)
    st["seconds"]["vaegan"] = time.time() - t0
    st["epoch"] = 0
