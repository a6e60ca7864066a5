"""Train the paper's network on an armpilot dataset and export the bundle.

    python -m armpilot_train --data demos --out runs/full --preset sim-cpu

Stages (each checkpointed; ``--resume`` continues where a run stopped):

1. ``vaegan``: the VAE-GAN (encoder, generator, discriminator; Larsen et al.) on the
   dataset's pictures: encoder loss KL + feature MSE (the reconstruction compared on the
   discriminator's third conv), generator loss feature MSE - discriminator loss,
   discriminator loss the mean of three cross-entropies (real, reconstruction, prior
   sample); Adam 1e-4, beta1 0.5, weight decay 1e-5. A reconstruction grid PNG per epoch.
   The sim-cpu preset adds a pixel MSE term (weight ``pixel``), weights the feature and
   GAN terms down (``feat`` 0.1, ``gan`` 0.01: Larsen et al.'s gamma), trains at 5e-4 and
   skips discriminator updates while its loss is under ``d_floor``: with the small budget
   of a CPU the paper's losses let the discriminator win outright (loss 0.000 after 2,000
   pictures) and the generator drew noise (measured). The paper preset keeps the
   paper's losses and rate.
2. ``latents``: every picture of every episode through the trained encoder (mean).
3. ``controller``: the 3-layer layer-normalised LSTM with skip connections and the MDN
   head, on whole episodes at the model's rate (offset copies), one step per joint,
   teacher forcing of the previous joint; plain MDN negative log-likelihood, RMSProp,
   gradient clip 1.0, dropout 0.5; an epoch passes every training episode once at a
   random one of its offset copies, as a window of ``window`` ticks (the paper's 50; from
   the episode's start half of the time, the LSTM starting from zero); validation NLL
   per epoch on the first window of the held-out episodes.
4. ``joint`` (``--joint-epochs``): encoder and controller fine-tuned together through
   the pictures, with the VAE-GAN losses kept on (the paper trains everything jointly;
   on a CPU this stage is short or skipped, see the presets).
5. ``export``: the bundle through tools/armpilot_export (golden vectors), then
   ``armpilot check`` on it when the binary is found.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import asdict

import numpy as np
import torch
from PIL import Image

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_export.export import export_bundle  # noqa: E402
from armpilot_export.model import ArmPilotNet, Config, Encoder, init_seeded  # noqa: E402

from . import data  # noqa: E402
from .nets import Discriminator, SeqController, fold_mu_scale, kl_loss, mdn_nll  # noqa: E402

STAGES = ["vaegan", "latents", "controller", "joint", "export"]

PRESETS = {
    # Sized for a 2-core CPU: the paper's architecture with the convolutions' widths / 8.
    "sim-cpu": dict(conv=(16, 32, 64, 128), disc=(8, 32, 64, 64), vaegan_images=24_000, vae_batch=32,
                    pixel=1.0, feat=0.1, gan=0.01, d_floor=0.2, vae_lr=5e-4,
                    epoch_images=5_000, ctl_epochs=80, ctl_batch=32, lr=0.003, joint_epochs=0, window=50),
    # The paper's sizes, for a GPU.
    "paper": dict(conv=(128, 256, 512, 1024), disc=(32, 128, 256, 256), vaegan_images=2_000_000,
                  pixel=0.0, feat=1.0, gan=1.0, d_floor=0.0, vae_lr=1e-4,
                  vae_batch=100, epoch_images=50_000, ctl_epochs=300, ctl_batch=128, lr=0.005,
                  joint_epochs=50, window=50),
    # Seconds, for tests.
    "tiny": dict(conv=(4, 8, 8, 16), disc=(4, 8, 8, 8), vaegan_images=64, vae_batch=8, epoch_images=32,
                 pixel=1.0, feat=0.1, gan=0.01, d_floor=0.2, vae_lr=5e-4,
                 ctl_epochs=2, ctl_batch=4, lr=0.005, joint_epochs=0, window=20),
}


# The controller's config fields, with what a checkpoint written before them means.
CTL_DEFAULTS = {"pose_input": False, "pose_residual": False, "pose_center": 0.0, "pose_gain": 1.0,
                "motion_input": False, "motion_gain": 50.0}


def log(msg: str) -> None:
    print(time.strftime("%H:%M:%S"), msg, flush=True)


class Progress:
    def __init__(self, what: str, total: int):
        self.what, self.total, self.t0, self.last = what, total, time.time(), 0.0
        self.tty = sys.stderr.isatty()

    def show(self, done: int, info: str) -> None:
        now = time.time()
        if done < self.total and now - self.last < (0.5 if self.tty else 30):
            return
        self.last = now
        el = now - self.t0
        eta = el / max(done, 1) * (self.total - done)
        line = f"{self.what} {done}/{self.total} {info} {el:.0f}s ETA {eta:.0f}s"
        if self.tty:
            sys.stderr.write("\r" + line + "\x1b[K" + ("\n" if done >= self.total else ""))
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()


class Frames:
    """Decodes an episode's pictures on demand (and caches the decoded ones)."""

    def __init__(self, split: data.Split):
        self.split = split
        self.index = [(e, i) for e, ep in enumerate(split.episodes) for i in range(len(ep))]

    def images(self, pairs) -> torch.Tensor:
        arr = np.stack([self.split.episodes[e].image(i) for e, i in pairs])
        return torch.from_numpy(data.normalise(arr))


def save_grid(path: str, real: torch.Tensor, recon: torch.Tensor, n: int = 8) -> None:
    """Inputs on the top row, reconstructions below (the paper's figure)."""
    n = min(n, real.shape[0])
    rows = [torch.cat(list(real[:n]), dim=2), torch.cat(list(recon[:n]), dim=2)]
    grid = torch.cat(rows, dim=1)
    img = ((grid.clamp(-1, 1) + 1) * 127.5).round().byte().permute(1, 2, 0).numpy()
    Image.fromarray(img).save(path)


def save(path: str, state: dict) -> None:
    tmp = path + ".tmp"
    torch.save(state, tmp)
    os.replace(tmp, path)


def features_of(latents: torch.Tensor, task: int, targets: torch.Tensor, cfg: Config,
                task_vector: bool = True, poses: torch.Tensor | None = None) -> torch.Tensor:
    """One sequence's controller inputs: per tick, one step per joint, in the order of
    ``cfg.feature_blocks``: [latent | task one-hot | pose (cfg.pose_input: the tick's
    commanded joints, repeated for its steps) | previous joint value (teacher forced) |
    joint one-hot]."""
    t, j = targets.shape
    flat = targets.reshape(-1)
    prev = torch.cat([flat.new_zeros(1), flat[:-1]])
    lat = latents.repeat_interleave(j, dim=0)
    onehot_task = torch.zeros(t * j, cfg.num_tasks)
    if task_vector:
        onehot_task[:, task] = 1.0
    onehot_joint = torch.eye(j).repeat(t, 1)
    blocks = [lat, onehot_task]
    if cfg.pose_input:
        if poses is None:
            raise ValueError("cfg.pose_input needs the sequence's poses")
        blocks.append(poses.repeat_interleave(j, dim=0))
    return torch.cat(blocks + [prev.unsqueeze(1), onehot_joint], dim=1)


def batch_of(seqs, latents, cfg, task_vector=True, pose_noise=0.0, gen=None):
    """Padded batch (x, y, mask) of sequences (mask 0 on padding and on ticks whose target
    is a pushed command, ``Sequence.valid``); ``pose_noise`` (model units) is Gaussian
    noise added to the pose block (training only: the arm is never exactly where it was
    commanded, and a policy must not learn to copy its input)."""
    feats = []
    for s in seqs:
        poses = torch.from_numpy(s.poses)
        if pose_noise > 0:
            poses = poses + pose_noise * torch.randn(poses.shape, generator=gen)
        feats.append(features_of(latents[s.episode][torch.from_numpy(s.frames)], s.task,
                                 torch.from_numpy(s.targets), cfg, task_vector, poses))
    targ = [torch.from_numpy(s.targets).reshape(-1) for s in seqs]
    steps = max(f.shape[0] for f in feats)
    b = len(seqs)
    x = torch.zeros(b, steps, feats[0].shape[1])
    y = torch.zeros(b, steps)
    m = torch.zeros(b, steps)
    for k, (f, t, s) in enumerate(zip(feats, targ, seqs)):
        x[k, : f.shape[0]] = f
        y[k, : t.shape[0]] = t
        # A tick whose target was a pushed command (DART) is an input only.
        m[k, : t.shape[0]] = torch.from_numpy(s.valid.astype(np.float32)).repeat_interleave(s.targets.shape[1])
    return x, y, m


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


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m armpilot_train", description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, nargs="+",
                   help="dataset directory written by armpilot record (several: trained together)")
    p.add_argument("--out", required=True, help="run directory: checkpoints, grids, log, bundle/")
    p.add_argument("--preset", choices=sorted(PRESETS), default="sim-cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", choices=["cpu", "cuda"], default="cpu")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--rate", type=float, default=4.0, help="the model's control rate, Hz")
    p.add_argument("--offsets", type=int, default=8, help="offset copies per episode")
    p.add_argument("--val", type=float, default=0.2, help="fraction of episodes held out")
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    p.add_argument("--ctl-epochs", type=int, help="override the preset's controller epochs")
    p.add_argument("--vaegan-images", type=int, help="override the preset's VAE-GAN images")
    p.add_argument("--window", type=int, help="override the preset's controller window (ticks)")
    p.add_argument("--ctl-batch", type=int, help="override the preset's controller batch (windows)")
    p.add_argument("--windows-per-episode", type=int, default=1, metavar="K",
                   help="controller windows drawn from each training episode per epoch (short "
                        "windows and large batches: more gradient steps an epoch)")
    p.add_argument("--lr", type=float, help="override the preset's controller learning rate (with "
                   "--resume: the rate from here on)")
    p.add_argument("--optimizer", choices=["rmsprop", "adam"], default="rmsprop",
                   help="the controller's optimiser: the paper's RMSProp (decay 0.999), or Adam "
                        "(fewer steps to the same loss on a CPU budget)")
    p.add_argument("--single-task", type=int, metavar="K", help="train on task K (1-based) only, no task vector")
    p.add_argument("--pose-input", action="store_true",
                   help="give the controller the arm's commanded pose each tick (a \"pose\" feature "
                        "block; not in the paper)")
    p.add_argument("--pose-residual", action="store_true",
                   help="with --pose-input: the mixture means are offsets from the joint's pose (the "
                        "exported graph adds the pose back; the bundle contract is unchanged)")
    p.add_argument("--pose-noise-us", type=float, default=0.0,
                   help="Gaussian noise on the pose block while training (with --pose-input), in "
                        "model units x 2000: us for a joint whose pulse scale is 2000 (the "
                        "gripper's is 1400, so it gets 0.7x)")
    p.add_argument("--mu-scale-us", type=float, default=0.0,
                   help="with --pose-residual: train the mixture means' offsets in units of this "
                        "many us (e.g. 40; folded into the exported head, the bundle is unchanged). "
                        "0: in model units, as before")
    p.add_argument("--pose-gain", type=float, default=1.0,
                   help="with --pose-input: the LSTM sees the pose as (pose - 0.75) x G (e.g. 10: "
                        "the arm's travel at the latent's scale; in the graph). 1: as is")
    p.add_argument("--motion-input", action="store_true",
                   help="with --pose-input: the LSTM also sees the last tick's motion (pose change "
                        "x 50; the graph derives it from a state of its own, the bundle's features "
                        "are unchanged)")
    p.add_argument("--sigma-floor-us", type=float, default=0.2,
                   help="the MDN loss's smallest sigma, in model units x 2000 (0.2: 1e-4, as before; "
                        "e.g. 10: the ticks where a joint holds still cannot dominate the loss). "
                        "May change on --resume")
    p.add_argument("--latents-from", metavar="FILE",
                   help="with --init-from: reuse this latents.pt (the same --data and --seed, the same "
                        "encoder) instead of recomputing it")
    p.add_argument("--name", default="armpilot-trained")
    p.add_argument("--bias", type=float, default=1.0,
                   help="the bundle's default bias b (manifest [mdn] default_bias; the runtime's "
                        "sampling sharpness, 0..=10)")
    p.add_argument("--model-version", default="1.0.0")
    p.add_argument("--armpilot", help="armpilot binary for `armpilot check` (default: target/{release,debug})")
    p.add_argument("--stop-after", choices=STAGES, help="stop after this stage (tests)")
    p.add_argument("--init-from", metavar="STATE",
                   help="start from another run's state.pt (its VAE-GAN and controller weights): "
                        "skip the vaegan stage, recompute the latents of --data, then train the "
                        "controller --ctl-epochs more epochs (e.g. after recording more demonstrations)")
    a = p.parse_args(argv)

    torch.set_num_threads(a.threads)
    pr = dict(PRESETS[a.preset])
    if a.ctl_epochs is not None:
        pr["ctl_epochs"] = a.ctl_epochs
    for key in ("vaegan_images", "window", "ctl_batch", "lr"):
        if getattr(a, key) is not None:
            pr[key] = getattr(a, key)
    dev = torch.device(a.device)
    ckpt = os.path.join(a.out, "state.pt")
    if a.pose_residual and not a.pose_input:
        raise SystemExit("--pose-residual needs --pose-input")
    if a.mu_scale_us and not a.pose_residual:
        raise SystemExit("--mu-scale-us needs --pose-residual")
    if not (0.0 <= a.mu_scale_us <= 2000.0):
        raise SystemExit(f"--mu-scale-us {a.mu_scale_us}: expected 0..=2000")
    mu_scale = a.mu_scale_us / 2000.0 if a.mu_scale_us else 1.0
    if not (1 <= a.windows_per_episode <= 1000):
        raise SystemExit(f"--windows-per-episode {a.windows_per_episode}: expected 1..=1000")
    if not (0.01 <= a.sigma_floor_us <= 200.0):
        raise SystemExit(f"--sigma-floor-us {a.sigma_floor_us}: expected 0.01..=200")
    floor = a.sigma_floor_us / 2000.0
    if (a.motion_input or a.pose_gain != 1.0) and not a.pose_input:
        raise SystemExit("--motion-input and --pose-gain need --pose-input")
    if not (0.0 < a.pose_gain <= 100.0):
        raise SystemExit(f"--pose-gain {a.pose_gain}: expected more than 0, at most 100")
    cfg = Config(conv_channels=tuple(pr["conv"]), pose_input=a.pose_input, pose_residual=a.pose_residual,
                 pose_center=0.75 if a.pose_gain != 1.0 else 0.0, pose_gain=a.pose_gain,
                 motion_input=a.motion_input)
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
    st = {"stage": "vaegan", "images": 0, "epoch": 0, "history": [], "seconds": {}}
    if a.resume and os.path.exists(ckpt):
        s = torch.load(ckpt, map_location=dev, weights_only=False)
        saved = dict(CTL_DEFAULTS, **(s.get("config") or {}))
        if saved != asdict(cfg):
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
        torch.set_rng_state(s["torch_rng"])
        log(f"resumed {ckpt}: stage {st['stage']}, {st['images']} images, epoch {st['epoch']}")
    elif a.resume:
        raise SystemExit(f"--resume: no {ckpt}")
    elif a.init_from:
        s = torch.load(a.init_from, map_location=dev, weights_only=False)
        theirs = dict(CTL_DEFAULTS, **(s.get("config") or {}))
        mine = asdict(cfg)
        ctl_keys = tuple(CTL_DEFAULTS)
        if {k: v for k, v in theirs.items() if k not in ctl_keys} != \
                {k: v for k, v in mine.items() if k not in ctl_keys}:
            raise SystemExit(f"--init-from {a.init_from}: its model config {s.get('config')} is not "
                             f"this preset's {mine}")
        widen = cfg.pose_input and not theirs["pose_input"]
        if theirs["pose_input"] and not cfg.pose_input:
            raise SystemExit(f"--init-from {a.init_from}: its controller takes a pose block; "
                             "add --pose-input")
        fresh = any(mine[k] != theirs[k] for k in ctl_keys if k != "pose_input") or \
            s["run"].get("mu_scale", 1.0) != mu_scale
        model, opt_state = s["model"], s["opt_c"]
        if fresh:  # means of another kind: keep the seeded controller
            model = {k: v for k, v in model.items() if not k.startswith("controller.")}
            model.update({f"controller.{k}": v for k, v in net.controller.state_dict().items()})
            widen = False
        if widen:
            model, opt_state = widen_for_pose(model, opt_state, net, cfg)
        net.load_state_dict(model)
        disc.load_state_dict(s["disc"])
        for o, k in ((opt_e, "opt_e"), (opt_g, "opt_g"), (opt_d, "opt_d")):
            o.load_state_dict(s[k])
        if not fresh and s["run"].get("optimizer", "rmsprop") == a.optimizer:
            opt_c.load_state_dict(opt_state)
        st = {"stage": "latents", "images": s["run"]["images"], "epoch": 0, "history": [],
              "seconds": {}, "init_from": os.path.abspath(a.init_from)}
        what = "VAE-GAN (a new controller: its inputs or means differ)" if fresh else \
            ("VAE-GAN and controller (its input widened by a pose block whose weights start "
                "at zero: the same network until training uses the pose)") if widen else \
            "VAE-GAN and controller"
        if a.latents_from:
            shutil.copyfile(a.latents_from, os.path.join(a.out, "latents.pt"))
            st["stage"] = "controller"
            log(f"initialised the {what} from {a.init_from}; latents from {a.latents_from}")
        else:
            log(f"initialised the {what} from {a.init_from} (stage {s['run']['stage']}, controller "
                f"epoch {s['run']['epoch']}); recomputing the latents")

    st["optimizer"] = a.optimizer
    st["mu_scale"] = mu_scale
    st["sigma_floor"] = floor

    def checkpoint():
        save(ckpt, {"model": net.state_dict(), "disc": disc.state_dict(), "opt_e": opt_e.state_dict(),
                    "opt_g": opt_g.state_dict(), "opt_d": opt_d.state_dict(), "opt_c": opt_c.state_dict(),
                    "run": st, "torch_rng": torch.get_rng_state(), "config": asdict(cfg)})

    only = a.single_task - 1 if a.single_task else None
    split = data.load(a.data, a.rate, a.offsets, a.val, a.seed, only_task=only)
    frames = Frames(split)
    log(f"{len(split.episodes)} episodes: {len(split.train)} training (x{a.offsets} offset copies), "
        f"{len(split.val)} validation; {len(frames.index)} pictures; preset {a.preset}")
    rng = np.random.default_rng(a.seed + st["images"] + 1000 * st["epoch"])
    bce = torch.nn.BCEWithLogitsLoss()

    def stage_done(name):
        st["stage"] = STAGES[STAGES.index(name) + 1]
        checkpoint()
        if a.stop_after == name:
            log(f"stopping after {name} (--stop-after)")
            sys.exit(0)

    # ---------------------------------------------------------------- 1. VAE-GAN
    if st["stage"] == "vaegan":
        t0 = time.time() - st["seconds"].get("vaegan", 0.0)
        total, bs = pr["vaegan_images"], pr["vae_batch"]
        bar = Progress("vaegan images", total)
        last_ckpt = time.time()
        net.train()
        disc.train()
        while st["images"] < total:
            pick = rng.integers(0, len(frames.index), bs)
            x = frames.images([frames.index[i] for i in pick]).to(dev)
            mean, logvar = net.encoder(x)
            z = Encoder.sample(mean, logvar)
            recon = net.generator(z)
            prior = net.generator(torch.randn_like(z))
            # discriminator
            dr, _ = disc(x)
            dx, _ = disc(recon.detach())
            dp, _ = disc(prior.detach())
            ones, zeros = torch.ones_like(dr), torch.zeros_like(dr)
            loss_d = (bce(dr, ones) + bce(dx, zeros) + bce(dp, zeros)) / 3
            # Equilibrium (Larsen et al.'s code): a discriminator that already wins by far
            # is not trained further, or the generator gets no useful gradient.
            if loss_d.item() > pr["d_floor"]:
                opt_d.zero_grad()
                loss_d.backward()
                opt_d.step()
            # encoder and generator
            _, fr = disc(x)
            dx, fx = disc(recon)
            dp, _ = disc(prior)
            feat = torch.mean((fr.detach() - fx) ** 2)
            pix = torch.mean((x - recon) ** 2)
            gan = (bce(dx, ones) + bce(dp, ones)) / 2  # = minus the discriminator's loss on fakes
            loss_e = kl_loss(mean, logvar, cfg.image_size) + pr["feat"] * feat + pr["pixel"] * pix
            loss_g = pr["feat"] * feat + pr["pixel"] * pix + pr["gan"] * gan
            opt_e.zero_grad()
            opt_g.zero_grad()
            loss_e.backward(retain_graph=True, inputs=list(net.encoder.parameters()))
            loss_g.backward(inputs=list(net.generator.parameters()))
            opt_e.step()
            opt_g.step()
            before = st["images"]
            st["images"] += bs
            info = f"D {loss_d.item():.3f} feat {feat.item():.4f} pix {pix.item():.4f} G {gan.item():.3f}"
            st["history"].append({"stage": "vaegan", "images": st["images"], "loss_d": loss_d.item(),
                                  "feature_mse": feat.item(), "pixel_mse": pix.item(), "gan": gan.item()})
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
        st["seconds"]["vaegan"] = time.time() - t0
        st["epoch"] = 0
        stage_done("vaegan")

    # ---------------------------------------------------------------- 2. latents
    lat_path = os.path.join(a.out, "latents.pt")
    if st["stage"] == "latents":
        t0 = time.time()
        net.eval()
        lat = []
        bar = Progress("latents episodes", len(split.episodes))
        with torch.no_grad():
            for e, ep in enumerate(split.episodes):
                out = []
                for i in range(0, len(ep), 256):
                    x = frames.images([(e, k) for k in range(i, min(i + 256, len(ep)))]).to(dev)
                    out.append(net.encoder(x)[0].cpu())
                lat.append(torch.cat(out))
                bar.show(e + 1, "")
        save(lat_path, {"latents": lat})
        st["seconds"]["latents"] = time.time() - t0
        stage_done("latents")
    latents = torch.load(lat_path, weights_only=False)["latents"] if os.path.exists(lat_path) else None

    # ---------------------------------------------------------------- 3. controller
    seq = SeqController(net.controller, mu_scale)
    task_vector = a.single_task is None

    def evaluate(seqs):
        """Validation NLL, and the mean abs errors of the heaviest component's mu and of the
        mixture's mean in microseconds (pulse = 2000 y; teacher forced): figures a roboticist
        can read."""
        if not seqs:
            return float("nan"), float("nan"), float("nan")
        net.controller.eval()
        tot, err, err_mean, n = 0.0, 0.0, 0.0, 0
        with torch.no_grad():
            for i in range(0, len(seqs), pr["ctl_batch"]):
                x, y, m = batch_of([data.cut(q, pr["window"]) for q in seqs[i:i + pr["ctl_batch"]]],
                                   latents, cfg, task_vector)
                mu, sr, al = seq(x.to(dev))
                y, m = y.to(dev), m.to(dev)
                tot += mdn_nll(mu, sr, al, y, m, floor).item() * m.sum().item()
                best = mu.gather(-1, al.argmax(-1, keepdim=True)).squeeze(-1)
                err += ((best - y).abs() * m).sum().item()
                mean = (torch.softmax(al, -1) * mu).sum(-1)
                err_mean += ((mean - y).abs() * m).sum().item()
                n += m.sum().item()
        return tot / max(n, 1), 2000.0 * err / max(n, 1), 2000.0 * err_mean / max(n, 1)

    def copy_baseline(seqs):
        """The mode error's yardstick: predict each command as the tick's pose (stand
        still), mean abs error in microseconds over the same windows and ticks."""
        err, n = 0.0, 0
        for q in seqs:
            w = data.cut(q, pr["window"])
            err += float((np.abs(w.targets - w.poses) * w.valid[:, None]).sum())
            n += int(w.valid.sum()) * w.targets.shape[1]
        return 2000.0 * err / max(n, 1)

    if st["stage"] == "controller":
        log(f"validation: standing still (each command = the tick's pose) errs "
            f"{copy_baseline(split.val):.1f} us a joint")
        t0 = time.time() - st["seconds"].get("controller", 0.0)
        bs = pr["ctl_batch"]
        while st["epoch"] < pr["ctl_epochs"]:
            net.controller.train()
            seqs = split.epoch(rng, pr["window"], a.windows_per_episode)
            gen = torch.Generator().manual_seed(a.seed * 7919 + st["epoch"])
            order = rng.permutation(len(seqs))
            bar = Progress(f"controller epoch {st['epoch'] + 1}/{pr['ctl_epochs']}", len(order))
            run = 0.0
            for k, i in enumerate(range(0, len(order), bs)):
                x, y, m = batch_of([seqs[j] for j in order[i:i + bs]], latents, cfg, task_vector,
                                   a.pose_noise_us / 2000.0, gen)
                mu, sr, al = seq(x.to(dev))
                loss = mdn_nll(mu, sr, al, y.to(dev), m.to(dev), floor)
                opt_c.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(net.controller.parameters(), 1.0)
                opt_c.step()
                run = loss.item() if k == 0 else 0.95 * run + 0.05 * loss.item()
                bar.show(min(i + bs, len(order)), f"nll {run:.3f}")
            st["epoch"] += 1
            val, val_us, val_mean_us = evaluate(split.val)
            st["history"].append({"stage": "controller", "epoch": st["epoch"], "train_nll": run,
                                  "val_nll": val, "val_mode_error_us": val_us,
                                  "val_mean_error_us": val_mean_us})
            log(f"controller epoch {st['epoch']}: train nll {run:.3f}, validation nll {val:.3f}, "
                f"mode error {val_us:.0f} us, mixture mean's error {val_mean_us:.0f} us")
            st["seconds"]["controller"] = time.time() - t0
            checkpoint()
        stage_done("controller")

    # ---------------------------------------------------------------- 4. joint
    if st["stage"] == "joint":
        if pr["joint_epochs"] > 0:
            log("joint fine-tuning is not implemented yet; skipped")
        stage_done("joint")

    # ---------------------------------------------------------------- 5. export
    final = os.path.join(a.out, "final.pt")
    fold_mu_scale(net.controller, mu_scale)  # the plain controller computes the same
    save(final, {"model": net.state_dict(), "config": asdict(cfg)})
    bundle = os.path.join(a.out, "bundle")
    if os.path.exists(bundle):
        shutil.rmtree(bundle)
    ds_meta = json.load(open(os.path.join(a.data[0], "dataset.json")))
    names = " + ".join(os.path.basename(os.path.normpath(d)) for d in a.data)
    desc = (f"{a.preset} preset, seed {a.seed}, trained on {len(split.episodes)} episodes of "
            f"{names} ({ds_meta['fps']} Hz, {', '.join(ds_meta['tasks'])})"
            + (f", task {a.single_task} only" if a.single_task else ""))
    export_bundle(bundle, seed=a.seed, checkpoint=final, name=a.name, version=a.model_version,
                  description=desc, bias=a.bias)
    with open(os.path.join(a.out, "history.json"), "w") as f:
        json.dump(st, f, indent=1)
    log(f"stage seconds: {json.dumps({k: round(v) for k, v in st['seconds'].items()})}")
    binary = a.armpilot or next((b for b in ("target/release/armpilot", "target/debug/armpilot")
                                  if os.path.exists(b)), None)
    if binary:
        r = subprocess.run([binary, "check", bundle], capture_output=True, text=True)
        sys.stdout.write(r.stdout)
        if r.returncode != 0:
            raise SystemExit(f"armpilot check {bundle} failed:\n{r.stderr}")
    else:
        log("armpilot binary not found: run `cargo run -- check " + bundle + "`")
    log(f"bundle: {bundle}")
