"""Mode error on whole validation episodes, by 32-tick segment, beside standing still:
does the LSTM hold up past its training window, and does it predict motion?

    MODE=mode|mean python -m armpilot_train.segments RUN/state.pt RUN/latents.pt DATASET [...]

MODE=mode: the heaviest component's mean; MODE=mean: the mixture's mean. The split is the
trainer's (seed 0, 20 % held out); the first 60 validation episodes are read.
"""
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_export.export import config_of  # noqa: E402
from armpilot_export.model import ArmPilotNet  # noqa: E402
from armpilot_train import data  # noqa: E402
from armpilot_train.nets import SeqController  # noqa: E402
from armpilot_train.train import batch_of  # noqa: E402

SEG = 32

if len(sys.argv) < 4:
    raise SystemExit("usage: [MODE=mode|mean] python -m armpilot_train.segments RUN/state.pt "
                     "RUN/latents.pt DATASET [...]")
torch.set_num_threads(1)
mode = os.environ.get("MODE", "mode")
s = torch.load(sys.argv[1], weights_only=False)
cfg = config_of(s["config"])
net = ArmPilotNet(cfg)
net.load_state_dict(s["model"])
net.eval()
lat = torch.load(sys.argv[2], weights_only=False)["latents"]
split = data.load(sys.argv[3:], 4.0, 8, 0.2, 0)
seq = SeqController(net.controller, s["run"].get("mu_scale", 1.0))
model_err, still_err, ticks = [], [], []  # per tick: (J,) abs errors, valid
with torch.no_grad():
    for q in split.val[:60]:
        x, y, m = batch_of([q], lat, cfg)
        mu, _, al = seq(x)
        if mode == "mean":
            pred = (torch.softmax(al, -1) * mu).sum(-1)
        else:
            pred = mu.gather(-1, al.argmax(-1, keepdim=True)).squeeze(-1)
        model_err.append(((pred - y).abs() * m)[0].reshape(-1, cfg.num_joints).numpy())
        still_err.append(np.abs(q.targets - q.poses) * q.valid[:, None])
        ticks.append(np.arange(len(q.frames)))
me, se, tk = np.concatenate(model_err), np.concatenate(still_err), np.concatenate(ticks)
valid = se.shape[1] * np.concatenate([q.valid for q in split.val[:60]])
print(f"controller epoch {s['run']['epoch']}, {mode} of the mixture")
for b in range(tk.max() // SEG + 1):
    k = tk // SEG == b
    n = max(valid[k].sum(), 1)
    print(f"ticks {b * SEG}-{b * SEG + SEG - 1}: {2000 * me[k].sum() / n:.1f} us, "
          f"standing still {2000 * se[k].sum() / n:.1f} us, {int(valid[k].sum()) // se.shape[1]} ticks")
n = valid.sum() / se.shape[1]
print("per joint: model", np.round(2000 * me.sum(0) / n, 1), "standing still", np.round(2000 * se.sum(0) / n, 1))
