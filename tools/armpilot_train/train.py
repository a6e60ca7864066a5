"""Train the paper's network on an armpilot dataset and export the bundle.

    python -m armpilot_train --data demos --out runs/full --preset sim-cpu

Stages (each checkpointed; ``--resume`` continues where a run stopped):

1. ``vaegan``: the VAE-GAN (encoder, generator, discriminator; Larsen et al.) on the
   dataset's pictures: encoder loss KL + feature MSE (the reconstruction compared on the
   discriminator's third conv), generator loss feature MSE - discriminator loss,
   discriminator loss the mean of three cross-entropies (real, reconstruction, prior
   sample); Adam 1e-4, beta1 0.5, weight decay 1e-5 (one step: ``vaegan.py``, shared with
   the joint stage; the stage's pictures and loop: ``vaegan_stage.py``, ``--scenes`` among them). A reconstruction grid PNG per epoch. ``--where-weight`` adds a
   training-only loss on the encoder: the demonstrator's later pose read from each
   training picture's latent (``where.py``).
   The sim-cpu preset adds a pixel MSE term (weight ``pixel``), weights the feature and
   GAN terms down (``feat`` 0.1, ``gan`` 0.01: Larsen et al.'s gamma), trains at 5e-4 and
   skips discriminator updates while its loss is under ``d_floor``: with the small budget
   of a CPU the paper's losses let the discriminator win outright (loss 0.000 after 2,000
   pictures) and the generator drew noise (measured). The paper preset keeps the
   paper's losses and rate.
2. ``latents``: every picture of every episode through the trained encoder (mean;
   ``latents_stage.py``).
3. ``controller``: the 3-layer layer-normalised LSTM with skip connections and the MDN
   head, on whole episodes at the model's rate (offset copies), one step per joint,
   teacher forcing of the previous joint; plain MDN negative log-likelihood, RMSProp,
   gradient clip 1.0, dropout 0.5; an epoch passes every training episode once at a
   random one of its offset copies, as a window of ``window`` ticks (the paper's 50; from
   the episode's start half of the time, the LSTM starting from zero; ``--windows-per-episode``
   draws several an epoch; a resumed run goes on with the saved draws); validation NLL, the heaviest
   component's and the mixture mean's errors (µs) per epoch on the held-out episodes
   whole, cut into consecutive windows (``Split.val_windows``; NaN where no step of them
   is the demonstrator's). ``--sigma-floor-us`` bounds the mixture's sigma in the loss, so that
   the ticks where a joint holds exactly still cannot buy an unbounded likelihood.
   ``--future-ticks``: a training-only head (``nets.FutureHead``, not exported) on the
   LSTM's state predicts the pose those ticks ahead, its L1 loss added to the MDN's.
4. ``joint`` (``--joint-epochs``, ``joint.py``): the encoder trained through the
   controller — every window's pictures through the live encoder, the MDN loss
   backpropagated into it — with a VAE-GAN step on some of those pictures beside (the
   paper trains everything jointly; on a CPU this stage is short or skipped, see the
   presets). ``--no-vaegan`` (the paper's ablation) skips stages 1–3 and runs this one
   alone from a seeded encoder, without the VAE-GAN losses.
5. ``export``: the bundle through tools/armpilot_export (golden vectors), then
   ``armpilot check`` on it when the binary is found.

``--init-from STATE`` starts from another run's weights (``init_from.py``); ``--init-bundle DIR`` from an
exported bundle's (``from_bundle.py``: the encoder and controller read back from the ONNX
files and checked against onnxruntime), at the latents stage; with ``--encoder-from STATE``
the bundle's controller on another run's encoder (``transplant.py``); with ``--places-from
SCENES`` the objects' places, read from the bundle's latent by a ridge fitted on many scenes,
written into the latent dimensions its controller reads least (``places.py``).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from types import SimpleNamespace
from dataclasses import asdict, replace

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_export.export import export_bundle  # noqa: E402
from armpilot_export.model import ArmPilotNet, Encoder, init_seeded  # noqa: E402

from . import data  # noqa: E402
from .args import CTL_DEFAULTS, ENC_DEFAULTS, STAGES, WHOLE, parse  # noqa: E402
from .export_run import armpilot_check  # noqa: E402
from .batches import batch_of, futures_batch, keyframe_weights, latent_spread  # noqa: E402
from .nets import (Discriminator, FutureHead, SeqController, drop_task_vector, fold_mu_scale,  # noqa: E402
                   mdn_nll)
from . import from_bundle, init_from, joint, latents_stage, places, transplant, vaegan_stage  # noqa: E402
from .distill import Distiller, episodes_under  # noqa: E402
from .util import Frames, Progress, draws, log, save  # noqa: E402


def main(argv=None) -> None:
    a = parse(argv)
    pr, cfg, mu_scale, floor = a.pr, a.cfg, a.mu_scale, a.floor
    torch.set_num_threads(a.threads)
    dev = torch.device(a.device)
    ckpt = os.path.join(a.out, "state.pt")
    os.makedirs(os.path.join(a.out, "recon"), exist_ok=True)
    torch.manual_seed(a.seed)
    net = init_seeded(ArmPilotNet(cfg), a.seed).to(dev)
    fold_mu_scale(net.controller, 1.0 / mu_scale)  # the same initial means, in scaled units
    disc = Discriminator(pr["disc"], cfg.image_size).to(dev)
    lr = pr["vae_lr"]
    opt_e = torch.optim.Adam(net.encoder.parameters(), lr, betas=(0.5, 0.999), weight_decay=1e-5)
    opt_g = torch.optim.Adam(net.generator.parameters(), lr, betas=(0.5, 0.999), weight_decay=1e-5)
    opt_d = torch.optim.Adam(disc.parameters(), lr, betas=(0.5, 0.999), weight_decay=1e-5)
    if a.optimizer == "adam":
        opt_c = torch.optim.Adam(net.controller.parameters(), lr=pr["lr"])
    else:
        opt_c = torch.optim.RMSprop(net.controller.parameters(), lr=pr["lr"], alpha=0.999)
    fut = opt_a = None
    if a.horizons:  # training only: not part of the exported network
        fut = FutureHead(cfg.lstm_layers * cfg.lstm_cells, cfg.num_joints, a.horizons).to(dev)
        opt_a = torch.optim.Adam(fut.parameters(), lr=pr["lr"])
    st = {"stage": "vaegan", "images": 0, "epoch": 0, "history": [], "seconds": {}}
    where_saved = None
    if a.resume and os.path.exists(ckpt):
        s = torch.load(ckpt, map_location=dev, weights_only=False)
        opts = transplant.encoder_options(s.get("config"))
        if "transplant" in s.get("run", {}) and opts != transplant.encoder_options(asdict(cfg)):
            # a moved encoder (--encoder-from) keeps its own options (--coord-conv, --keypoints)
            cfg = a.cfg = net.cfg = replace(cfg, **opts)
            net.encoder = Encoder(cfg).to(dev)
            opt_e = torch.optim.Adam(net.encoder.parameters(), lr, betas=(0.5, 0.999), weight_decay=1e-5)
        saved = {**CTL_DEFAULTS, **ENC_DEFAULTS, "crop": WHOLE, **(s.get("config") or {})}
        saved["crop"], saved["latched"] = tuple(saved["crop"]), tuple(saved["latched"])
        if saved["latched"]:  # held from the first tick: the bundle's or the places' (places.py)
            cfg = a.cfg = net.cfg = replace(cfg, latched=saved["latched"])
        if saved["crop"] != cfg.crop:
            raise SystemExit(f"--resume: {ckpt} was trained on pictures cropped to {list(saved['crop'])}, "
                             f"--data's are cropped to {list(cfg.crop)}")
        if {k: v for k, v in saved.items() if k != "dropout"} != \
                {k: v for k, v in asdict(cfg).items() if k != "dropout"}:
            raise SystemExit(f"--resume: {ckpt} was trained with model config {s.get('config')}, "
                             f"these arguments give {asdict(cfg)} (--preset or --pose-input differ)")
        net.load_state_dict(s["model"])
        disc.load_state_dict(s["disc"])
        for o, k in ((opt_e, "opt_e"), (opt_g, "opt_g"), (opt_d, "opt_d"), (opt_c, "opt_c")):
            o.load_state_dict(s[k])
        if a.lr is not None:  # a new rate for the rest of the run
            for g in opt_c.param_groups:
                g["lr"] = a.lr
        st = s["run"]
        if st.get("mu_scale", 1.0) != mu_scale:
            raise SystemExit(f"--resume: {ckpt} trained the means at scale {st.get('mu_scale', 1.0)} "
                             f"model units, --mu-scale-us gives {mu_scale}")
        if st.get("optimizer", "rmsprop") != a.optimizer:
            raise SystemExit(f"--resume: {ckpt} trained the controller with --optimizer "
                             f"{st.get('optimizer', 'rmsprop')}, not {a.optimizer}")
        if st["epoch"] > 0 and tuple(st.get("future_ticks", ())) != a.horizons:
            raise SystemExit(f"--resume: {ckpt} trained the controller with --future-ticks "
                             f"{','.join(map(str, st.get('future_ticks', ()))) or '(none)'}, not "
                             f"{a.future_ticks or '(none)'}")
        if fut is not None and "aux" in s:
            fut.load_state_dict(s["aux"])
            opt_a.load_state_dict(s["opt_a"])
        torch.set_rng_state(s["torch_rng"])
        where_saved = s.get("where")
        log(f"resumed {ckpt}: stage {st['stage']}, {st['images']} images, epoch {st['epoch']}")
    elif a.resume:
        raise SystemExit(f"--resume: no {ckpt}")
    elif a.init_bundle:
        from_bundle.load(net, a.init_bundle, mu_scale, controller=not a.fresh_controller)
        theirs = from_bundle.crop_of(a.init_bundle)
        if theirs != cfg.crop and not a.encoder_from:
            raise SystemExit(f"--init-bundle {a.init_bundle}: its encoder reads pictures cropped to "
                             f"{list(theirs)}, --data's are cropped to {list(cfg.crop)}: record with "
                             "its crop, or move its controller onto an encoder of these pictures "
                             "(--encoder-from STATE --twin-data DATASETS)")
        st = {"stage": "latents", "images": 0, "epoch": 0, "history": [], "seconds": {},
              "init_bundle": os.path.abspath(a.init_bundle), "fresh_controller": a.fresh_controller}
        if a.latents_from:  # the latents stage encodes only the episodes it lacks
            shutil.copyfile(a.latents_from, os.path.join(a.out, "latents.pt"))
            st["latents_reuse"] = True
        log(f"initialised the encoder and controller from the bundle {a.init_bundle} (checked "
            f"against onnxruntime){'; latents from ' + a.latents_from if a.latents_from else ''}")
        held = from_bundle.latched_of(a.init_bundle)
        if held and a.places_from:
            raise SystemExit(f"--init-bundle {a.init_bundle}: its latent already holds places (encoder."
                             "latched): start --places-from from the bundle it was trained from")
        if a.places_from:
            st["places"] = places.fold(net, a.places_from, a.seed, dev, a.places_gain, set(a.places_tasks))
            held = tuple(st["places"]["dims"])
        if held:  # the runtime holds them from the task's first tick; the latents will too
            if a.encoder_from or pr["joint_epochs"] > 0:
                raise SystemExit("latched latent dimensions (--places-from, or a bundle's encoder.latched) "
                                 "are held in the latents stage's latents: not with --encoder-from or "
                                 "--joint-epochs, whose encoder's pictures are not latched")
            cfg = a.cfg = net.cfg = replace(cfg, latched=held)
    elif a.init_from:
        st = init_from.start(a, net, disc, {"opt_e": opt_e, "opt_g": opt_g, "opt_d": opt_d, "opt_c": opt_c},
                             mu_scale, dev)

    if a.resume and st.get("no_vaegan", False) != a.no_vaegan:
        raise SystemExit(f"--resume: {ckpt} was {'' if st.get('no_vaegan') else 'not '}a --no-vaegan run")
    if a.resume and st["stage"] == "export" and st.get("joint_epoch", 0) < pr["joint_epochs"]:
        st["stage"] = "joint"  # more joint epochs than the run had: go on with them
    if a.no_vaegan and st["stage"] in ("vaegan", "latents", "controller"):
        st["stage"] = "joint"  # the ablation: the encoder learns through the controller alone
    st["no_vaegan"] = a.no_vaegan
    st["optimizer"] = a.optimizer
    st["mu_scale"] = mu_scale
    st["sigma_floor"] = floor
    st["future_ticks"] = list(a.horizons)
    st["keyframe_weight"] = a.keyframe_weight
    st["latent_noise"] = a.latent_noise
    st["single_task"] = a.single_task
    rng = draws(a.seed, st, s if a.resume else None)

    def checkpoint():
        save(ckpt, {"model": net.state_dict(), "disc": disc.state_dict(), "opt_e": opt_e.state_dict(),
                    "opt_g": opt_g.state_dict(), "opt_d": opt_d.state_dict(), "opt_c": opt_c.state_dict(),
                    "run": st, "torch_rng": torch.get_rng_state(), "np_rng": rng.bit_generator.state,
                    "config": asdict(cfg), **({"aux": fut.state_dict(), "opt_a": opt_a.state_dict()} if fut else {}),
                    **({"where": wh.state()} if wh else {})})

    only = a.single_task - 1 if a.single_task else None
    split = data.load(a.data, a.rate, a.offsets, a.val, a.seed, only_task=only, horizons=a.horizons)
    frames = Frames(split)
    vsplit, vframes, wh = vaegan_stage.inputs(a, st, split, frames, ckpt, where_saved, only, dev)
    log(f"{len(split.episodes)} episodes: {len(split.train)} training (x{a.offsets} offset copies), "
        f"{len(split.val)} validation; {len(frames.index)} pictures; preset {a.preset}"
        + (f"; the VAE-GAN also on {vsplit.scenes} scenes ({len(vframes.index) - len(frames.index)} pictures)"
           if vsplit.scenes else ""))
    if a.encoder_from and "transplant" not in st:  # once: a resumed run has the moved weights
        transplant.start(a, net, split, frames, st, dev, lambda paths: data.load(
            paths, a.rate, a.offsets, a.val, a.seed, only_task=only, horizons=a.horizons))
        if net.cfg != cfg:  # an encoder of other options (--coord-conv, --keypoints) came with it
            cfg = a.cfg = net.cfg
            opt_e = torch.optim.Adam(net.encoder.parameters(), lr, betas=(0.5, 0.999), weight_decay=1e-5)
        checkpoint()
    bce = torch.nn.BCEWithLogitsLoss()

    def stage_done(name):
        st["stage"] = STAGES[STAGES.index(name) + 1]
        checkpoint()
        if a.stop_after == name:
            log(f"stopping after {name} (--stop-after)")
            sys.exit(0)

    # ---------------------------------------------------------------- 1. VAE-GAN
    if st["stage"] == "vaegan":
        vaegan_stage.run(a, st, net, disc, (opt_e, opt_g, opt_d), wh, vframes, rng, bce, dev, checkpoint)
        stage_done("vaegan")

    # ---------------------------------------------------------------- 2. latents
    lat_path = os.path.join(a.out, "latents.pt")
    if st["stage"] == "latents":
        latents_stage.run(a, st, net, split, frames, lat_path, dev)
        stage_done("latents")
    latents = latents_stage.load(a, split, lat_path, cfg.latched)

    # ---------------------------------------------------------------- 3. controller
    seq = SeqController(net.controller, mu_scale)
    task_vector = a.single_task is None

    val_windows = split.val_windows(pr["window"])

    def evaluate(seqs):
        """Validation NLL, and the mean abs errors of the heaviest component's mu and of the
        mixture's mean in microseconds (pulse = 2000 y; teacher forced): figures a roboticist
        can read; with --future-ticks also the future head's error (us). NaN where the
        windows hold no demonstrator's target."""
        nan4 = float("nan"), float("nan"), float("nan"), float("nan")
        if not seqs:
            return nan4
        net.controller.eval()
        tot, err, err_mean, err_fut, n = 0.0, 0.0, 0.0, 0.0, 0
        with torch.no_grad():
            for i in range(0, len(seqs), pr["ctl_batch"]):
                cut = seqs[i:i + pr["ctl_batch"]]  # windows already (Split.val_windows)
                x, y, m = batch_of(cut, latents, cfg, task_vector)
                x = x.to(dev)
                h = seq.hidden(x)
                mu, sr, al = seq.head_of(h, x)
                y, m = y.to(dev), m.to(dev)
                if fut is not None:
                    err_fut += fut.loss(seq.per_step(h), futures_batch(cut, m.shape[1]).to(dev), m)[1].item() * m.sum().item()
                tot += mdn_nll(mu, sr, al, y, m, floor).item() * m.sum().item()
                best = mu.gather(-1, al.argmax(-1, keepdim=True)).squeeze(-1)
                err += ((best - y).abs() * m).sum().item()
                mean = (torch.softmax(al, -1) * mu).sum(-1)
                err_mean += ((mean - y).abs() * m).sum().item()
                n += m.sum().item()
        if n == 0:
            return nan4
        return (tot / n, 2000.0 * err / n, 2000.0 * err_mean / n,
                err_fut / n if fut is not None else float("nan"))

    def copy_baseline(seqs):
        """The mode error's yardstick: predict each command as the tick's pose (stand
        still), mean abs error in microseconds over the same windows and ticks."""
        err, n = 0.0, 0
        for w in seqs:
            err += float((np.abs(w.targets - w.poses) * w.valid[:, None]).sum())
            n += int(w.valid.sum()) * w.targets.shape[1]
        return 2000.0 * err / n if n else float("nan")

    if st["stage"] == "controller":
        log(f"validation: {len(val_windows)} windows, every held-out episode whole; standing "
            f"still (each command = the tick's pose) errs {copy_baseline(val_windows):.1f} us a joint"
            + ("" if sum(int(w.valid.sum()) for w in val_windows) else
               " (nan: no demonstrator's target in them, every step the policy's or pushed)"))
        if fut is not None:
            still = np.mean([np.abs(w.futures).mean() for w in val_windows])
            log(f"validation: the future head's yardstick (the arm stays where it is) errs "
                f"{2000.0 * still:.1f} us a joint and horizon ({a.future_ticks} ticks)")
        t0 = time.time() - st["seconds"].get("controller", 0.0)
        bs = pr["ctl_batch"]
        lat_noise = None
        if a.latent_noise > 0:
            spread = latent_spread(latents, [c for copies in split.train for c in copies[:1]])
            lat_noise = a.latent_noise * spread
            log(f"latent noise: {a.latent_noise} x each dimension's spread (median "
                f"{spread.median().item():.3f})")
        twin_lat = None
        if st.get("twin_teacher"):
            twin_lat = torch.load(os.path.join(a.out, "twin_latents.pt"), weights_only=False)["latents"]
        skip = episodes_under(split.episodes, a.distill_skip)
        if a.distill_skip:
            log(f"distillation: the teacher leaves out {len(skip)} episodes of {', '.join(a.distill_skip)}")
        dist = (Distiller(net.controller, mu_scale, a.distill_weight, os.path.join(a.out, "teacher.pt"),
                          fresh=st["epoch"] == 0 and twin_lat is None, skip=skip)
                if a.distill_weight > 0 else None)
        while st["epoch"] < pr["ctl_epochs"]:
            net.controller.train()
            seqs = split.epoch(rng, pr["window"], a.windows_per_episode)
            gen = torch.Generator().manual_seed(a.seed * 7919 + st["epoch"])
            order = rng.permutation(len(seqs))
            bar = Progress(f"controller epoch {st['epoch'] + 1}/{pr['ctl_epochs']}", len(order))
            run = 0.0
            for k, i in enumerate(range(0, len(order), bs)):
                batch = [seqs[j] for j in order[i:i + bs]]
                x, y, m = batch_of(batch, latents, cfg, task_vector, a.pose_noise_us / 2000.0, gen, lat_noise)
                if a.keyframe_weight > 0:
                    m = keyframe_weights(batch, m.shape[1], a.keyframe_weight)
                x, m = x.to(dev), m.to(dev)
                h = seq.hidden(x)
                mu, sr, al = seq.head_of(h, x)
                loss = mdn_nll(mu, sr, al, y.to(dev), m, floor)
                total = loss
                if dist is not None:
                    xt = x if twin_lat is None else transplant.teacher_view(x, batch, twin_lat, cfg, task_vector)
                    total = total + dist.weight * dist.loss(xt, batch, mu, sr, al, floor, gen)
                if fut is not None:
                    aux, _ = fut.loss(seq.per_step(h), futures_batch(batch, m.shape[1]).to(dev), m)
                    total = total + a.future_weight * aux
                    opt_a.zero_grad()
                opt_c.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(net.controller.parameters(), 1.0)
                opt_c.step()
                if fut is not None:
                    opt_a.step()
                run = loss.item() if k == 0 else 0.95 * run + 0.05 * loss.item()
                bar.show(min(i + bs, len(order)), f"nll {run:.3f}")
            st["epoch"] += 1
            val, val_us, val_mean_us, val_fut_us = evaluate(val_windows)
            st["history"].append({"stage": "controller", "epoch": st["epoch"], "train_nll": run,
                                  "val_nll": val, "val_mode_error_us": val_us,
                                  "val_mean_error_us": val_mean_us, "val_future_error_us": val_fut_us})
            log(f"controller epoch {st['epoch']}: train nll {run:.3f}, validation nll {val:.3f}, "
                f"mode error {val_us:.0f} us, mixture mean's error {val_mean_us:.0f} us"
                + (f", future error {val_fut_us:.0f} us" if fut is not None else ""))
            st["seconds"]["controller"] = time.time() - t0
            checkpoint()
        stage_done("controller")

    # ---------------------------------------------------------------- 4. joint
    if st["stage"] == "joint":
        if pr["joint_epochs"] > 0:
            j = SimpleNamespace(net=net, disc=disc, seq=seq, cfg=cfg, pr=pr, frames=frames, dev=dev,
                                floor=floor, task_vector=task_vector, pose_noise=a.pose_noise_us / 2000.0,
                                batch=pr["joint_batch"], per_episode=a.windows_per_episode, seed=a.seed,
                                # a bundle has no generator or discriminator: from one, the
                                # joint stage is the controller's loss alone
                                vaegan=not a.no_vaegan and "init_bundle" not in st,
                                trained_encoder="init_bundle" in st or "init_from" in st,
                                bce=bce, opt_c=opt_c, opt_e=opt_e, opt_g=opt_g, opt_d=opt_d)
            joint.run(j, st, split, rng, pr["joint_epochs"], checkpoint)
        stage_done("joint")

    # ---------------------------------------------------------------- 5. export
    final = os.path.join(a.out, "final.pt")
    fold_mu_scale(net.controller, mu_scale)  # the plain controller computes the same
    if a.single_task:
        drop_task_vector(net.controller)  # trained without it: the runtime's one-hot must not act
    save(final, {"model": net.state_dict(), "config": asdict(cfg)})
    bundle = os.path.join(a.out, "bundle")
    if os.path.exists(bundle):
        shutil.rmtree(bundle)
    ds_meta = json.load(open(os.path.join(a.data[0], "dataset.json")))
    names = " + ".join(os.path.basename(os.path.normpath(d)) for d in a.data)
    desc = (f"{a.preset} preset, seed {a.seed}, trained on {len(split.episodes)} episodes of "
            f"{names} ({ds_meta['fps']} Hz, {', '.join(ds_meta['tasks'])})"
            + (f", task {a.single_task} only" if a.single_task else "")
            + (", no VAE-GAN" if a.no_vaegan else "")
            + (f", the VAE-GAN also on the scenes of {' + '.join(map(os.path.basename, st['scenes']))}"
               if st.get("scenes") else "")
            + (f", from the bundle {st['init_bundle']}" if "init_bundle" in st else "")
            + (" (its encoder; the controller trained from scratch)" if st.get("fresh_controller") else "")
            + (f", the objects' places read into {len(st['places']['dims'])} of its latent's dimensions "
               f"from {st['places']['scenes']} scenes" if "places" in st else "")
            + (f", {st.get('joint_epoch', 0)} joint epochs" if st.get("joint_epoch") else ""))
    export_bundle(bundle, seed=a.seed, checkpoint=final, name=a.name, version=a.model_version,
                  description=desc, bias=a.bias)
    with open(os.path.join(a.out, "history.json"), "w") as f:
        json.dump(st, f, indent=1)
    log(f"stage seconds: {json.dumps({k: round(v) for k, v in st['seconds'].items()})}")
    armpilot_check(bundle, a.armpilot)
    log(f"bundle: {bundle}")
