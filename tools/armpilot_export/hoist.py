"""Bundle format 3: the latent's share of the LSTM's input products, once a tick.

A tick runs the controller once per joint (six steps) with the same latent, task and pose;
only the previous joint's value and the joint one-hot change. In the one-step graph of
format 2 every step multiplies the whole feature vector by every layer's gate weights,
and the latent is 256 of its ~270 values: most of a step's arithmetic, and most of the
weights a step reads (1.2 of 2.3 MB: out of a core's cache, so read from memory six times
a tick). Format 3 splits it:

- ``context.onnx``: ``features`` -> ``context`` (1, layers x 4 x cells): the latent block
  times its columns of each layer's gate weights. The runtime runs it once a tick, on the
  features with the per-step blocks (``prev_joint``, ``joint_index``) zeroed — so a
  context graph that read them would fail the golden replay.
- ``controller.onnx``: ``features``, ``context``, state -> as before; it multiplies only
  the features' other columns and the recurrent state, and adds the context.

The arithmetic is the same up to float rounding (checked against torch's unsplit step at
export, and by the golden vectors in the runtime).
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch
from torch import nn

from .model import Config, Controller

CONTEXT_FILE = "context.onnx"
CONTEXT_NAME = "context"  # the context graph's output and the step graph's input


def context_size(cfg: Config) -> int:
    return cfg.lstm_layers * 4 * cfg.lstm_cells


def per_step_mask(blocks: list[str], latent: int, tasks: int, joints: int) -> np.ndarray:
    """(1, F) ones, zero on the feature blocks that change between a tick's steps."""
    sizes = {"latent": latent, "task": tasks, "pose": joints, "prev_joint": 1, "joint_index": joints}
    mask = np.ones((1, sum(sizes[b] for b in blocks)), np.float32)
    at = 0
    for b in blocks:
        if b in ("prev_joint", "joint_index"):
            mask[0, at:at + sizes[b]] = 0.0
        at += sizes[b]
    return mask


class ContextGraph(nn.Module):
    """``features`` -> ``context`` (exported as context.onnx)."""

    def __init__(self, controller: Controller):
        super().__init__()
        self.controller = controller

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.controller.context(features)


class HoistedStep(nn.Module):
    """``features, context, *state`` -> the step's outputs (exported as controller.onnx)."""

    def __init__(self, controller: Controller):
        super().__init__()
        self.controller = controller

    def forward(self, features: torch.Tensor, context: torch.Tensor, *state: torch.Tensor):
        return self.controller.step(features, state, context)


class OrtController:
    """The bundle's controller as the runtime calls it, on onnxruntime: ``run(outputs,
    feeds)`` with the format-2 feeds (features and state); with a context session, the
    context is computed from the masked features first."""

    def __init__(self, step, context=None, mask: np.ndarray | None = None,
                 features: str = "features", output: str = CONTEXT_NAME):
        self.step, self.context, self.mask = step, context, mask
        self.features, self.output = features, output

    def run(self, outputs, feeds):
        if self.context is not None:
            feeds = dict(feeds)
            (ctx,) = self.context.run([self.output], {self.features: feeds[self.features] * self.mask})
            feeds[self.output] = ctx
        return self.step.run(outputs, feeds)


def cfg_mask(cfg: Config) -> np.ndarray:
    return per_step_mask(cfg.feature_blocks, cfg.latent_size, cfg.num_tasks, cfg.num_joints)


def open_controller(bundle: str | Path) -> OrtController:
    """A bundle's controller (format 2 or 3) on onnxruntime, one thread, from its manifest
    (one features input, as this exporter writes it)."""
    bundle = Path(bundle)
    m = tomllib.loads((bundle / "manifest.toml").read_text())
    c = m["controller"]
    if not isinstance(c["features_input"], str):
        raise ValueError(f"{bundle / 'manifest.toml'}: controller.features_input is a list of "
                         "per-block inputs; open_controller takes the one-tensor form this exporter writes")
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1

    def session(f):
        return ort.InferenceSession(str(bundle / f), so, providers=["CPUExecutionProvider"])

    x = c.get("context")
    if x is None:
        return OrtController(session(c["file"]), features=c["features_input"])
    mask = per_step_mask(c["features"], m["encoder"]["latent_size"], len(m["tasks"]), len(m["joints"]))
    return OrtController(session(c["file"]), session(x["file"]), mask, c["features_input"], x["output"])
