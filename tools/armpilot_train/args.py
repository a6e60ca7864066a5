"""The trainer's command line: presets, arguments, and their checks (done before anything
is written; of the data only the first dataset's ``dataset.json`` is read, for its crop)."""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_export.model import Config  # noqa: E402

from . import data  # noqa: E402

WHOLE = data.WHOLE  # the crop of a dataset (or a checkpoint) that says none
STAGES = ["vaegan", "latents", "controller", "joint", "export"]

PRESETS = {
    # Sized for a 2-core CPU: the paper's architecture with the convolutions' widths / 8.
    "sim-cpu": dict(conv=(16, 32, 64, 128), disc=(8, 32, 64, 64), vaegan_images=24_000, vae_batch=32,
                    pixel=1.0, feat=0.1, gan=0.01, d_floor=0.2, vae_lr=5e-4,
                    epoch_images=5_000, ctl_epochs=80, ctl_batch=32, lr=0.003, joint_epochs=0, joint_batch=16,
                    window=50),
    # The paper's sizes, for a GPU.
    "paper": dict(conv=(128, 256, 512, 1024), disc=(32, 128, 256, 256), vaegan_images=2_000_000,
                  pixel=0.0, feat=1.0, gan=1.0, d_floor=0.0, vae_lr=1e-4,
                  vae_batch=100, epoch_images=50_000, ctl_epochs=300, ctl_batch=128, lr=0.005,
                  joint_epochs=50, joint_batch=32, window=50),
    # Seconds, for tests.
    "tiny": dict(conv=(4, 8, 8, 16), disc=(4, 8, 8, 8), vaegan_images=64, vae_batch=8, epoch_images=32,
                 pixel=1.0, feat=0.1, gan=0.01, d_floor=0.2, vae_lr=5e-4,
                 ctl_epochs=2, ctl_batch=4, lr=0.005, joint_epochs=0, joint_batch=2, window=20),
}


# The controller's config fields, with what a checkpoint written before them means.
CTL_DEFAULTS = {"pose_input": False, "pose_residual": False, "pose_center": 0.0, "pose_gain": 1.0,
                "motion_input": False, "motion_gain": 50.0, "autoregressive": True}
# The encoder's options a checkpoint from before them lacks (its encoder had none).
ENC_DEFAULTS = {"coord_conv": False, "keypoints": 0, "latched": ()}


def data_crop(path: str) -> tuple:
    """The crop of the camera frame a dataset's pictures were taken from (``data.crop_of``).
    Datasets trained together share it (``data.load`` refuses any whose ``image`` differs)."""
    return data.crop_of(data.open_set(path, "--data"), path, "--data")


def parse(argv=None) -> argparse.Namespace:
    """The arguments, checked; adds ``pr`` (the preset with its overrides), ``cfg`` (the
    model config), ``mu_scale`` and ``floor`` (model units)."""
    p = argparse.ArgumentParser(prog="python -m armpilot_train",
                                description="Train the paper's network on an armpilot dataset and export the bundle.")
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
    p.add_argument("--no-autoregressive", action="store_true",
                   help="the paper's ablation: every joint predicted from one LSTM step per tick (no "
                        "prev_joint block); the bundle keeps the per-joint call, its manifest says "
                        "autoregressive = false")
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
    p.add_argument("--latent-noise", type=float, default=0.0, metavar="F",
                   help="Gaussian noise on the latent block while training: F x each latent "
                        "dimension's spread (std over the training pictures), a fresh draw each "
                        "tick (a policy from a few hundred demonstrations must not key on a "
                        "picture's exact code). 0: none")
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
    p.add_argument("--dropout", type=float, default=0.5,
                   help="dropout on the MDN head's input while training (the paper's 0.5); may change "
                        "on --resume (it is not part of the exported network)")
    p.add_argument("--future-ticks", default="", metavar="K1,K2",
                   help="a training-only loss on where the arm will be K ticks "
                        "ahead (e.g. 4,8: one and two seconds at 4 Hz), read from the LSTM's state "
                        "(the objects decide it, not the last motion); not exported. Empty: none")
    p.add_argument("--future-weight", type=float, default=0.5,
                   help="with --future-ticks: its weight beside the MDN loss (its error is in "
                        "units of 40 us)")
    p.add_argument("--where-weight", type=float, default=0.0, metavar="W",
                   help="the VAE-GAN stage: a training-only head reads the demonstrator's pose "
                        "--where-seconds later from each training picture's latent, W x its L1 "
                        "(units of 40 us) added to the encoder's loss (where.py). 0: off")
    p.add_argument("--coord-conv", action="store_true",
                   help="the encoder's first convolution also sees each pixel's x and y (CoordConv; "
                        "constants in the graph: the bundle still takes the picture alone)")
    p.add_argument("--keypoints", type=int, default=0, metavar="K",
                   help="the latent's last 2K values are K spatial-softmax keypoints (the expected "
                        "x, y of K maps of the encoder's second stage). 0: none; at most 64")
    p.add_argument("--where-seconds", default="2,4,8", metavar="S1,S2",
                   help="with --where-weight: the horizons, seconds")
    p.add_argument("--where-objects", type=float, default=0.0, metavar="S",
                   help="with --where-weight: the head reads instead where the objects and tape marks "
                        "stood (the dataset's episode.json objects), from the pictures of each training "
                        "episode's first S seconds, L1 in units of 10 mm (where.py). 0: the pose")
    p.add_argument("--scenes", nargs="+", default=[], metavar="DATASET",
                   help="more pictures for the VAE-GAN stage alone: every episode of these datasets, "
                        "whatever its outcome (armpilot record --sim --scene-seconds), trains the VAE-GAN "
                        "and, with --where-objects, its where head on all its pictures; never the "
                        "latents or the controller (data.with_scenes)")
    p.add_argument("--places-from", nargs="+", default=[], metavar="SCENES",
                   help="with --init-bundle: fit, on these scene datasets (record --sim --scene-seconds), "
                        "a ridge from the bundle's latent to each task's object places and write the "
                        "readings into the latent dimensions its controller uses least (places.py)")
    p.add_argument("--places-tasks", type=int, nargs="+", default=[], metavar="K",
                   help="with --places-from: only these tasks' places (1..=5; default every task the "
                        "scenes have)")
    p.add_argument("--places-gain", type=float, default=1.0, metavar="G",
                   help="with --places-from: the readings written G times the latent's median spread "
                        "(Adam moves each weight by about its rate a step, so the controller's reading "
                        "of them grows G times as fast; 0.1..=100, default 1)")
    p.add_argument("--keyframe-weight", type=float, default=0.0, metavar="G",
                   help="weigh each tick's MDN loss by 1 + G x (how far its motion departs from the "
                        "last tick's) / mean: the starts, stops and turns a policy copying its last "
                        "motion gets wrong (training only; may change on --resume). 0: all alike")
    p.add_argument("--latents-from", metavar="FILE",
                   help="with --init-from: reuse this latents.pt (the same --data and --seed, the same "
                        "encoder) instead of recomputing it; with --init-bundle: a latents.pt of a run "
                        "from the same bundle (with --places-from, the same places; any --places-gain), "
                        "whose episodes are not encoded again (one is, to check)")
    p.add_argument("--name", default="armpilot-trained")
    p.add_argument("--bias", type=float, default=1.0,
                   help="the bundle's default bias b (manifest [mdn] default_bias; the runtime's "
                        "sampling sharpness, 0..=10)")
    p.add_argument("--model-version", default="1.0.0")
    p.add_argument("--armpilot", help="armpilot binary for `armpilot check` (default: target/{release,debug})")
    p.add_argument("--joint-epochs", type=int, metavar="N",
                   help="epochs of the joint stage, the encoder trained through the controller with "
                        "the VAE-GAN losses beside (the paper's last stage; the preset's: sim-cpu 0, "
                        "paper 50; with --no-vaegan the preset's controller epochs; with "
                        "--init-bundle the controller's loss alone, the bundle having no generator "
                        "or discriminator, its encoder's BatchNorms kept as they are)")
    p.add_argument("--joint-batch", type=int, metavar="W",
                   help="windows a joint step (each of their pictures through the encoder; the "
                        "preset's: sim-cpu 16, paper 32)")
    p.add_argument("--joint-lr", type=float, metavar="LR",
                   help="the controller's learning rate in the joint stage (default: the "
                        "controller stage's; fine-tuning a trained run wants ~1e-4)")
    p.add_argument("--joint-encoder-lr", type=float, metavar="LR",
                   help="the encoder's, generator's and discriminator's learning rate in the joint "
                        "stage (default: the VAE-GAN stage's; fine-tuning a trained run wants ~2e-5)")
    p.add_argument("--no-vaegan", action="store_true",
                   help="the paper's ablation: no VAE-GAN stage, no reconstruction loss; a seeded "
                        "encoder learns only through the controller (the joint stage alone)")
    p.add_argument("--distill-weight", type=float, default=0.0, metavar="W",
                   help="fine-tuning without forgetting (distill.py): the controller as its stage "
                        "began is kept as a frozen teacher, and the loss adds W x the student's NLL "
                        "of draws from the teacher's mixture at every step (0: off)")
    p.add_argument("--distill-skip", nargs="+", default=[], metavar="DATASET",
                   help="with --distill-weight: datasets of --data the teacher does not hold, so "
                        "their demonstrator's steps teach at full strength (a new lesson the "
                        "shipped policy would vote down, e.g. a --miss-grasp round)")
    p.add_argument("--stop-after", choices=STAGES, help="stop after this stage (tests)")
    p.add_argument("--init-from", metavar="STATE",
                   help="start from another run's state.pt (its VAE-GAN and controller weights): "
                        "skip the vaegan stage, recompute the latents of --data, then train the "
                        "controller --ctl-epochs more epochs (e.g. after recording more demonstrations)")
    p.add_argument("--init-bundle", metavar="DIR",
                   help="start from an exported bundle (e.g. ../models/default): its encoder and "
                        "controller read back from the ONNX files (checked against onnxruntime), "
                        "the latents of --data computed with its encoder, then --ctl-epochs of the "
                        "controller; the model arguments must be the bundle's (from_bundle.py)")
    p.add_argument("--fresh-controller", action="store_true",
                   help="with --init-bundle: keep only the bundle's encoder; the controller is seeded "
                        "from --seed and trained from scratch for --ctl-epochs (with --places-from, "
                        "the places held from its first epoch), and may be another network than the "
                        "bundle's (--no-autoregressive, --single-task K: the paper's ablations on one "
                        "encoder); not with --distill-weight, whose teacher would be the seeded "
                        "controller, or --encoder-from")
    p.add_argument("--encoder-from", metavar="STATE",
                   help="with --init-bundle: the encoder (and generator) of this run's state.pt "
                        "instead of the bundle's, the bundle's controller mapped onto its latent "
                        "by a ridge fit on pictures of --data (transplant.py)")
    p.add_argument("--twin-data", nargs="+", metavar="DATASET",
                   help="with --encoder-from, when --data's pictures are cropped otherwise than the "
                        "bundle's: the same episodes recorded with the bundle's crop (the same "
                        "record commands and seeds, another --crop), whose pictures the bundle's "
                        "encoder reads in the ridge fit, frame for frame beside --data's")
    p.add_argument("--twin-latents-from", metavar="LATENTS",
                   help="with --twin-data and --distill-weight: the bundle's latents of the twin's "
                        "pictures from this latents.pt (a run of the bundle on the twin datasets) "
                        "instead of encoding them again")
    a = p.parse_args(argv)

    pr = dict(PRESETS[a.preset])
    if a.ctl_epochs is not None:
        pr["ctl_epochs"] = a.ctl_epochs
    for key in ("vaegan_images", "window", "ctl_batch", "lr"):
        if getattr(a, key) is not None:
            pr[key] = getattr(a, key)
    if a.joint_batch is not None:
        pr["joint_batch"] = a.joint_batch
    if a.joint_epochs is not None:
        pr["joint_epochs"] = a.joint_epochs
    elif a.no_vaegan:
        pr["joint_epochs"] = pr["ctl_epochs"]
    if not (0 <= pr["joint_epochs"] <= 100_000):
        raise SystemExit(f"--joint-epochs {pr['joint_epochs']}: expected 0..=100000")
    for flag, v in (("--joint-lr", a.joint_lr), ("--joint-encoder-lr", a.joint_encoder_lr)):
        if v is not None and not (0.0 < v <= 1.0):
            raise SystemExit(f"{flag} {v}: expected more than 0, at most 1")
    pr["joint_lr"] = a.joint_lr if a.joint_lr is not None else pr["lr"]
    pr["joint_encoder_lr"] = a.joint_encoder_lr if a.joint_encoder_lr is not None else pr["vae_lr"]
    if not (1 <= pr["joint_batch"] <= 4096):
        raise SystemExit(f"--joint-batch {pr['joint_batch']}: expected 1..=4096")
    if a.no_vaegan and (a.init_from or a.latents_from):
        raise SystemExit("--no-vaegan trains a seeded encoder through the controller: it cannot start "
                         "from --init-from/--latents-from (their encoder is a VAE-GAN's)")
    if a.no_vaegan and pr["joint_epochs"] == 0:
        raise SystemExit("--no-vaegan with --joint-epochs 0 would train nothing: expected 1 or more")
    if a.init_bundle and (a.init_from or a.resume or a.no_vaegan):
        raise SystemExit("--init-bundle starts a run from a bundle: not with --init-from, --resume "
                         "or --no-vaegan (resume the run it started with --resume alone)")
    if a.scenes and (a.no_vaegan or a.init_bundle):
        raise SystemExit("--scenes trains the VAE-GAN stage, which a --no-vaegan or --init-bundle run "
                         "does not have: leave --scenes out, or train the encoder first")
    for d in a.scenes:
        if os.path.realpath(d) in {os.path.realpath(x) for x in a.data}:
            raise SystemExit(f"--scenes {d}: also one of --data: a dataset is demonstrations or scenes, "
                             "not both")
    for k in a.places_tasks:
        if not 1 <= k <= 5:
            raise SystemExit(f"--places-tasks {k}: expected task numbers 1..=5")
    if a.places_from and (not a.init_bundle or a.encoder_from):
        raise SystemExit("--places-from writes the places into a bundle's own latent: it needs --init-bundle "
                         "DIR, and not --encoder-from")
    if not (0.1 <= a.places_gain <= 100.0):
        raise SystemExit(f"--places-gain {a.places_gain}: expected 0.1..=100")
    if a.places_tasks and not a.places_from:
        raise SystemExit("--places-tasks picks the places of --places-from: it needs --places-from SCENES")
    if a.places_gain != 1.0 and not a.places_from:
        raise SystemExit("--places-gain scales the readings of --places-from: it needs --places-from SCENES")
    if a.twin_latents_from and not (a.twin_data and a.distill_weight > 0):
        raise SystemExit("--twin-latents-from is the teacher's view of --twin-data: it needs --twin-data "
                         "and --distill-weight")
    if a.twin_data and not a.encoder_from:
        raise SystemExit("--twin-data pairs the pictures of a transplant: it needs --encoder-from STATE")
    if a.twin_data and len(a.twin_data) != len(a.data):
        raise SystemExit(f"--twin-data: {len(a.twin_data)} datasets for --data's {len(a.data)}: "
                         "expected one twin for each, in the same order")
    if a.encoder_from and not a.init_bundle:
        raise SystemExit("--encoder-from moves a bundle's controller onto another encoder: it needs "
                         "--init-bundle DIR")
    if not (0.0 <= a.distill_weight <= 100.0):
        raise SystemExit(f"--distill-weight {a.distill_weight}: expected 0..=100")
    if a.fresh_controller and not a.init_bundle:
        raise SystemExit("--fresh-controller keeps a bundle's encoder and seeds its controller: it needs "
                         "--init-bundle DIR (without it every run's controller is seeded)")
    if a.fresh_controller and (a.distill_weight > 0 or a.encoder_from):
        raise SystemExit("--fresh-controller: not with --distill-weight (the teacher would be the seeded "
                         "controller) or --encoder-from (which moves the bundle's controller)")
    if a.distill_skip and a.distill_weight <= 0:
        raise SystemExit("--distill-skip names datasets the teacher leaves out: it needs --distill-weight W "
                         "(W > 0)")
    for d in a.distill_skip:
        if os.path.realpath(d) not in {os.path.realpath(x) for x in a.data}:
            raise SystemExit(f"--distill-skip {d}: not one of --data ({', '.join(a.data)})")
    if a.pose_residual and not a.pose_input:
        raise SystemExit("--pose-residual needs --pose-input")
    if a.mu_scale_us and not a.pose_residual:
        raise SystemExit("--mu-scale-us needs --pose-residual")
    if not (0.0 <= a.mu_scale_us <= 2000.0):
        raise SystemExit(f"--mu-scale-us {a.mu_scale_us}: expected 0..=2000")
    mu_scale = a.mu_scale_us / 2000.0 if a.mu_scale_us else 1.0
    if not (1 <= a.windows_per_episode <= 1000):
        raise SystemExit(f"--windows-per-episode {a.windows_per_episode}: expected 1..=1000")
    if not (0.0 <= a.dropout < 1.0):
        raise SystemExit(f"--dropout {a.dropout}: expected 0 <= p < 1")
    if not (0.01 <= a.sigma_floor_us <= 200.0):
        raise SystemExit(f"--sigma-floor-us {a.sigma_floor_us}: expected 0.01..=200")
    floor = a.sigma_floor_us / 2000.0
    try:
        a.horizons = tuple(int(k) for k in a.future_ticks.split(",") if k.strip())
    except ValueError:
        raise SystemExit(f"--future-ticks {a.future_ticks!r}: expected ticks like 4,8") from None
    if any(not (1 <= k <= 1000) for k in a.horizons) or len(set(a.horizons)) != len(a.horizons):
        raise SystemExit(f"--future-ticks {a.future_ticks!r}: expected distinct ticks 1..=1000")
    if not (0.0 < a.future_weight <= 100.0):
        raise SystemExit(f"--future-weight {a.future_weight}: expected more than 0, at most 100")
    try:
        a.where_seconds = tuple(float(x) for x in a.where_seconds.split(",") if x.strip())
    except ValueError:
        raise SystemExit(f"--where-seconds {a.where_seconds!r}: expected seconds like 2,4,8") from None
    if not a.where_seconds or any(not (0.0 < x <= 60.0) for x in a.where_seconds):
        raise SystemExit(f"--where-seconds {','.join(map(str, a.where_seconds)) or '(none)'}: "
                         "expected one or more horizons of more than 0, at most 60 s")
    if not (0.0 <= a.where_weight <= 100.0):
        raise SystemExit(f"--where-weight {a.where_weight}: expected 0..=100")
    if not (0.0 <= a.where_objects <= 60.0):
        raise SystemExit(f"--where-objects {a.where_objects}: expected seconds 0..=60")
    if a.where_objects > 0 and a.where_weight <= 0:
        raise SystemExit("--where-objects needs --where-weight W (the head's weight) above 0")
    if not (0 <= a.keypoints <= 64):
        raise SystemExit(f"--keypoints {a.keypoints}: expected 0..=64")
    if (a.coord_conv or a.keypoints) and (a.init_bundle or a.init_from) and not a.encoder_from:
        raise SystemExit("--coord-conv and --keypoints shape a new encoder (the VAE-GAN stage): a run "
                         "from --init-bundle or --init-from keeps the encoder it starts from; to move a "
                         "controller onto such an encoder, --encoder-from its state.pt (which carries them)")
    if (a.motion_input or a.pose_gain != 1.0) and not a.pose_input:
        raise SystemExit("--motion-input and --pose-gain need --pose-input")
    if not (0.0 < a.pose_gain <= 100.0):
        raise SystemExit(f"--pose-gain {a.pose_gain}: expected more than 0, at most 100")
    cfg = Config(conv_channels=tuple(pr["conv"]), pose_input=a.pose_input, pose_residual=a.pose_residual,
                 pose_center=0.75 if a.pose_gain != 1.0 else 0.0, pose_gain=a.pose_gain,
                 motion_input=a.motion_input, dropout=a.dropout,
                 autoregressive=not a.no_autoregressive, crop=data_crop(a.data[0]),
                 coord_conv=a.coord_conv and not a.encoder_from,
                 keypoints=0 if a.encoder_from else a.keypoints)
    a.pr, a.cfg, a.mu_scale, a.floor = pr, cfg, mu_scale, floor
    return a
