"""manifest.toml, the bundle's description: written here, read by src/model/manifest.rs.
The sha256 entries in [files] cover every other file of the bundle."""

from __future__ import annotations

import hashlib
from pathlib import Path

from .config import JOINTS, TASKS, Config
from .contract import (CONTROLLER_FILE, ENCODER_FILE, FORMAT_VERSION, GOLDEN_FILE, IMAGE_MEAN, IMAGE_STD, PULSE,
                       RAW_IMAGE_FILE, ROLLOUT_TASK, state_specs)
from .hoist import CONTEXT_FILE, CONTEXT_NAME, context_size


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def toml_str(s: str) -> str:
    """A TOML basic string: backslashes, quotes and control characters escaped."""
    out = s.replace("\\", "\\\\").replace('"', '\\"')
    return '"' + "".join(c if c >= " " and c != "\x7f" else f"\\u{ord(c):04x}" for c in out) + '"'


def toml_floats(xs) -> str:
    return "[" + ", ".join(repr(float(x)) for x in xs) + "]"


def manifest_text(cfg: Config, info: dict, files: dict, gold, version: int = FORMAT_VERSION) -> str:
    L = []
    L.append("# armpilot model bundle, written by tools/armpilot_export (do not edit by hand:")
    L.append("# the sha256 entries in [files] cover every other file of the bundle).")
    if cfg.latched:  # a runtime reading format 3 would not hold them: it refuses format 4
        version = max(version, 4)
    L.append(f"format_version = {version}")
    L.append("tasks = [" + ", ".join(toml_str(t) for t in TASKS) + "]")
    L.append("")
    L.append("[model]")
    L.append(f"name = {toml_str(info['name'])}")
    L.append(f"version = {toml_str(info['version'])}")
    L.append(f"description = {toml_str(info['description'])}")
    L.append("")
    L.append("[image]")
    L.append(f"width = {cfg.image_size}")
    L.append(f"height = {cfg.image_size}")
    L.append('channel_order = "rgb"')
    L.append('layout = "nchw"')
    L.append(f"mean = {toml_floats(IMAGE_MEAN)}  # value = (pixel/255 - mean)/std")
    L.append(f"std = {toml_floats(IMAGE_STD)}")
    L.append(f"crop = {toml_floats(cfg.crop)}  # fractions x0, y0, x1, y1 of the raw frame (the training pictures')")
    L.append("")
    L.append("[encoder]")
    L.append(f'file = "{ENCODER_FILE}"')
    L.append('input = "image"')
    L.append('output = "mean"')
    L.append(f"latent_size = {cfg.latent_size}")
    if cfg.latched:
        L.append("latched = [" + ", ".join(str(int(d)) for d in cfg.latched) + "]"
                 "  # held at their value on the task's first tick")
    L.append("")
    L.append("[controller]")
    L.append(f'file = "{CONTROLLER_FILE}"')
    L.append('features_input = "features"')
    L.append("features = [" + ", ".join(f'"{b}"' for b in cfg.feature_blocks) + "]")
    if not cfg.autoregressive:
        L.append("autoregressive = false  # every joint from one LSTM step a tick (no prev_joint)")
    L.append('mu = "mu"')
    L.append('sigma = "sigma_raw"')
    L.append('alpha = "alpha_logits"')
    L.append("state = [")
    for i, o, n in state_specs(cfg):
        L.append(f'  {{ input = "{i}", output = "{o}", size = {n} }},')
    L.append("]")
    if version >= 3:
        L.append("")
        L.append("[controller.context]  # run once a tick: the latent's share of the LSTM's input products")
        L.append(f'file = "{CONTEXT_FILE}"')
        L.append(f'output = "{CONTEXT_NAME}"  # also the step graph\'s input, after features')
        L.append(f"size = {context_size(cfg)}")
    L.append("")
    L.append("[mdn]")
    L.append(f"components = {cfg.components}")
    L.append('sigma_activation = "exp"')
    L.append(f"default_bias = {float(info.get('bias', 1.0))!r}")
    L.append("")
    L.append("[control]")
    L.append("rate_hz = 4.0")
    for name in JOINTS:
        off, scale = PULSE[name]
        L.append("")
        L.append("[[joints]]")
        L.append(f'name = "{name}"')
        L.append(f"pulse_offset = {off!r}")
        L.append(f"pulse_scale = {scale!r}")
    L.append("")
    L.append("[files]")
    for fname, h in files.items():
        L.append(f'"{fname}" = "{h}"')
    L.append("")
    L.append("[golden]")
    L.append(f'file = "{GOLDEN_FILE}"')
    L.append(f"tolerance = {gold.tolerance()!r}")
    L.append(f'raw_image = "{RAW_IMAGE_FILE}"  # raw.0.*: this frame through the runtime\'s preprocessing')
    L.append(f"raw_task = {ROLLOUT_TASK}")
    L.append("tensors = [")
    for name, off, shape in gold.tensors:
        L.append(f'  {{ name = "{name}", offset = {off}, shape = [{", ".join(map(str, shape))}] }},')
    L.append("]")
    return "\n".join(L) + "\n"
