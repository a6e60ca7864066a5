"""The trainer's small helpers: the log line, a progress bar, pictures decoded on demand,
the reconstruction grid, an atomic checkpoint write, the windows' draws."""

from __future__ import annotations

import os
import sys
import time

import numpy as np
import torch
from PIL import Image

from . import data


def draws(seed: int, st: dict, saved: dict | None) -> np.random.Generator:
    """The windows' draws of a run (``st``): a resumed run goes on with its checkpoint's
    (``saved["np_rng"]``), so stopping and resuming trains what one run would; a new run, or
    a checkpoint from before they were saved, seeded by how far it had got (the joint epochs
    too, so a resumed joint stage does not draw its first epochs' windows again)."""
    rng = np.random.default_rng(seed + st["images"] + 1000 * st["epoch"] + 100_003 * st.get("joint_epoch", 0))
    if saved and "np_rng" in saved:
        rng.bit_generator.state = saved["np_rng"]
    return rng


def log(msg: str) -> None:
    print(time.strftime("%H:%M:%S"), msg, flush=True)


class Progress:
    def __init__(self, what: str, total: int):
        self.what, self.total, self.t0, self.last = what, total, time.time(), 0.0
        self.tty = sys.stderr.isatty()

    def show(self, done: int, info: str) -> None:
        now = time.time()
        if done < self.total and now - self.last < (0.5 if self.tty else 30):
            return
        self.last = now
        el = now - self.t0
        eta = el / max(done, 1) * (self.total - done)
        line = f"{self.what} {done}/{self.total} {info} {el:.0f}s ETA {eta:.0f}s"
        if self.tty:
            sys.stderr.write("\r" + line + "\x1b[K" + ("\n" if done >= self.total else ""))
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()


class Frames:
    """Decodes an episode's pictures on demand (and caches the decoded ones)."""

    def __init__(self, split: data.Split):
        self.split = split
        self.index = [(e, i) for e, ep in enumerate(split.episodes) for i in range(len(ep))]

    def images(self, pairs) -> torch.Tensor:
        arr = np.stack([self.split.episodes[e].image(i) for e, i in pairs])
        return torch.from_numpy(data.normalise(arr))


def encode_episode(encoder, frames: Frames, e: int, dev) -> torch.Tensor:
    """Every picture of episode ``e`` of ``frames`` through ``encoder`` (the mean, 256 at a
    time; the caller sets the mode and ``no_grad``): [frames, latent] on the CPU."""
    n = len(frames.split.episodes[e])
    return torch.cat([encoder(frames.images([(e, k) for k in range(i, min(i + 256, n))]).to(dev))[0].cpu()
                      for i in range(0, n, 256)])


def check_reused(encoder, frames: Frames, split, have: dict, source: str, dev, tol: float = 1e-3) -> None:
    """The first of ``split``'s episodes found in ``have`` (reused latents, by key) encoded
    again by ``encoder`` must give them back: a file of another encoder is refused, naming
    it, before the controller trains on it."""
    for e, ep in enumerate(split.episodes):
        if episode_key(ep) in have:
            with torch.no_grad():
                new, old = encode_episode(encoder, frames, e, dev), have[episode_key(ep)]
            err = float((new - old).abs().max()) if new.shape == old.shape else float("inf")
            if not err <= tol:
                raise SystemExit(f"--latents-from {source}: episode {ep.path} encoded again differs from "
                                 f"its saved latents by {err:.3g} (expected at most {tol:g}): they are "
                                 "another encoder's; leave --latents-from out to encode them")
            return


def save_grid(path: str, real: torch.Tensor, recon: torch.Tensor, n: int = 8) -> None:
    """Inputs on the top row, reconstructions below (the paper's figure)."""
    n = min(n, real.shape[0])
    rows = [torch.cat(list(real[:n]), dim=2), torch.cat(list(recon[:n]), dim=2)]
    grid = torch.cat(rows, dim=1)
    img = ((grid.clamp(-1, 1) + 1) * 127.5).round().byte().permute(1, 2, 0).numpy()
    Image.fromarray(img).save(path)


def save(path: str, state: dict) -> None:
    tmp = path + ".tmp"
    torch.save(state, tmp)
    os.replace(tmp, path)


def episode_key(ep) -> str:
    """An episode's identity across loads: its directory, resolved."""
    return os.path.realpath(ep.path)


def latch(latents: list, dims) -> list:
    """Each episode's latents with ``dims`` held at their first picture's values, as the
    runtime holds a bundle's ``encoder.latched`` from the task's first tick."""
    if not dims:
        return latents
    d = torch.as_tensor(list(dims))
    out = []
    for z in latents:
        z = z.clone()
        z[:, d] = z[:1, d]
        out.append(z)
    return out


def aligned_latents(saved: dict, split, legacy_order) -> list:
    """The saved latents in ``split.episodes``' order. A latents file lists the episodes it
    encoded (``episodes``, their keys); an older one is in the order of an unfiltered load
    of the same datasets and seed (``legacy_order()``: those episodes), which differs from
    a ``--single-task`` run's."""
    keys = saved.get("episodes")
    if keys is None:
        keys = [episode_key(ep) for ep in legacy_order()]
    if len(keys) != len(saved["latents"]):
        raise SystemExit(f"latents: {len(saved['latents'])} episodes encoded, {len(keys)} listed")
    by_key = dict(zip(keys, saved["latents"]))
    missing = [episode_key(ep) for ep in split.episodes if episode_key(ep) not in by_key]
    if missing:
        raise SystemExit(f"latents: {len(missing)} of this run's episodes were not encoded "
                         f"(e.g. {missing[0]}): --latents-from a run on other datasets?")
    return [by_key[episode_key(ep)] for ep in split.episodes]
