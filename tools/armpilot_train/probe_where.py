"""Probe: does the first picture's latent say where the arm will go?

    python -m armpilot_train.probe_where RUN/latents.pt DATASET [DATASET ...]

For each task, a ridge regression from the latent of an episode's first tick (before the
arm has moved, so only the picture can tell where the objects are) to the demonstrator's
pose 2, 4 and 6 s later, fitted on the training episodes and scored on the validation
episodes (the trainer's split: seed 0, 20 % held out), against the per-task mean pose —
what a policy that goes "to the average place" does. The ridge strength is the best of
1 ... 10^4 on the validation episodes (an optimistic choice; the point is whether the
information is there at all). Errors are mean absolute, us, over the six joints, then per
joint at 4 s (docs/results.md).
"""
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), '..'))
from armpilot_train import data  # noqa: E402

HORIZONS = (8, 16, 24)  # ticks at 4 Hz: 2, 4, 6 s


def rows(lat, seqs):
    X, Y, T = [], [], []
    for q in seqs:
        if len(q.frames) <= max(HORIZONS):
            continue
        X.append(lat[q.episode][int(q.frames[0])].numpy())
        T.append(q.task)
        Y.append(np.concatenate([q.poses[h] for h in HORIZONS]))
    return np.array(X), np.array(Y), np.array(T)


def main(argv):
    if len(argv) < 2:
        raise SystemExit("usage: python -m armpilot_train.probe_where RUN/latents.pt DATASET [DATASET ...]")
    torch.set_num_threads(1)
    lat = torch.load(argv[0], weights_only=False)["latents"]
    split = data.load(argv[1:], 4.0, 8, 0.2, 0)
    Xtr, Ytr, Ttr = rows(lat, [c[0] for c in split.train])
    Xva, Yva, Tva = rows(lat, split.val)
    print(f"episodes: {len(Xtr)} training, {len(Xva)} validation")
    for task in sorted(set(Ttr)):
        tr, va = Ttr == task, Tva == task
        if not va.any():
            continue
        mean = Ytr[tr].mean(0)
        base = 2000 * np.abs(Yva[va] - mean).reshape(-1, len(HORIZONS), 6).mean(0)
        mu, sd = Xtr[tr].mean(0), Xtr[tr].std(0) + 1e-6
        A, B = (Xtr[tr] - mu) / sd, (Xva[va] - mu) / sd
        best = None
        for lam in (1, 10, 100, 1000, 10000):
            w = np.linalg.solve(A.T @ A + lam * np.eye(A.shape[1]), A.T @ (Ytr[tr] - mean))
            e = 2000 * np.abs(B @ w + mean - Yva[va]).reshape(-1, len(HORIZONS), 6).mean(0)
            if best is None or e.mean() < best[1].mean():
                best = (lam, e)
        lam, e = best
        show = lambda x: " | ".join(f"{h / 4:.0f} s {x[i].mean():5.1f}" for i, h in enumerate(HORIZONS))  # noqa: E731
        print(f"T{task + 1} ({tr.sum()}/{va.sum()} episodes)  per-task mean: {show(base)}   "
              f"latent (ridge {lam}): {show(e)}")
        print(f"    per joint at 4 s: mean {np.round(base[1]).astype(int)}  latent {np.round(e[1]).astype(int)}")


if __name__ == "__main__":
    main(sys.argv[1:])
