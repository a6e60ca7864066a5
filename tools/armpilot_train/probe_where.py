"""Probe: does the first picture's latent say where the arm will go?

    python -m armpilot_train.probe_where RUN/latents.pt DATASET [DATASET ...]
    python -m armpilot_train.probe_where RUN/state.pt DATASET [DATASET ...]
    python -m armpilot_train.probe_where BUNDLE_DIR DATASET [DATASET ...]
    ... DATASET [DATASET ...] --scenes SCENES [SCENES ...]

The second and third forms encode the first pictures with a checkpoint's encoder (a
VAE-GAN stage in progress: a point on its learning curve, without the latents stage) or a
bundle's (its encoder.onnx through onnxruntime: any dataset, no run directory needed).

For each task, a ridge regression from the latent of an episode's first tick (before the
arm has moved, so only the picture can tell where the objects are) to the demonstrator's
pose 2, 4 and 6 s later, fitted on the training episodes and scored on the validation
episodes (the trainer's split: seed 0, 20 % held out), against the per-task mean pose —
what a policy that goes "to the average place" does. The ridge strength is the best of
1 ... 10^4 on the validation episodes (an optimistic choice; the point is whether the
information is there at all). Errors are mean absolute, us, over the six joints, then per
joint at 4 s (docs/results.md). Last, for datasets whose episodes say where the objects
stood (`episode.json`'s `objects`), the same ridge from the first latent to those places:
mean distance in mm per object and tape mark, against the per-task mean place. With
``--scenes`` (datasets of ``armpilot record --sim --scene-seconds``; a bundle or a
``state.pt``, whose encoder reads them), that ridge is fitted on the demonstrations' and
every scene's first picture instead (scored on the same validation episodes): what the
latent holds given many scenes; run without it for what a few hundred demonstrations'
first pictures can read from it.
"""
import os
import sys
from types import SimpleNamespace

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), '..'))
from armpilot_train import data  # noqa: E402

HORIZONS = (8, 16, 24)  # ticks at 4 Hz: 2, 4, 6 s


def rows(latent, seqs):
    X, Y, T = [], [], []
    for q in seqs:
        if len(q.frames) <= max(HORIZONS):
            continue
        X.append(latent(q.episode, int(q.frames[0])))
        T.append(q.task)
        Y.append(np.concatenate([q.poses[h] for h in HORIZONS]))
    return np.array(X), np.array(Y), np.array(T)


def bundle_encoder(bundle, split):
    """``latent(episode, frame)`` by a bundle's encoder.onnx (input ``image``, NCHW in
    [-1, 1] as the default manifest's mean and std 0.5 give; output ``mean``)."""
    import onnxruntime as ort
    sess = ort.InferenceSession(os.path.join(bundle, "encoder.onnx"), providers=["CPUExecutionProvider"])
    print(f"the encoder of the bundle {bundle}")

    def latent(e, i):
        x = data.normalise(split.episodes[e].image(i)[None])
        return sess.run(["mean"], {"image": x})[0][0]
    return latent


def checkpoint_encoder(saved, split):
    """``latent(episode, frame)`` by the encoder of the trainer's checkpoint ``saved``."""
    from armpilot_export.model import ArmPilotNet, Config
    from armpilot_train.args import CTL_DEFAULTS
    net = ArmPilotNet(Config(**dict(CTL_DEFAULTS, **saved["config"])))
    net.load_state_dict(saved["model"])
    net.eval()
    print(f"the encoder of a checkpoint: stage {saved['run']['stage']}, {saved['run']['images']} VAE-GAN pictures")

    def latent(e, i):
        x = torch.from_numpy(data.normalise(split.episodes[e].image(i)[None]))
        with torch.no_grad():
            return net.encoder(x)[0][0].numpy()
    return latent


def main(argv):
    if len(argv) < 2:
        raise SystemExit("usage: python -m armpilot_train.probe_where RUN/latents.pt DATASET [DATASET ...]")
    torch.set_num_threads(1)
    scenes = []
    if "--scenes" in argv:
        k = argv.index("--scenes")
        argv, scenes = argv[:k], argv[k + 1:]
        if not scenes or len(argv) < 2:
            raise SystemExit("--scenes: name the scene datasets after the demonstrations' (DATASET ... --scenes SCENES ...)")
    split = data.load(argv[1:], 4.0, 8, 0.2, 0)
    if scenes:
        split = data.with_scenes(split, scenes, argv[1])
    saved = {} if os.path.isdir(argv[0]) else torch.load(argv[0], weights_only=False)
    if os.path.isdir(argv[0]):
        latent = bundle_encoder(argv[0], split)
    elif "model" in saved:  # a checkpoint: its encoder, on the first pictures only
        latent = checkpoint_encoder(saved, split)
    elif scenes:
        raise SystemExit(f"--scenes with {argv[0]}: a run's latents.pt holds no scene's latent; give the "
                         "run's state.pt or a bundle directory, whose encoder reads the scenes")
    else:
        lat = saved["latents"]

        def latent(e, i):
            return lat[e][i].numpy()
    Xtr, Ytr, Ttr = rows(latent, [c[0] for c in split.train])
    Xva, Yva, Tva = rows(latent, split.val)
    print(f"episodes: {len(Xtr)} training, {len(Xva)} validation")
    for task in sorted(set(Ttr)):
        tr, va = Ttr == task, Tva == task
        if not va.any():
            continue
        base, lam, e = ridge(Xtr[tr], Ytr[tr], Xva[va], Yva[va], len(HORIZONS))
        show = lambda x: " | ".join(f"{h / 4:.0f} s {x[i].mean():5.1f}" for i, h in enumerate(HORIZONS))  # noqa: E731
        print(f"T{task + 1} ({tr.sum()}/{va.sum()} episodes)  per-task mean: {show(base)}   "
              f"latent (ridge {lam}): {show(e)}")
        print(f"    per joint at 4 s: mean {np.round(base[1]).astype(int)}  latent {np.round(e[1]).astype(int)}")
    # Where the first grasp is (T1: the wrap, T5: the towel): the pose at the first tick the
    # gripper closes from open, a sharper target than the pose a fixed time ahead.
    Xtr, Ytr, Ttr = grasp_rows(latent, [c[0] for c in split.train])
    Xva, Yva, Tva = grasp_rows(latent, split.val)
    for task in sorted(set(Ttr)):
        tr, va = Ttr == task, Tva == task
        if va.sum() < 5:
            continue
        base, lam, e = ridge(Xtr[tr], Ytr[tr], Xva[va], Yva[va], 1)
        # the arm's five joints (the gripper's value at the close is where the threshold fell)
        print(f"T{task + 1} the pose at the first grasp ({tr.sum()}/{va.sum()} episodes): per-task mean "
              f"{base[0][:5].mean():5.1f} {np.round(base[0][:5]).astype(int)}  latent (ridge {lam}) "
              f"{e[0][:5].mean():5.1f} {np.round(e[0][:5]).astype(int)}")
    # Where the objects stood (the dataset's `objects`, datasets recorded since the
    # thirty-fourth session): the place itself, in mm, not the arm's pose that reaches it.
    for task, ntr, nva, kinds, base, lam, e in object_places(latent, split):
        each = "  ".join(f"{k} {b:5.1f} -> {x:5.1f}" for k, b, x in zip(kinds, base, e))
        print(f"T{task + 1} where the objects stood, mm ({ntr}/{nva} episodes), "
              f"per-task mean -> latent (ridge {lam}): {each}")


def object_rows(latent, seqs, episodes):
    """The first latent and where the episode's objects and tape marks stood (mm, the
    dataset's ``objects``, flattened), for the episodes that say it."""
    X, Y, T, K = [], [], [], {}
    for q in seqs:
        objects = episodes[q.episode].objects
        if not objects:
            continue
        K[q.task] = [o["kind"] for o in objects]
        X.append(latent(q.episode, int(q.frames[0])))
        T.append(q.task)
        Y.append(np.array([v for o in objects for v in o["at_mm"]], np.float64))
    return X, Y, np.array(T), K


def object_places(latent, split):
    """Per task with 5 or more validation episodes: (task, training episodes (and
    scenes, ``split.scenes``) and validation episodes, the kinds, the per-task mean place's distance from each object's recorded
    place, the best ridge strength, the ridge's distance); distances in mm, Euclidean,
    the mean over the validation episodes."""
    firsts = [c[0] for c in split.train] + [
        SimpleNamespace(episode=e, task=split.episodes[e].meta["task"] - 1, frames=[0])
        for e in range(len(split.episodes) - split.scenes, len(split.episodes))]
    Xtr, Ytr, Ttr, kinds = object_rows(latent, firsts, split.episodes)
    Xva, Yva, Tva, _ = object_rows(latent, split.val, split.episodes)
    out = []
    for task in sorted(set(Ttr)):
        tr, va = np.nonzero(Ttr == task)[0], np.nonzero(Tva == task)[0]
        if len(va) < 5:
            continue
        A, B = np.array([Xtr[i] for i in tr]), np.array([Xva[i] for i in va])
        Ya, Yb = np.array([Ytr[i] for i in tr]), np.array([Yva[i] for i in va])
        mean = Ya.mean(0)
        mu, sd = A.mean(0), A.std(0) + 1e-6
        A, B = (A - mu) / sd, (B - mu) / sd
        dist = lambda P: np.hypot(*(P - Yb).reshape(len(Yb), -1, 2).transpose(2, 0, 1)).mean(0)  # noqa: E731
        best = None
        for lam in (1, 10, 100, 1000, 10000):
            w = np.linalg.solve(A.T @ A + lam * np.eye(A.shape[1]), A.T @ (Ya - mean))
            e = dist(B @ w + mean)
            if best is None or e.mean() < best[1].mean():
                best = (lam, e)
        out.append((task, len(tr), len(va), kinds[task], dist(np.broadcast_to(mean, Yb.shape)), *best))
    return out


def ridge(Xtr, Ytr, Xva, Yva, groups):
    """The per-task mean's error, the best ridge strength and its error on the validation
    rows: us, mean absolute, shaped (groups, 6)."""
    mean = Ytr.mean(0)
    base = 2000 * np.abs(Yva - mean).reshape(-1, groups, 6).mean(0)
    mu, sd = Xtr.mean(0), Xtr.std(0) + 1e-6
    A, B = (Xtr - mu) / sd, (Xva - mu) / sd
    best = None
    for lam in (1, 10, 100, 1000, 10000):
        w = np.linalg.solve(A.T @ A + lam * np.eye(A.shape[1]), A.T @ (Ytr - mean))
        e = 2000 * np.abs(B @ w + mean - Yva).reshape(-1, groups, 6).mean(0)
        if best is None or e.mean() < best[1].mean():
            best = (lam, e)
    return base, best[0], best[1]


def first_grasp(poses, opened=0.5, closed=1.0):
    """The first tick whose pose has the gripper (joint 6) closed, its model value above
    ``closed``, after it was open, below ``opened``; or None. The models' gripper value
    falls as the fingers open: y = (2400 − pulse)/1400 on the AL5D's calibration, 1.29 shut
    at 600 µs and 0.08 wide open at 2288 µs (the manifest's ``pulse_offset`` and
    ``pulse_scale``)."""
    g = poses[:, 5]
    hit = np.nonzero(np.maximum.accumulate(g < opened) & (g > closed))[0]
    return int(hit[0]) if len(hit) else None


def grasp_rows(latent, seqs):
    """The first latent and the pose at :func:`first_grasp`, for the episodes that grasp."""
    X, Y, T = [], [], []
    for q in seqs:
        k = first_grasp(q.poses)
        if k is None:
            continue
        X.append(latent(q.episode, int(q.frames[0])))
        T.append(q.task)
        Y.append(q.poses[k])
    return np.array(X), np.array(Y), np.array(T)

if __name__ == "__main__":
    main(sys.argv[1:])
