"""Where the objects stand, read from a bundle's own latent and written into it
(``--init-bundle DIR --places-from SCENES ...``).

The shipped encoder's latent holds the objects' places better than a controller trained on
a few hundred demonstrations can read them: a ridge fitted on 240 T1 demonstrations' first
pictures reads the wrap to 30 mm, the same ridge fitted on 6,000 scenes to 15 mm
(``probe_where --scenes``, docs/results.md). A controller sees each training scene once
per episode, so it is in the first ridge's place. This fits the second one and hands the
controller its answer:

1. every ``STRIDE``-th picture of every scene (``armpilot record --sim --scene-seconds``:
   the trial's first half second, before anything moved) through the bundle's encoder;
2. per task and place (its objects, then its tape marks; ``episode.json``'s ``objects``;
   the pliers' yaw as cos 2θ, sin 2θ beside their place), a ridge from the latent to the
   place, standardised, its strength the best of ``LAMBDAS`` on a held-out fifth of the
   scenes (scored there, in mm); a place that does not vary (T3's tape) is left out;
3. the latent dimensions the controller leans on least (the spread of the dimension over
   the scenes times the norm of its column in the LSTM's input weights) become those
   readings: their rows of the encoder's linear mean head are replaced by the ridge folded
   into it (linear on linear: no new operation, the same bundle contract), scaled to the
   latent's median spread (times ``--places-gain``), and their columns in the controller are zeroed, so the
   controller starts as the bundle's, less what those dimensions said (with
   ``--fresh-controller`` the controller is the seeded one, whose columns are alike, so
   the dimensions that vary least over the scenes are taken);
4. the controller stage then learns to read them (the latents stage encodes every episode
   again); a ``--distill-weight`` teacher is this controller as it starts.

Every task's reading is in every picture's latent (a T1 picture's "pliers" is noise); the
controller has the task vector to tell them apart.
"""

from __future__ import annotations

import os

import numpy as np
import torch

from . import data
from .util import log

STRIDE = 5  # every 5th picture of a scene (30 Hz: 3 of a half-second scene)
LAMBDAS = (1.0, 10.0, 100.0, 1000.0, 10000.0)
HELD_OUT = 0.2


def targets(ep) -> list:
    """The places a scene's task has, as (name, values): x, y in mm of each object and
    tape mark (``kind@k``, k its slot), and the pliers' yaw as cos 2θ, sin 2θ."""
    out = []
    for k, o in enumerate(ep.objects):
        out.append((f"{o['kind']}@{k}", [float(o["at_mm"][0]), float(o["at_mm"][1])]))
        if o["kind"] == "pliers":
            th = np.radians(float(o.get("yaw_deg", 0.0)))
            out.append((f"pliers-yaw@{k}", [np.cos(2 * th), np.sin(2 * th)]))
    return out


def read_scenes(encoder, paths, dev, stride: int = STRIDE, like=None):
    """(latents (N, latent), task per row, scene per row, targets per row) of every
    ``stride``-th picture of every episode of the datasets at ``paths`` (each refused
    unless its pictures are cropped to ``like``, when given)."""
    Z, T, S, Y = [], [], [], []
    encoder.eval()
    with torch.no_grad():
        for p in paths:
            d = data.open_set(p, "--places-from")
            crop = data.crop_of(d, p, "--places-from")
            if like is not None and crop != tuple(like):
                raise SystemExit(f"--places-from {p}: its pictures are cropped to {list(crop)}, the "
                                 f"bundle's encoder reads {list(like)}: record the scenes with its crop")
            for s, ep in enumerate(d.episodes()):
                if not ep.objects:
                    raise SystemExit(f"--places-from {p}: episode {ep.meta['index']} does not say where its "
                                     "objects stood (episode.json objects): record scenes with armpilot "
                                     "record --sim --scene-seconds")
                idx = list(range(0, len(ep), stride))
                x = torch.from_numpy(data.normalise(np.stack([ep.image(i) for i in idx]))).to(dev)
                Z.append(encoder(x)[0].cpu().numpy().astype(np.float64))
                T += [ep.meta["task"]] * len(idx)
                S += [f"{p}#{s}"] * len(idx)
                Y += [dict(targets(ep))] * len(idx)
    return np.concatenate(Z), np.array(T), np.array(S), Y


def fit_one(Z, Y, held, lambdas=LAMBDAS):
    """Ridge from ``Z`` to ``Y`` (both standardised on the fitting rows, ``~held``), the
    strength with the least error on ``held``: (W, b) on the raw latent giving the
    standardised target, the target's mean and spread, that error (the mean Euclidean
    distance, in the target's units)."""
    fit = ~held
    mu, sd = Z[fit].mean(0), Z[fit].std(0) + 1e-6
    ym, ys = Y[fit].mean(0), Y[fit].std(0) + 1e-9
    A, B = (Z[fit] - mu) / sd, (Z[held] - mu) / sd
    t = (Y[fit] - ym) / ys
    best = None
    for lam in lambdas:
        w = np.linalg.solve(A.T @ A + lam * np.eye(A.shape[1]), A.T @ t)
        err = np.linalg.norm((B @ w) * ys + ym - Y[held], axis=1).mean()
        if best is None or err < best[1]:
            best = (w, err, lam)
    w, err, lam = best
    W = (w / sd[:, None]).T  # (outputs, latent) on the raw latent
    b = -(W @ mu)
    return W, b, ym, ys, err, lam


def held_mask(S, seed: int) -> np.ndarray:
    """Per row, whether its scene is among the held-out fifth (drawn with ``seed``)."""
    scenes = np.unique(S)
    rng = np.random.default_rng(seed)
    held = set(rng.choice(scenes, size=max(1, int(len(scenes) * HELD_OUT)), replace=False).tolist())
    return np.array([s in held for s in S])


def fold(net, paths, seed: int, dev, gain: float = 1.0, tasks=None) -> dict:
    """Steps 1-3 of the module docs on ``net`` (filled from a bundle); what was done."""
    if net.cfg.keypoints or net.encoder.mean.out_features != net.cfg.latent_size:
        raise SystemExit("--places-from: the bundle's latent ends in keypoints (--keypoints), which its "
                         "mean head does not give: it needs an encoder whose mean head gives the whole latent")
    Z, T, S, Y = read_scenes(net.encoder, paths, dev, like=net.cfg.crop)
    scenes = np.unique(S)
    held_all = held_mask(S, seed)
    missing = sorted(set(tasks or ()) - set(T.tolist()))
    if missing:
        raise SystemExit(f"--places-tasks {missing[0]}: the scenes of --places-from hold no episode of "
                         f"task {missing[0]}: record its scenes (record --sim --task {missing[0]} "
                         "--scene-seconds S) or leave it out")
    rows, report = [], []
    for task in sorted(set(T.tolist())):
        if tasks and task not in tasks:
            continue  # --places-tasks: only these tasks' places
        on = T == task
        names = sorted({n for y, o in zip(Y, on) if o for n in y})
        for name in names:
            has = on & np.array([name in y for y in Y])
            Yn = np.array([y[name] for y, h in zip(Y, has) if h], np.float64)
            if Yn.std(0).max() < 1e-3:
                continue  # a place that never moves says nothing
            if not held_all[has].any() or held_all[has].all():
                raise SystemExit(f"--places-from: task {task}'s {name} has {int(has.sum())} pictures, none "
                                 "held out (or none left to fit): record more of the task's scenes")
            W, b, ym, ys, err, lam = fit_one(Z[has], Yn, held_all[has])
            base = np.linalg.norm(Yn[held_all[has]] - ym, axis=1).mean()
            rows += [(W[i], b[i]) for i in range(len(W))]
            report.append({"task": task, "place": name, "held_out": round(float(err), 2),
                           "per_task_mean": round(float(base), 2), "ridge": lam})
            log(f"places: T{task} {name}: {base:.1f} -> {err:.1f} {'mm' if 'yaw' not in name else ''} on "
                f"{int(held_all[has].sum())} held-out pictures (ridge {lam})")
    k = len(rows)
    lat = net.cfg.latent_size
    if not 1 <= k <= lat // 4:
        raise SystemExit(f"--places-from: {k} readings for a latent of {lat}: expected 1..={lat // 4} "
                         "(scenes of a task whose places vary)")
    cells = net.controller.cells
    with torch.no_grad():
        col = torch.stack([c.linear.weight[:, :lat].norm(dim=0) for c in cells]).sum(0).cpu().numpy()
        use = col * Z.std(0)
        dims = np.sort(np.argsort(use)[:k])
        scale = float(np.median(Z.std(0))) * gain
        Wm = torch.tensor(np.stack([r[0] for r in rows]), dtype=torch.float32, device=dev)
        bm = torch.tensor([r[1] for r in rows], dtype=torch.float32, device=dev)
        head = net.encoder.mean
        new_w = scale * (Wm @ head.weight)
        new_b = scale * (Wm @ head.bias + bm)
        d = torch.as_tensor(dims, device=dev)
        head.weight[d] = new_w
        head.bias[d] = new_b
        for c in cells:
            c.linear.weight[:, d] = 0.0
    share = float(use[dims].sum() / use.sum())
    log(f"places: {k} readings into latent dimensions {dims.tolist()} (their share of what the "
        f"controller read: {100 * share:.1f} %), scaled to {gain:g} x the latent's median spread: {scale:.3f}")
    return {"from": [os.path.realpath(p) for p in paths], "dims": dims.tolist(), "scale": scale, "gain": gain,
            "tasks": sorted(tasks) if tasks else None,
            "share": share, "scenes": int(len(scenes)), "pictures": int(len(Z)), "places": report}


def reuse(saved: dict, info: dict, source: str) -> dict:
    """A ``--latents-from`` file's latents for this run's fold ``info``: the same dimensions
    hold the same readings, at this run's gain (a file from before ``--places-gain`` has
    none and was written at gain 1; one without places cannot be reused). The caller
    checks one episode against the encoder."""
    old = saved.get("places", {"dims": info["dims"], "gain": 1.0})
    if old is None or list(old["dims"]) != list(info["dims"]):
        raise SystemExit(f"--latents-from {source}: its latents hold "
                         f"{'no places' if old is None else 'the places in dimensions ' + str(list(old['dims']))}"
                         f", this run's fold writes them into {info['dims']}: reuse the latents of a run "
                         "with the same --init-bundle, --places-from and --seed")
    r = info["gain"] / old["gain"]
    if r == 1.0:
        return saved
    d = torch.as_tensor(info["dims"])
    out = []
    for z in saved["latents"]:
        z = z.clone()
        z[:, d] *= r
        out.append(z)
    return {**saved, "latents": out}
