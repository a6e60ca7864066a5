"""Ridge probes of the next tick's motion (target - pose): what in the inputs predicts it?

    python -m armpilot_train.probe RUN/latents.pt DATASET [DATASET ...]

Fits on one offset copy of each training episode, reports the validation error per joint
(us) of standing still and of linear maps from task + pose, + the latent, + the last
motion (docs/results.md). The split is the trainer's (seed 0, 20 % held out).
"""
import sys, torch, numpy as np
import os
sys.path.insert(0, os.path.join(os.path.dirname(__file__), '..'))
from armpilot_train import data
torch.set_num_threads(1)
if len(sys.argv) < 3:
    raise SystemExit('usage: python -m armpilot_train.probe RUN/latents.pt DATASET [DATASET ...]')
lat = torch.load(sys.argv[1], weights_only=False)["latents"]
split = data.load(sys.argv[2:], 4.0, 8, 0.2, 0)
def rows(seqs):
    X, Y = {k: [] for k in ("img", "vel", "task")}, []
    for q in seqs:
        L = lat[q.episode][torch.from_numpy(q.frames)].numpy()
        prev = np.concatenate([q.poses[:1], q.poses[:-1]])
        T = np.zeros((len(q.frames), 5)); T[:, q.task] = 1
        v = q.valid
        X["img"].append(L[v]); X["vel"].append((q.poses - prev)[v]); X["task"].append(np.concatenate([T, q.poses], 1)[v])
        Y.append((q.targets - q.poses)[v])
    return {k: np.concatenate(x) for k, x in X.items()}, np.concatenate(Y)
tr, ytr = rows([c[0] for c in split.train]); va, yva = rows(split.val)
def fit(keys, lam=1e-2):
    A = np.concatenate([tr[k] for k in keys] + [np.ones((len(ytr), 1))], 1)
    B = np.concatenate([va[k] for k in keys] + [np.ones((len(yva), 1))], 1)
    w = np.linalg.solve(A.T @ A + lam * np.eye(A.shape[1]), A.T @ ytr)
    return 2000 * np.abs(B @ w - yva).mean(0)
print("ticks", len(ytr), len(yva))
print("stand still      ", np.round(2000 * np.abs(yva).mean(0), 1), round(2000 * np.abs(yva).mean(), 1))
for keys in (["task"], ["task", "img"], ["task", "vel"], ["task", "img", "vel"]):
    e = fit(keys); print(f"{'+'.join(keys):17s}", np.round(e, 1), round(e.mean(), 1))
