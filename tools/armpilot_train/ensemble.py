"""Two or more bundles that share an encoder, exported as one ensemble bundle.

    python -m armpilot_train.ensemble OUT BUNDLE BUNDLE [...] [--bias B] [--name N]
           [--model-version V] [--description TEXT] [--armpilot BIN] [--no-motion]
           [--pose-gain G] [--conv 16,32,64,128]

Each bundle's encoder and controller are read back by ``from_bundle`` (checked against
onnxruntime to 1e-4, so a wrong ``--pose-gain``, ``--no-motion`` or ``--conv`` is an
error); the encoders must be the same weights (fine-tunes of one network that kept it,
as every takeover round did). The controllers run side by side, each with its own LSTM
state, and the sampler picks each joint from the members' mixtures together
(``tools/armpilot_export/ensemble.py``; the manifest's ``[mdn] members``). The bundle is
written by tools/armpilot_export (golden vectors included) and ``armpilot check`` is run
on it. The network flags default to the shipped ``models/default``'s.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys

import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_export.ensemble import EnsembleController  # noqa: E402
from armpilot_export.export import export_bundle  # noqa: E402
from armpilot_export.model import ArmPilotNet, Config  # noqa: E402

from . import from_bundle  # noqa: E402
from .export_run import armpilot_check  # noqa: E402


def build(paths: list[str], cfg: Config) -> ArmPilotNet:
    """The ensemble network of the bundles at ``paths`` (each a member, in this order)."""
    nets = []
    for path in paths:
        if not os.path.isfile(os.path.join(path, "manifest.toml")):
            raise SystemExit(f"{path}: not a bundle directory (no manifest.toml)")
        net = ArmPilotNet(cfg)
        from_bundle.load(net, path, 1.0)  # the head as exported (the means' scale folded in)
        nets.append(net.eval())
    ref = nets[0].encoder.state_dict()
    for path, net in zip(paths[1:], nets[1:]):
        for k, v in net.encoder.state_dict().items():
            if k.startswith("logvar.") or not v.is_floating_point():
                continue  # not in a bundle (``from_bundle`` leaves it as built)
            if not torch.equal(v, ref[k]):
                d = float((v - ref[k]).abs().max())
                raise SystemExit(f"{path}: its encoder differs from {paths[0]}'s ({k}: by up to "
                                 f"{d:.3g}); an ensemble's members must share one encoder")
    out = nets[0]
    out.controller = EnsembleController([n.controller for n in nets])
    out.cfg = out.controller.cfg
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m armpilot_train.ensemble", description=__doc__.split("\n")[0])
    p.add_argument("out", help="bundle directory to write (replaced)")
    p.add_argument("bundles", nargs="+", help="the members' bundle directories, two or more")
    p.add_argument("--bias", type=float, default=3.0, help="the bundle's default_bias b, 0..=10")
    p.add_argument("--name", default="armpilot-sim")
    p.add_argument("--model-version", default="0.9.0")
    p.add_argument("--description")
    p.add_argument("--armpilot", help="armpilot binary for `armpilot check`")
    p.add_argument("--conv", default="16,32,64,128", help="the encoder's channels (sim-cpu's)")
    p.add_argument("--pose-gain", type=float, default=10.0, help="the trainer's --pose-gain")
    p.add_argument("--no-motion", action="store_true", help="bundles trained without --motion-input")
    a = p.parse_args(argv)
    if len(a.bundles) < 2:
        raise SystemExit("expected two or more bundles")
    if not 0.0 <= a.bias <= 10.0:
        raise SystemExit(f"--bias {a.bias}: expected 0..=10")
    try:
        conv = tuple(int(c) for c in a.conv.split(","))
    except ValueError:
        raise SystemExit(f"--conv {a.conv!r}: expected channels like 16,32,64,128") from None
    cfg = Config(conv_channels=conv, pose_input=True, pose_residual=True, pose_center=0.75,
                 pose_gain=a.pose_gain, motion_input=not a.no_motion, dropout=0.1)
    net = build(a.bundles, cfg)
    desc = a.description or "ensemble of " + ", ".join(a.bundles)
    # written and checked beside OUT, then moved into place: never a half-written bundle
    part = a.out.rstrip("/") + ".partial"
    shutil.rmtree(part, ignore_errors=True)
    export_bundle(part, seed=0, name=a.name, version=a.model_version, description=desc,
                  verbose=False, bias=a.bias, net=net)
    armpilot_check(part, a.armpilot)
    if os.path.exists(a.out):
        shutil.rmtree(a.out)
    os.rename(part, a.out)
    print(f"{a.out}: {desc}, bias {a.bias}")


if __name__ == "__main__":
    main()
