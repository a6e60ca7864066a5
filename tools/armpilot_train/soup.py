"""A weighted average of bundles' weights, exported as a bundle (a "model soup"; weights
summing to 1 interpolate, weights outside 0..1 extrapolate along the line between two).

    python -m armpilot_train.soup OUT A:WA B:WB [...] [--bias B] [--name N]
           [--model-version V] [--description TEXT] [--armpilot BIN] [--no-motion]
           [--pose-gain G] [--conv 16,32,64,128]

Meant for bundles that share an ancestry (one fine-tuned from the other, or two fine-tunes
of one bundle): their weights lie in one basin, where averaging is known to help (Wortsman
et al., "Model soups", 2022; WiSE-FT). Each bundle is read back into the PyTorch networks
by ``from_bundle`` (checked against onnxruntime to 1e-4, so a wrong ``--pose-gain``,
``--no-motion`` or ``--conv`` is an error, never a silently different network); the
averaged encoder and controller are written by tools/armpilot_export (golden vectors
included) and ``armpilot check`` is run on the result. The network flags default to the
shipped ``models/default``'s (the sim-cpu preset with the pose and last-motion inputs).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from dataclasses import asdict

import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_export.export import export_bundle  # noqa: E402
from armpilot_export.model import ArmPilotNet, Config  # noqa: E402

from . import from_bundle  # noqa: E402
from .export_run import armpilot_check  # noqa: E402


def parse_part(s: str) -> tuple[str, float]:
    path, sep, w = s.rpartition(":")
    if not sep or not path:
        raise SystemExit(f"{s!r}: expected BUNDLE:WEIGHT (like models/default:0.5)")
    try:
        weight = float(w)
    except ValueError:
        raise SystemExit(f"{s!r}: the weight {w!r} is not a number") from None
    if not (-10.0 <= weight <= 10.0):
        raise SystemExit(f"{s!r}: expected a weight in -10..=10")
    if not os.path.isfile(os.path.join(path, "manifest.toml")):
        raise SystemExit(f"{path}: not a bundle directory (no manifest.toml)")
    return path, weight


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m armpilot_train.soup", description=__doc__.split("\n")[0])
    p.add_argument("out", help="bundle directory to write (replaced)")
    p.add_argument("parts", nargs="+", help="BUNDLE:WEIGHT, two or more; the weights must sum to 1")
    p.add_argument("--bias", type=float, default=3.0, help="the bundle's default_bias b, 0..=10")
    p.add_argument("--name", default="armpilot-sim")
    p.add_argument("--model-version", default="0.9.0")
    p.add_argument("--description")
    p.add_argument("--armpilot", help="armpilot binary for `armpilot check`")
    p.add_argument("--conv", default="16,32,64,128", help="the encoder's channels (sim-cpu's)")
    p.add_argument("--pose-gain", type=float, default=10.0, help="the trainer's --pose-gain")
    p.add_argument("--no-motion", action="store_true", help="bundles trained without --motion-input")
    a = p.parse_args(argv)
    parts = [parse_part(s) for s in a.parts]
    if len(parts) < 2:
        raise SystemExit("expected two or more BUNDLE:WEIGHT")
    total = sum(w for _, w in parts)
    if abs(total - 1.0) > 1e-6:
        raise SystemExit(f"the weights sum to {total}, expected 1")
    if not 0.0 <= a.bias <= 10.0:
        raise SystemExit(f"--bias {a.bias}: expected 0..=10")
    try:
        conv = tuple(int(c) for c in a.conv.split(","))
    except ValueError:
        raise SystemExit(f"--conv {a.conv!r}: expected channels like 16,32,64,128") from None
    cfg = Config(conv_channels=conv, pose_input=True, pose_residual=True, pose_center=0.75,
                 pose_gain=a.pose_gain, motion_input=not a.no_motion, dropout=0.1)
    avg = None
    for path, w in parts:
        net = ArmPilotNet(cfg)
        from_bundle.load(net, path, 1.0)  # the head as exported (means' scale folded in)
        sd = {k: v for k, v in net.state_dict().items() if k.split(".")[0] in ("encoder", "controller")}
        if avg is None:
            avg = {k: torch.zeros_like(v, dtype=torch.float64) for k, v in sd.items() if v.is_floating_point()}
            ints = {k: v for k, v in sd.items() if not v.is_floating_point()}
        for k in avg:
            avg[k] += w * sd[k].double()
    model = {k: v.float() for k, v in avg.items()} | ints
    desc = a.description or "weights " + ", ".join(f"{w:g} x {path}" for path, w in parts)
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = os.path.join(tmp, "soup.pt")
        torch.save({"model": model, "config": asdict(cfg)}, ckpt)
        if os.path.exists(a.out):
            shutil.rmtree(a.out)
        export_bundle(a.out, seed=0, checkpoint=ckpt, name=a.name, version=a.model_version,
                      description=desc, verbose=False, bias=a.bias)
    print(f"{a.out}: {desc}, bias {a.bias}")
    armpilot_check(a.out, a.armpilot)


if __name__ == "__main__":
    main()
