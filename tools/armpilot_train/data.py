"""Training data from an armpilot dataset: 4 Hz sequences with offset copies, split by episode.

The recorder stores steps at ~30 Hz (the paper's rate). The model runs at ``rate`` Hz
(4, as in the paper), so each episode becomes ``offsets`` sequences at that rate, each
starting ``k / (rate * offsets)`` seconds later (the paper's 8 offset copies). Tick ``k`` of
a sequence pairs the picture at ``t_k`` with the commanded joints at ``t_{k+1}``: where the
arm should be one tick later (the last tick keeps its own command); its pose (the optional "pose" feature block) is the
command at ``t_k`` itself: where the arm was told to be when the picture was taken.

Steps the recorder flags ``PERTURBED`` (``armpilot record --sim --perturb-us``: the
demonstrator's command deliberately pushed off course, DART) are inputs — their pictures
and poses — but never targets: a tick whose next command was pushed is left out of the
loss (``Sequence.valid``), so the targets after a push are the demonstrator's corrections.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_dataset import Dataset  # noqa: E402

PERTURBED = 8  # the dataset's flags bit (src/dataset/mod.rs, flags::PERTURBED)
# What datasets trained, or pictured, together must agree on (their dataset.json).
SHARED = ("fps", "image", "tasks")
WHOLE = (0.0, 0.0, 1.0, 1.0)  # the whole camera frame: a dataset.json without image.crop


def open_set(path: str, flag: str) -> Dataset:
    """The armpilot dataset at ``path``, or a SystemExit naming ``flag``, the path and the
    reader's error (missing, unreadable, not a dataset: the same to the user)."""
    try:
        return Dataset(path)
    except Exception as e:  # noqa: BLE001 - the reader's own error, named with the flag
        raise SystemExit(f"{flag} {path}: not a readable armpilot dataset ({e})") from None


def check_agrees(d: Dataset, path: str, flag: str, ref: dict, ref_path: str, why: str) -> None:
    """Refuse ``d`` (at ``path``, given with ``flag``) unless its dataset.json agrees with
    ``ref`` (the one at ``ref_path``) on :data:`SHARED`; ``why`` says what needs them equal."""
    for key in SHARED:
        if d.meta.get(key) != ref.get(key):
            raise SystemExit(f"{flag} {path}: dataset.json {key!r} differs from {ref_path}'s: {why}")


def crop_of(d: Dataset, path: str, flag: str) -> tuple:
    """The crop of the camera frame ``d``'s pictures were taken from (dataset.json
    ``image.crop``; :data:`WHOLE` if it has none), checked: four numbers."""
    crop = d.meta.get("image", {}).get("crop", list(WHOLE))
    if (not isinstance(crop, list) or len(crop) != 4
            or not all(isinstance(v, (int, float)) for v in crop)):
        raise SystemExit(f"{flag} {path}: dataset.json image.crop {crop!r}: expected four fractions "
                         "[x0, y0, x1, y1]")
    return tuple(float(v) for v in crop)


@dataclass
class Sequence:
    episode: int          # position in Split.episodes
    task: int             # 0-based one-hot index
    frames: np.ndarray    # (T,) frame indices into the episode's steps
    targets: np.ndarray   # (T, J) model values y of the next tick
    poses: np.ndarray     # (T, J) model values y commanded at the picture's time (the "pose" block)
    valid: np.ndarray     # (T,) bool: the target is a demonstrator's command (not a pushed one)
    futures: np.ndarray | None = None  # (T, H*J): pose `horizon` ticks later minus the pose, per horizon


@dataclass
class Split:
    episodes: list        # armpilot_dataset.Episode objects (successful ones)
    train: list           # per training episode, its offset copies (lists of Sequence)
    val: list             # per validation episode, its first copy (Sequence)
    scenes: int = 0       # the last `scenes` episodes are pictures alone (with_scenes): no sequences

    def val_windows(self, window: int) -> list:
        """The validation set as the loss sees it: every validation episode whole, cut into
        consecutive windows of ``window`` ticks (``tile``). Not just each episode's first
        window: a takeover round's episodes may start with seconds of the policy's own,
        flagged, steps (``--takeover-until-stuck``), where no target is the
        demonstrator's."""
        return [w for s in self.val for w in tile(s, window)]

    def epoch(self, rng, window: int = 0, per_episode: int = 1) -> list:
        """One pass: every training episode ``per_episode`` times, each at a random offset
        copy; with ``window`` > 0, a window of that many ticks of it — from the start half
        of the time (the LSTM starts from zero there, as on the robot), else from a random
        tick."""
        out = []
        for copies in self.train:
            for _ in range(per_episode):
                s = copies[rng.integers(len(copies))]
                out.append(cut(s, window, rng))
        return out


def cut(s: Sequence, window: int, rng=None) -> Sequence:
    """``window`` ticks of ``s`` (all of it when shorter or window is 0), from the start,
    or from a random tick when ``rng`` is given and a coin says so."""
    n = len(s.frames)
    if window <= 0 or n <= window:
        return s
    start = 0
    if rng is not None and rng.random() < 0.5:
        start = int(rng.integers(0, n - window + 1))
    return _ticks(s, start, start + window)


def _ticks(s: Sequence, start: int, end: int) -> Sequence:
    """Ticks ``start..end`` of ``s``."""
    fut = None if s.futures is None else s.futures[start:end]
    return Sequence(s.episode, s.task, s.frames[start:end], s.targets[start:end], s.poses[start:end],
                    s.valid[start:end], fut)


def tile(s: Sequence, window: int) -> list:
    """All of ``s`` as consecutive windows of ``window`` ticks, the last one shorter where
    the length is not a multiple (all of it, one window, when ``window`` is 0)."""
    n = len(s.frames)
    if window <= 0 or n <= window:
        return [s]
    return [_ticks(s, a, a + window) for a in range(0, n, window)]


def futures_of(poses: np.ndarray, horizons) -> np.ndarray | None:
    """Per tick, the pose ``k`` ticks later minus the tick's pose, for each ``k`` in
    ``horizons`` (the last pose past the end: the arm stays where it finished): (T, H*J)."""
    if not horizons:
        return None
    n = len(poses)
    return np.concatenate([poses[np.minimum(np.arange(n) + k, n - 1)] - poses for k in horizons],
                          axis=1).astype(np.float32)


def tick_indices(t_s: np.ndarray, rate: float, offset_s: float) -> np.ndarray:
    """Indices of the steps nearest to offset_s, offset_s + 1/rate, ... within the episode."""
    times = np.arange(offset_s, t_s[-1] + 1e-9, 1.0 / rate)
    idx = np.searchsorted(t_s, times)
    idx = np.clip(idx, 0, len(t_s) - 1)
    return idx


def sequences_of(ep, pos: int, task: int, rate: float, offsets: int, horizons=()) -> list:
    out = []
    for o in range(offsets):
        idx = tick_indices(ep.t_s, rate, o / (rate * offsets))
        if len(idx) < 2:
            continue
        nxt = np.concatenate([idx[1:], idx[-1:]])
        valid = (ep.flags[nxt] & PERTURBED) == 0
        poses = ep.y[idx].astype(np.float32)
        out.append(Sequence(pos, task, idx, ep.y[nxt].astype(np.float32), poses, valid,
                            futures_of(poses, horizons)))
    return out


def load(path, rate: float, offsets: int, val_fraction: float, seed: int,
         only_task: int | None = None, successes_only: bool = True, horizons=()) -> Split:
    """Every (successful) episode of the dataset at ``path`` (or of each dataset in a
    list of paths, which must agree on fps, image and tasks); 1 - val_fraction of the
    episodes of each task train, the rest validate (split by episode, seeded).
    ``horizons`` (ticks): each sequence also carries :func:`futures_of` its poses."""
    paths = [path] if isinstance(path, str) else list(path)
    sets = [open_set(p, "--data") for p in paths]
    for p, d in zip(paths[1:], sets[1:]):
        check_agrees(d, p, "--data", sets[0].meta, paths[0],
                     "datasets trained together must share fps, image and tasks")
    rng = np.random.default_rng(seed)
    episodes, train, val = [], [], []
    by_task: dict[int, list] = {}
    for ep in (e for d in sets for e in d.episodes()):
        if successes_only and ep.meta["outcome"] != "success":
            continue
        task = ep.meta["task"] - 1
        if only_task is not None and task != only_task:
            continue
        by_task.setdefault(task, []).append(ep)
    for task in sorted(by_task):
        eps = by_task[task]
        order = rng.permutation(len(eps))
        n_val = int(round(len(eps) * val_fraction)) if len(eps) > 1 else 0
        for rank, i in enumerate(order):
            pos = len(episodes)
            episodes.append(eps[i])
            seqs = sequences_of(eps[i], pos, task, rate, offsets, horizons)
            if not seqs:
                continue
            if rank < n_val:
                val.append(seqs[0])
            else:
                train.append(seqs)
    if not train:
        raise SystemExit(f"{path}: no successful episodes to train on")
    return Split(episodes, train, val)


def with_scenes(split: Split, paths, like: str, only_task: int | None = None) -> Split:
    """``split`` with every episode of the datasets at ``paths`` appended as pictures alone
    (``Split.scenes``): the VAE-GAN stage's split (``--scenes``). Their outcome does not
    matter (``armpilot record --sim --scene-seconds`` leaves them unmarked); they add no
    sequence, so ``train``, ``val`` and every epoch of the controller stay ``split``'s.
    Each dataset must share fps, image and tasks with the one at ``like`` (the first
    ``--data``)."""
    ref = open_set(like, "--data").meta
    eps = []
    for p in paths:
        d = open_set(p, "--scenes")
        check_agrees(d, p, "--scenes", ref, like,
                     "scenes must be pictures of the same camera, rate and tasks")
        got = [e for e in d.episodes() if only_task is None or e.meta["task"] - 1 == only_task]
        if not got:
            raise SystemExit(f"--scenes {p}: no episodes" + ("" if only_task is None else
                                                             f" of task {only_task + 1}"))
        eps += got
    return Split(split.episodes + eps, split.train, split.val, scenes=len(eps))


def normalise(images_u8: np.ndarray) -> np.ndarray:
    """uint8 (N, H, W, 3) -> float32 (N, 3, H, W) in [-1, 1] (x / 127.5 - 1, the manifest's)."""
    return images_u8.transpose(0, 3, 1, 2).astype(np.float32) / 127.5 - 1.0
