"""``--init-from STATE``: a run started from another run's weights.

Its VAE-GAN (encoder, generator, discriminator and their optimisers) always; its
controller too when it has the same inputs and means (with ``--pose-input`` on a run
without it, the controller's input is widened by a pose block whose weights start at zero:
the same network until training uses the pose); a seeded controller otherwise. The run
then starts at the latents stage (at the controller stage with ``--latents-from``). A
checkpoint of another crop or another preset is refused, naming both.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import asdict

import torch

from .args import CTL_DEFAULTS, ENC_DEFAULTS, WHOLE
from .batches import widen_for_pose
from .util import log


def start(a, net, disc, opts: dict, mu_scale: float, dev) -> dict:
    """Fill ``net``, ``disc`` and ``opts`` (``opt_e``, ``opt_g``, ``opt_d``, ``opt_c``) from
    ``a.init_from``; returns the run's new state."""
    cfg = net.cfg
    s = torch.load(a.init_from, map_location=dev, weights_only=False)
    theirs = {**CTL_DEFAULTS, **ENC_DEFAULTS, "crop": WHOLE, **(s.get("config") or {})}
    theirs["crop"] = tuple(theirs["crop"])
    mine = asdict(cfg)
    if theirs["crop"] != cfg.crop:
        raise SystemExit(f"--init-from {a.init_from}: its VAE-GAN learnt pictures cropped to "
                         f"{list(theirs['crop'])}, --data's are cropped to {list(cfg.crop)}: train "
                         "a new encoder on them (no --init-from), or record with the same --crop")
    ctl_keys = tuple(CTL_DEFAULTS)
    if {k: v for k, v in theirs.items() if k not in ctl_keys + ("dropout",)} != \
            {k: v for k, v in mine.items() if k not in ctl_keys + ("dropout",)}:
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
    for k in ("opt_e", "opt_g", "opt_d"):
        opts[k].load_state_dict(s[k])
    if not fresh and s["run"].get("optimizer", "rmsprop") == a.optimizer:
        opts["opt_c"].load_state_dict(opt_state)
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
    return st
