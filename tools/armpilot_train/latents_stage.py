"""The latents stage of a run (stage 2, ``train.py``): every picture of every episode
through the trained encoder (its mean), saved as ``latents.pt`` beside the checkpoint.

With ``--init-bundle`` and ``--latents-from`` the episodes another run of the same encoder
already encoded are taken from its file (one of them encoded again and compared:
``util.check_reused``), and only the rest are encoded; with ``--places-from`` the reused
file must be of the same fold, at any gain (``places.reuse`` rescales it). The file names
its episodes and the places it holds, so :func:`load` gives the controller stage the
latents in the split's order, with the bundle's latched dimensions held at each episode's
first picture (``util.latch``), as the runtime holds them.
"""

from __future__ import annotations

import os
import time

import torch

from . import data, places
from .util import Progress, aligned_latents, check_reused, encode_episode, episode_key, latch, save


def run(a, st: dict, net, split, frames, path: str, dev) -> None:
    """Encode ``split``'s episodes into ``path`` (reusing ``--latents-from``'s where the run
    says so); the stage's seconds into ``st``."""
    t0 = time.time()
    net.eval()
    lat = []
    have = {}  # from --latents-from with --init-bundle: the same encoder, other --data
    if st.get("latents_reuse") and os.path.exists(path):
        saved = torch.load(path, weights_only=False)
        if "places" in st:
            saved = places.reuse(saved, st["places"], a.latents_from)
        elif saved.get("places"):
            raise SystemExit(f"--latents-from {a.latents_from}: its latents hold object places "
                             "(--places-from), this run's encoder does not")
        have = dict(zip(saved.get("episodes", []), saved["latents"]))
        check_reused(net.encoder, frames, split, have, a.latents_from, dev)
    bar = Progress("latents episodes", len(split.episodes))
    with torch.no_grad():
        for e, ep in enumerate(split.episodes):
            if episode_key(ep) in have:
                lat.append(have[episode_key(ep)])
                st["latents_reused"] = st.get("latents_reused", 0) + 1
                continue
            lat.append(encode_episode(net.encoder, frames, e, dev))
            bar.show(e + 1, "")
    save(path, {"latents": lat, "episodes": [episode_key(ep) for ep in split.episodes],
                "places": {k: st["places"][k] for k in ("dims", "gain")} if "places" in st else None})
    st["seconds"]["latents"] = time.time() - t0


def load(a, split, path: str, latched) -> list | None:
    """The latents at ``path`` in ``split.episodes``' order, ``latched`` held; ``None``
    when the run has none (``--no-vaegan``: the joint stage encodes as it goes)."""
    if not os.path.exists(path):
        return None
    latents = aligned_latents(torch.load(path, weights_only=False), split, lambda: data.load(
        a.data, a.rate, a.offsets, a.val, a.seed, horizons=a.horizons).episodes)
    return latch(latents, latched)
