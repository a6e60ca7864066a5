"""The bundle contract both sides read: file names, the image normalisation, the joints'
pulse mapping, the golden rollout's size, and the controller's state tensors in graph order.
The Rust side reads them through src/model/manifest.rs; tests/test_export.py checks the
manifest's keys against it.
"""

from __future__ import annotations

import numpy as np

from .config import JOINTS, Config

OPSET = 17
IMAGE_MEAN = (0.5, 0.5, 0.5)
IMAGE_STD = (0.5, 0.5, 0.5)
GOLDEN_TOLERANCE = 1e-4  # relative above 1: times the largest latent value (Golden.tolerance)
PARITY_LIMIT = 1e-5  # torch vs onnxruntime, checked at export time (relative above 1, as the golden tolerance)
ROLLOUT_TICKS = 4
ROLLOUT_TASK = 1
STEP_CASES = 4
# model value y -> servo pulse: pulse = offset + scale * y (roboinstruct-2 conventions)
PULSE = {name: (0.0, 2000.0) for name in JOINTS}
PULSE["gripper"] = (2400.0, -1400.0)

ENCODER_FILE = "encoder.onnx"
CONTROLLER_FILE = "controller.onnx"
GOLDEN_FILE = "golden.bin"
RAW_IMAGE_FILE = "golden_raw.png"  # format 2: an 8-bit frame checked through our preprocessing
RAW_SCALE = 2  # the raw frame is RAW_SCALE x the network input: an exact box average
FORMAT_VERSION = 3  # 3: the context graph (hoist.py); 2: one step graph, still written on request
MANIFEST_FILE = "manifest.toml"


def state_specs(cfg: Config) -> list[tuple[str, str, int]]:
    """(input, output, size) of each controller state tensor, in graph order: h and c of
    every layer, then (``motion_input``) the motion state."""
    out = []
    for k in range(cfg.lstm_layers):
        out += [(f"h{k}", f"h{k}_out", cfg.lstm_cells), (f"c{k}", f"c{k}_out", cfg.lstm_cells)]
    if cfg.motion_input:
        out.append(("motion", "motion_out", cfg.motion_state_size))
    return out


def state_names(cfg: Config) -> list[tuple[str, str]]:
    """(input, output) names of the controller state, in graph order."""
    return [(i, o) for i, o, _ in state_specs(cfg)]


def zero_states(cfg: Config) -> list[np.ndarray]:
    return [np.zeros((1, n), np.float32) for _, _, n in state_specs(cfg)]
