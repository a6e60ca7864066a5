"""Read armpilot datasets (``armpilot record``) with numpy and Pillow only.

The format is described in ``docs/dataset.md``::

    ds = Dataset("demos")
    ds.meta["tasks"]                  # task names in one-hot order
    for ep in ds.episodes():
        ep.meta["task"], ep.meta["outcome"]
        ep.t_s, ep.task, ep.flags      # (N,) arrays
        ep.pulses, ep.y                # (N, J) arrays, joints in ds.joint_names order
        img = ep.image(0)              # (H, W, 3) uint8, the network's view before normalisation
        imgs = ep.images()             # (N, H, W, 3) uint8
"""

import io
import json
import os

import numpy as np
from PIL import Image

FORMAT = "armpilot-dataset"
FORMAT_VERSION = 1

FLAG_START = 1
FLAG_SUCCESS = 2
FLAG_FAILURE = 4


class DatasetError(Exception):
    """A dataset that cannot be read; the message names the file."""


class Episode:
    """One finished episode: its metadata, its steps as numpy arrays, its frames."""

    def __init__(self, dataset, path):
        self.path = path
        with open(os.path.join(path, "episode.json")) as f:
            self.meta = json.load(f)
        csv = os.path.join(path, "steps.csv")
        with open(csv) as f:
            header = f.readline().strip().split(",")
        want = ["step", "t_s", "task", "flags", "frame_offset", "frame_len"]
        want += ["pulse_" + j for j in dataset.joint_names]
        want += ["y_" + j for j in dataset.joint_names]
        if header != want:
            raise DatasetError(f"{csv}: header {header} is not {want}")
        rows = np.loadtxt(csv, delimiter=",", skiprows=1, ndmin=2, dtype=np.float64)
        if rows.shape[0] != self.meta["steps"]:
            raise DatasetError(f"{csv}: {rows.shape[0]} rows, episode.json says {self.meta['steps']}")
        nj = len(dataset.joint_names)
        self.step = rows[:, 0].astype(np.int64)
        self.t_s = rows[:, 1]
        self.task = rows[:, 2].astype(np.int64)
        self.flags = rows[:, 3].astype(np.int64)
        self.frame_offset = rows[:, 4].astype(np.int64)
        self.frame_len = rows[:, 5].astype(np.int64)
        self.pulses = rows[:, 6:6 + nj].astype(np.int64)
        self.y = rows[:, 6 + nj:6 + 2 * nj].astype(np.float32)
        with open(os.path.join(path, "frames.mjpg"), "rb") as f:
            self._frames = f.read()
        self._size = (dataset.meta["image"]["width"], dataset.meta["image"]["height"])

    def __len__(self):
        return len(self.step)

    @property
    def objects(self):
        """Where each object, then each tape mark, stood at the episode's start: dicts with
        ``kind`` (``wrap``, ``plate``, ``block``, ``towel``, ``pliers``, ``tape-circle``,
        ``tape-rect``), ``at_mm`` [x, y] in the arm's frame and ``yaw_deg``. The simulator's
        episodes only; [] for the robot's and for datasets recorded before the field."""
        return self.meta.get("objects", [])

    def jpeg(self, i):
        a = int(self.frame_offset[i])
        return self._frames[a:a + int(self.frame_len[i])]

    def image(self, i):
        """Step ``i``'s picture, (H, W, 3) uint8 RGB."""
        img = Image.open(io.BytesIO(self.jpeg(i))).convert("RGB")
        if img.size != self._size:
            raise DatasetError(f"{self.path}: step {i}: image {img.size}, expected {self._size}")
        return np.asarray(img, dtype=np.uint8)

    def images(self):
        """Every step's picture, (N, H, W, 3) uint8."""
        return np.stack([self.image(i) for i in range(len(self))])


class Dataset:
    """A dataset directory: ``meta`` (dataset.json) and its finished episodes."""

    def __init__(self, path):
        self.path = path
        meta_path = os.path.join(path, "dataset.json")
        try:
            with open(meta_path) as f:
                self.meta = json.load(f)
        except (OSError, ValueError) as e:
            raise DatasetError(f"{meta_path}: {e}") from e
        if self.meta.get("format") != FORMAT or self.meta.get("format_version") != FORMAT_VERSION:
            raise DatasetError(
                f"{meta_path}: format {self.meta.get('format')!r} version "
                f"{self.meta.get('format_version')!r}; this reader reads {FORMAT!r} version {FORMAT_VERSION}"
            )
        self.joint_names = [j["name"] for j in self.meta["joints"]]

    def episode_numbers(self):
        d = os.path.join(self.path, "episodes")
        if not os.path.isdir(d):
            return []
        return sorted(int(n) for n in os.listdir(d) if len(n) == 6 and n.isdigit())

    def episode(self, n):
        return Episode(self, os.path.join(self.path, "episodes", f"{n:06d}"))

    def episodes(self):
        return [self.episode(n) for n in self.episode_numbers()]

    def y_of(self, j, pulse):
        """Model value of joint ``j`` for ``pulse`` (the dataset's mapping)."""
        m = self.meta["joints"][j]
        return (np.asarray(pulse, dtype=np.float64) - m["pulse_offset"]) / m["pulse_scale"]
