"""Probes of the next tick's motion (target - pose): what in the inputs predicts it?

    python -m armpilot_train.probe RUN/latents.pt DATASET [DATASET ...] [--mlp]

Fits on one offset copy of each training episode, reports the validation error per joint
(us) of standing still and of linear maps from task + pose, + the latent, + the last
motion (docs/results.md). The split is the trainer's (seed 0, 20 % held out).

``--mlp``: also a per-tick network (two hidden layers of 256, L1 loss, Adam 1e-3, batch
256, 3,000 steps, seed 0; two offset copies of each training episode) on task, the pose
and the last motion as the controller's graph conditions them (``--pose-gain 10``,
``--motion-input``), the tick's index / 40, with and without the latent: what a network
that is trained enough gets from these inputs.
"""
import sys, torch, numpy as np
import os
sys.path.insert(0, os.path.join(os.path.dirname(__file__), '..'))
from armpilot_train import data
torch.set_num_threads(1)
MLP = "--mlp" in sys.argv
args = [a for a in sys.argv[1:] if a != "--mlp"]
if len(args) < 2:
    raise SystemExit('usage: python -m armpilot_train.probe RUN/latents.pt DATASET [DATASET ...] [--mlp]')
lat = torch.load(args[0], weights_only=False)["latents"]
split = data.load(args[1:], 4.0, 8, 0.2, 0)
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


def mlp_rows(seqs):
    X, Y = [], []
    for q in seqs:
        L = lat[q.episode][torch.from_numpy(q.frames)].numpy()
        T = np.zeros((len(q.frames), 5)); T[:, q.task] = 1
        last = np.vstack([np.zeros((1, 6)), q.poses[1:] - q.poses[:-1]]) * 50
        tick = np.arange(len(q.frames))[:, None] / 40.0
        X.append(np.hstack([L, T, (q.poses - 0.75) * 10, last, tick])[q.valid])
        Y.append(((q.targets - q.poses) * 50)[q.valid])
    return torch.tensor(np.vstack(X), dtype=torch.float32), torch.tensor(np.vstack(Y), dtype=torch.float32)


if MLP:
    xt, yt = mlp_rows([c for copies in split.train for c in copies[:2]])
    xv, yv = mlp_rows(split.val)
    for name, blind in (("mlp: task+pose+motion+tick+latent", False), ("mlp: task+pose+motion+tick", True)):
        torch.manual_seed(0)
        a, b = xt.clone(), xv.clone()
        if blind:
            a[:, :256] = 0
            b[:, :256] = 0
        net = torch.nn.Sequential(torch.nn.Linear(a.shape[1], 256), torch.nn.ReLU(), torch.nn.Linear(256, 256),
                                  torch.nn.ReLU(), torch.nn.Linear(256, 6))
        opt = torch.optim.Adam(net.parameters(), 1e-3)
        for step in range(3000):
            i = torch.randint(0, len(a), (256,))
            loss = (net(a[i]) - yt[i]).abs().mean()
            opt.zero_grad(); loss.backward(); opt.step()
        with torch.no_grad():
            e = ((net(b) - yv).abs().mean(0) * 40).numpy()
        print(f"{name:17s}", np.round(e, 1), round(float(e.mean()), 1))
