"""A crop of the camera frame through training and export: the numpy copy of the runtime's
preprocessing (armpilot_export.preprocess), and a bundle whose manifest carries the
training pictures' crop and whose raw golden frame `armpilot check` (ARMPILOT_BIN)
replays through the Rust preprocessing."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch

TOOLS = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(TOOLS))

from armpilot_export.export import export_bundle, synthetic_image  # noqa: E402
from armpilot_export.model import ArmPilotNet, Config, init_seeded  # noqa: E402
from armpilot_export.preprocess import accumulate, network_input, taps  # noqa: E402

CROP = (0.0625, 0.275, 0.7625, 0.8417)


def test_on_the_whole_frame_twice_the_size_the_copy_is_the_box_average():
    raw = synthetic_image(64)
    x = network_input(raw, (0.0, 0.0, 1.0, 1.0), 32, (0.5,) * 3, (0.5,) * 3)
    box = raw.astype(np.float64).reshape(32, 2, 32, 2, 3).mean(axis=(1, 3)) / 255.0
    want = ((box - 0.5) / 0.5).transpose(2, 0, 1)[None]
    assert x.shape == (1, 3, 32, 32) and x.dtype == np.float32
    assert np.abs(x - want).max() < 1e-6


def test_taps_cover_the_crop_once_and_each_output_weighs_4096():
    for lo, hi, n, length in ((0.0, 640.0, 128, 640), (40.0, 488.0, 128, 640), (132.0, 404.0, 128, 480),
                              (3.3, 9.1, 16, 12)):  # the last upscales
        ts = taps(lo, hi, n, length)
        assert len(ts) == n
        assert all(sum(w for _, w in t) == 4096 for t in ts)
        cover = np.zeros(length)
        for t in ts:
            for j, w in t:
                cover[j] += w
        inside = cover[int(np.ceil(lo)):int(np.floor(hi))]
        # every whole source pixel inside the crop counts about equally, none outside it
        assert inside.min() > 0.9 * inside.mean() and inside.max() < 1.1 * inside.mean()
        assert cover[:int(np.floor(lo))].sum() == 0 and cover[int(np.ceil(hi)):].sum() == 0


def test_a_crop_averages_only_the_pixels_inside_it():
    raw = np.zeros((480, 640, 3), np.uint8)
    raw[:, :40] = 255  # left of the crop
    raw[:132] = 255  # above it
    acc = accumulate(raw, CROP, 16)
    assert acc.max() == 0  # nothing outside the crop leaks in
    raw[405:] = 255  # below it (the crop ends 0.016 px into row 404): still nothing
    assert accumulate(raw, CROP, 16).max() == 0
    raw[300:310, 200:210] = 255
    assert accumulate(raw, CROP, 16).max() > 0


def export(tmp_path, crop, name):
    cfg = Config(latent_size=16, lstm_cells=16, components=3, conv_channels=(4, 8, 8, 16), crop=crop)
    net = init_seeded(ArmPilotNet(cfg), 2)
    ckpt = tmp_path / f"{name}.pt"
    torch.save({"model": net.state_dict(), "config": asdict(cfg)}, ckpt)
    out = tmp_path / name
    export_bundle(str(out), seed=2, checkpoint=str(ckpt), name=name, verbose=False)
    return out


def test_the_manifest_says_the_training_crop_and_check_replays_the_raw_frame_through_it(tmp_path):
    out = export(tmp_path, CROP, "cropped")
    m = tomllib.loads((out / "manifest.toml").read_text())
    assert m["image"]["crop"] == list(CROP)
    whole = export(tmp_path, (0.0, 0.0, 1.0, 1.0), "whole")
    assert tomllib.loads((whole / "manifest.toml").read_text())["image"]["crop"] == [0.0, 0.0, 1.0, 1.0]
    binary = os.environ.get("ARMPILOT_BIN")
    if not binary:
        pytest.skip("ARMPILOT_BIN not set")
    for b in (out, whole):
        r = subprocess.run([binary, "check", str(b)], capture_output=True, text=True)
        assert r.returncode == 0, r.stdout + r.stderr
    # the raw golden values are the crop's: the same bundle told another crop fails check
    man = out / "manifest.toml"
    man.write_text(man.read_text().replace("crop = [0.0625, 0.275, 0.7625, 0.8417]",
                                           "crop = [0.0, 0.0, 1.0, 1.0]"))
    r = subprocess.run([binary, "check", str(out)], capture_output=True, text=True)
    assert r.returncode != 0 and "raw" in (r.stdout + r.stderr), r.stdout + r.stderr
