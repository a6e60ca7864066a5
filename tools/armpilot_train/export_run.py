"""Export a training run as it stands (its ``state.pt``, mid-run or finished) into a bundle.

    python -m armpilot_train.export_run RUN OUT [--bias B] [--name NAME] [--model-version V]
                                        [--description TEXT] [--armpilot BIN]

What the trainer's export stage does at the end of a run, at any epoch: the means' scale
folded into the head (``--mu-scale-us``), the bundle written by tools/armpilot_export
(golden vectors), ``armpilot check`` run on it when the binary is given or found. The
default description names the run, its controller and joint epochs, and ``no VAE-GAN``
for that ablation, so a bundle exported mid-run says how far its run had gone.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys

import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_export.export import config_of, export_bundle  # noqa: E402
from armpilot_export.model import ArmPilotNet  # noqa: E402

from .nets import drop_task_vector, fold_mu_scale  # noqa: E402


def armpilot_check(bundle: str, binary: str | None = None) -> None:
    """``armpilot check BUNDLE`` with ``binary`` (or target/{release,debug}/armpilot from
    here or tools/); a failed check is an error, a missing binary a hint."""
    binary = binary or next((b for b in ("target/release/armpilot", "target/debug/armpilot",
                                         "../target/release/armpilot", "../target/debug/armpilot")
                             if os.path.exists(b)), None)
    if not binary:
        print(f"armpilot binary not found: run `cargo run -- check {bundle}`", flush=True)
        return
    r = subprocess.run([binary, "check", bundle], capture_output=True, text=True)
    sys.stdout.write(r.stdout)
    if r.returncode != 0:
        raise SystemExit(f"armpilot check {bundle} failed:\n{r.stderr}")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m armpilot_train.export_run", description=__doc__.split("\n")[0])
    p.add_argument("run", help="run directory (its state.pt)")
    p.add_argument("out", help="bundle directory to write (replaced)")
    p.add_argument("--bias", type=float, default=1.0, help="the bundle's default_bias b, 0..=10")
    p.add_argument("--name", default="armpilot-trained")
    p.add_argument("--model-version", default="0.9.0", help="[model].version")
    p.add_argument("--description", help="[model].description: what it was trained on and how it "
                   "did (default: the run's name, epoch and stage)")
    p.add_argument("--armpilot", help="armpilot binary for `armpilot check` (default: target/{release,debug})")
    a = p.parse_args(argv)
    state = os.path.join(a.run, "state.pt")
    if not os.path.exists(state):
        raise SystemExit(f"{state}: no such file (expected a run directory written by python -m armpilot_train)")
    if not 0.0 <= a.bias <= 10.0:
        raise SystemExit(f"--bias {a.bias}: expected 0..=10")
    s = torch.load(state, map_location="cpu", weights_only=False)
    if "config" not in s or "model" not in s or "run" not in s:
        raise SystemExit(f"{state}: not a trainer state (expected keys config, model, run)")
    net = ArmPilotNet(config_of(s["config"]))
    net.load_state_dict(s["model"])
    fold_mu_scale(net.controller, s["run"].get("mu_scale", 1.0))  # the plain controller computes the same
    if s["run"].get("single_task"):
        drop_task_vector(net.controller)  # trained with the task block all zeros
    final = os.path.join(a.run, "exported.pt")
    torch.save({"model": net.state_dict(), "config": s["config"]}, final)
    if os.path.exists(a.out):
        shutil.rmtree(a.out)
    run = s["run"]
    desc = a.description or (f"{os.path.basename(os.path.normpath(a.run))} at controller epoch "
                             f"{run.get('epoch')}"
                             + (f", joint epoch {run['joint_epoch']}" if run.get("joint_epoch") else "")
                             + (", no VAE-GAN" if run.get("no_vaegan") else "")
                             + f" (stage {run.get('stage')})")
    export_bundle(a.out, seed=0, checkpoint=final, name=a.name, version=a.model_version, description=desc,
                  verbose=False, bias=a.bias)
    print(f"{a.out}: {desc}, bias {a.bias}")
    armpilot_check(a.out, a.armpilot)

if __name__ == "__main__":
    main()
