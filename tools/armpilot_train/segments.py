"""Mode error on whole validation episodes, by 32-tick segment, beside standing still:
does the LSTM hold up past its training window, and does it predict motion?

    MODE=mode|mean python -m armpilot_train.segments RUN/state.pt RUN/latents.pt DATASET [...]

MODE=mode: the heaviest component's mean; MODE=mean: the mixture's mean.
"""
import os, sys, torch, numpy as np
sys.path.insert(0, os.path.join(os.path.dirname(__file__), '..'))
from armpilot_export.model import ArmPilotNet, Config
from armpilot_train import data
from armpilot_train.nets import SeqController
from armpilot_train.train import batch_of
torch.set_num_threads(1)
if len(sys.argv) < 4:
    raise SystemExit('usage: [MODE=mode|mean] python -m armpilot_train.segments RUN/state.pt RUN/latents.pt DATASET [...]')
state = sys.argv[1]
s = torch.load(state, weights_only=False)
cfg = Config(**{k: tuple(v) if isinstance(v, list) else v for k, v in s["config"].items()})
net = ArmPilotNet(cfg); net.load_state_dict(s["model"]); net.eval()
lat = torch.load(sys.argv[2], weights_only=False)["latents"]
split = data.load(sys.argv[3:], 4.0, 8, 0.2, 0)
seq = SeqController(net.controller, s['run'].get('mu_scale', 1.0))
seg = 32
MODE = os.environ.get('MODE','mode')
PJ=[];PS=[];PN=[]
err = {}; still = {}
with torch.no_grad():
    for q in split.val[:60]:
        x, y, m = batch_of([q], lat, cfg)
        mu, sr, al = seq(x)
        best = mu.gather(-1, al.argmax(-1, keepdim=True)).squeeze(-1)
        if MODE == "mean":
            best = (torch.softmax(al, -1) * mu).sum(-1)
        e = ((best - y).abs() * m)[0].reshape(-1, 6).sum(1).numpy()
        pj = ((best - y).abs() * m)[0].reshape(-1, 6).sum(0).numpy()
        PJ.append(pj); PS.append((np.abs(q.targets - q.poses) * q.valid[:, None]).sum(0)); PN.append(q.valid.sum())
        st = (np.abs(q.targets - q.poses) * q.valid[:, None]).sum(1)
        n = q.valid * 6
        for k in range(len(e)):
            b = k // seg
            err.setdefault(b, [0, 0]); still.setdefault(b, 0)
            err[b][0] += e[k]; err[b][1] += n[k]; still[b] += st[k]
for b in sorted(err):
    print(f"ticks {b*seg}-{b*seg+seg-1}: mode error {2000*err[b][0]/max(err[b][1],1):.1f} us, stand still {2000*still[b]/max(err[b][1],1):.1f} us, {err[b][1]//6} ticks")

n=sum(PN)
print("per joint model", np.round(2000*np.sum(PJ,0)/n,1), "stand still", np.round(2000*np.sum(PS,0)/n,1))
