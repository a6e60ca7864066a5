"""The Python reader reads what the Rust recorder wrote, with the same values.

Needs a dataset written by ``armpilot record`` and the binary that wrote it::

    cargo run -- record --sim --task all --episodes 1 --seed 2 --out target/ci-dataset
    ARMPILOT_DATASET=target/ci-dataset ARMPILOT_BIN=target/debug/armpilot \
        python3 tools/tests/test_dataset.py        # or: python -m pytest tools/tests

Only numpy and Pillow (and the standard library) are used.
"""

import json
import math
import os
import subprocess
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_dataset import FLAG_START, Dataset  # noqa: E402

DATASET = os.environ.get("ARMPILOT_DATASET")
BIN = os.environ.get("ARMPILOT_BIN")
KINDS = {"wrap", "plate", "block", "towel", "pliers", "tape-circle", "tape-rect"}


def _need():
    if not DATASET or not BIN:
        try:
            import pytest
        except ImportError:
            raise SystemExit("set ARMPILOT_DATASET and ARMPILOT_BIN (see the docstring)")
        pytest.skip("ARMPILOT_DATASET / ARMPILOT_BIN not set")


def _dump(episode, step):
    out = subprocess.run(
        [BIN, "dataset", "dump", DATASET, "--episode", str(episode), "--step", str(step)],
        check=True, capture_output=True, text=True,
    ).stdout
    return json.loads(out)


def test_metadata_and_every_episode_read():
    _need()
    ds = Dataset(DATASET)
    assert ds.meta["format_version"] == 1
    assert ds.joint_names == ["base", "shoulder", "elbow", "wrist", "wrist_rotate", "gripper"]
    eps = ds.episodes()
    assert eps, "the dataset has episodes"
    h, w = ds.meta["image"]["height"], ds.meta["image"]["width"]
    for ep in eps:
        n = len(ep)
        assert n == ep.meta["steps"] > 0
        assert ep.flags[0] & FLAG_START and not (ep.flags[1:] & FLAG_START).any()
        assert np.all(np.diff(ep.t_s) > 0), "timestamps increase"
        assert np.all(ep.task == ep.meta["task"])
        assert ds.meta["tasks"][ep.meta["task"] - 1] == ep.meta["task_name"]
        for j, jm in enumerate(ds.meta["joints"]):
            assert np.all((ep.pulses[:, j] >= jm["min_us"]) & (ep.pulses[:, j] <= jm["max_us"]))
            assert np.allclose(ep.y[:, j], ds.y_of(j, ep.pulses[:, j]), atol=1e-5)
        imgs = ep.images()
        assert imgs.shape == (n, h, w, 3) and imgs.dtype == np.uint8
        assert imgs.std() > 5, "pictures are not blank"
        if ep.meta["source"].startswith("sim-"):
            # the simulator says where things stood: known kinds, on the table in front
            kinds = [o["kind"] for o in ep.objects]
            assert kinds and set(kinds) <= KINDS, kinds
            assert all(80 < math.hypot(*o["at_mm"]) < 450 for o in ep.objects), ep.objects


def test_values_equal_what_the_rust_side_reads():
    _need()
    ds = Dataset(DATASET)
    for n in ds.episode_numbers()[:3]:
        ep = ds.episode(n)
        for step in (0, len(ep) // 2, len(ep) - 1):
            want = _dump(n, step)
            assert want["step"] == ep.step[step]
            assert abs(want["t_s"] - ep.t_s[step]) < 1e-9
            assert want["task"] == ep.task[step] and want["flags"] == ep.flags[step]
            assert want["pulses"] == ep.pulses[step].tolist()
            assert np.allclose(want["y"], ep.y[step], atol=1e-6)
            img = ep.image(step)
            # Two JPEG decoders (zune-jpeg, libjpeg) may differ by a code value or so.
            assert abs(img.mean() - want["rgb_mean"]) < 1.0
            assert np.abs(img.reshape(-1)[:12].astype(int) - np.array(want["rgb_first"])).max() <= 3


if __name__ == "__main__":
    test_metadata_and_every_episode_read()
    test_values_equal_what_the_rust_side_reads()
    print("ok: the Python reader reads", DATASET, "as the Rust side wrote it")
