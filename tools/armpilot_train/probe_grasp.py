"""Probe: does the controller, teacher forced, want to turn past the demonstrator at T1's grasp?

    python -m armpilot_train.probe_grasp BUNDLE DATASET [--ticks 4]

``armpilot eval`` finds the default's missed T1 grasps on the far side of the wrap's
bearing and short of it (docs/results.md). This runs a bundle's controller (read back
into PyTorch, ``from_bundle``) over whole scripted episodes of a dataset the bundle never
saw, fed the demonstrator's poses and pictures (teacher forcing, the LSTM from a zero
state at the episode's start, as on the robot), and compares its commands with the
demonstrator's at the ticks before the first grasp (the first tick whose pose has the
gripper closed after it was open). Errors are signed along the base's turn (positive:
the controller's base command turns further than the demonstrator's, past the wrap) and
along the reach's joints as they are; microseconds, the heaviest component's mean and the
mixture's mean.
"""
import argparse
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), '..'))
from armpilot_train import data, from_bundle  # noqa: E402
from armpilot_train.args import parse  # noqa: E402
from armpilot_train.batches import batch_of  # noqa: E402
from armpilot_train.nets import SeqController  # noqa: E402
from armpilot_train.probe_where import first_grasp  # noqa: E402
from armpilot_export.model import ArmPilotNet  # noqa: E402

# models/default's model arguments (docs/results.md, recipe C)
MODEL = ("--pose-input --pose-residual --mu-scale-us 40 --pose-gain 10 --motion-input "
         "--sigma-floor-us 10").split()


def main(argv):
    p = argparse.ArgumentParser(prog="python -m armpilot_train.probe_grasp")
    p.add_argument("bundle")
    p.add_argument("data", nargs="+")
    p.add_argument("--ticks", type=int, default=4, help="ticks before the grasp to compare")
    o = p.parse_args(argv)
    torch.set_num_threads(1)
    a = parse(["--data", *o.data, "--out", "/tmp/unused", "--preset", "sim-cpu", *MODEL])
    net = ArmPilotNet(a.cfg)
    from_bundle.load(net, o.bundle, a.mu_scale)
    net.eval()
    seq = SeqController(net.controller, a.mu_scale)
    split = data.load(o.data, a.rate, a.offsets, 0.0, 0)
    seqs = [c[0] for c in split.train if c[0].task == 0]
    rows, used = [], 0
    with torch.no_grad():
        for q in seqs:
            k = first_grasp(q.poses)
            if k is None or k < o.ticks + 1:
                continue
            ep = split.episodes[q.episode]
            lat = torch.zeros(len(ep), a.cfg.latent_size)
            x = torch.from_numpy(data.normalise(np.stack([ep.image(int(i)) for i in q.frames])))
            lat[torch.from_numpy(q.frames)] = net.encoder(x)[0]
            x, y, _ = batch_of([q], {q.episode: lat}, a.cfg)
            mu, _, al = seq.head_of(seq.hidden(x), x)
            J = a.cfg.num_joints
            mode = mu.gather(-1, al.argmax(-1, keepdim=True)).squeeze(-1).reshape(-1, J)
            mean = (torch.softmax(al, -1) * mu).sum(-1).reshape(-1, J)
            y = y.reshape(-1, J)
            used += 1
            turn = np.sign(q.poses[k, 0] - q.poses[0, 0]) or 1.0
            for t in range(k - o.ticks, k):
                e_mode = 2000 * (mode[t] - y[t]).numpy()
                e_mean = 2000 * (mean[t] - y[t]).numpy()
                e_mode[0] *= turn
                e_mean[0] *= turn
                rows.append((t - k, e_mode, e_mean))
    print(f"{used} T1 episodes (of {len(seqs)}); "
          f"signed errors, us (base: + = turning past the demonstrator), mean over episodes:")
    for d in range(-o.ticks, 0):
        em = np.array([r[1] for r in rows if r[0] == d])
        en = np.array([r[2] for r in rows if r[0] == d])
        print(f"  tick {d:+d} to the grasp: mode {np.round(em.mean(0)[:5], 1)}  "
              f"mixture mean {np.round(en.mean(0)[:5], 1)}  |mode| {np.round(np.abs(em).mean(0)[:5], 1)}")


if __name__ == "__main__":
    main(sys.argv[1:])
