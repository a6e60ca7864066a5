"""Export the encoder and the one-step controller to ONNX, with golden vectors and manifest.

    python -m armpilot_export --out ../tests/fixtures/seeded --seed 0     # seeded test bundle
    python -m armpilot_export --out ../models/mine --checkpoint net.pt    # trained weights

See tools/README.md for the bundle and golden-vector format.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from PIL import Image
import torch

from .hoist import CONTEXT_FILE, CONTEXT_NAME, ContextGraph, HoistedStep, OrtController, cfg_mask, context_size
from .model import ArmPilotNet, Config, EncoderMean, init_seeded
from .preprocess import network_input
from .contract import (CONTROLLER_FILE, ENCODER_FILE, FORMAT_VERSION, GOLDEN_FILE, GOLDEN_TOLERANCE,
                       IMAGE_MEAN, IMAGE_STD, MANIFEST_FILE, OPSET, PARITY_LIMIT, RAW_IMAGE_FILE, RAW_SCALE,
                       ROLLOUT_TASK, ROLLOUT_TICKS, STEP_CASES, state_names, state_specs, zero_states)
from .manifest import manifest_text, sha256

# --------------------------------------------------------------------------- model


def load_checkpoint(net: ArmPilotNet, path: str) -> None:
    """Load a trainer's state_dict: ArmPilotNet keys (encoder.*, controller.*, optionally
    generator.*), possibly wrapped as {"state_dict": ...} or {"model": ...}."""
    sd = torch.load(path, map_location="cpu", weights_only=True)
    for wrap in ("state_dict", "model"):
        if isinstance(sd, dict) and wrap in sd and isinstance(sd[wrap], dict):
            sd = sd[wrap]
    if not isinstance(sd, dict):
        raise SystemExit(f"{path}: not a state_dict")
    for part in ("encoder", "controller", "generator"):
        sub = {k[len(part) + 1 :]: v for k, v in sd.items() if k.startswith(part + ".")}
        if not sub:
            if part == "generator":
                continue
            raise SystemExit(f"{path}: no '{part}.*' keys (expected an ArmPilotNet state_dict)")
        getattr(net, part).load_state_dict(sub, strict=True)
    other = sorted({k.split(".")[0] for k in sd} - {"encoder", "controller", "generator", "config"})
    if other:
        print(f"note: ignoring checkpoint entries {other}", file=sys.stderr)


def checkpoint_config(path: str | None) -> Config:
    """The network sizes a trainer saved with its checkpoint (``{"config": {...}}``), or
    the default sizes."""
    if not path:
        return Config()
    sd = torch.load(path, map_location="cpu", weights_only=True)
    c = sd.get("config") if isinstance(sd, dict) else None
    if not isinstance(c, dict):
        return Config()
    return config_of(c)


def config_of(c: dict) -> Config:
    """A Config from the dict a trainer saved (``asdict``; lists back to tuples)."""
    return Config(**{k: tuple(v) if isinstance(v, list) else v for k, v in c.items()})


def build_net(seed: int, checkpoint: str | None) -> ArmPilotNet:
    net = init_seeded(ArmPilotNet(checkpoint_config(checkpoint)), seed)
    if checkpoint:
        load_checkpoint(net, checkpoint)
    return net.eval()


def export_onnx(module: torch.nn.Module, args: tuple, path: Path, inputs, outputs) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            module,
            args,
            str(path),
            dynamo=False,
            export_params=True,
            opset_version=OPSET,
            do_constant_folding=True,
            input_names=list(inputs),
            output_names=list(outputs),
        )
    model = onnx.load(str(path))
    onnx.checker.check_model(model)
    for t in model.graph.initializer:
        if t.data_location == onnx.TensorProto.EXTERNAL:
            raise RuntimeError(f"{path}: initializer {t.name} uses external data")
    got_in = [i.name for i in model.graph.input]
    got_out = [o.name for o in model.graph.output]
    if got_in != list(inputs) or got_out != list(outputs):
        raise RuntimeError(f"{path}: graph io {got_in} -> {got_out}, wanted {inputs} -> {outputs}")
    for v in list(model.graph.input) + list(model.graph.output):
        dims = v.type.tensor_type.shape.dim
        if any(not d.HasField("dim_value") for d in dims):
            raise RuntimeError(f"{path}: {v.name} has a dynamic dimension")


# --------------------------------------------------------------------------- inputs


def normalise(pixels_u8: np.ndarray) -> np.ndarray:
    """[H, W, 3] uint8 RGB -> [1, 3, H, W] float32, value = (pixel/255 - mean)/std."""
    x = pixels_u8.astype(np.float32) / np.float32(255.0)
    x = (x - np.asarray(IMAGE_MEAN, np.float32)) / np.asarray(IMAGE_STD, np.float32)
    return np.ascontiguousarray(x.transpose(2, 0, 1)[None], dtype=np.float32)


def synthetic_image(size: int) -> np.ndarray:
    """A smooth test scene as 8-bit RGB: colour gradients, a disc and a rectangle."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float64) / (size - 1)
    r = x
    g = y
    b = 0.5 + 0.4 * np.sin(2 * np.pi * np.hypot(x - 0.5, y - 0.5) * 2)
    img = np.stack([r, g, b], axis=-1)
    disc = np.hypot(x - 0.3, y - 0.65) < 0.15
    img[disc] = (0.9, 0.25, 0.1)
    rect = (x > 0.6) & (x < 0.85) & (y > 0.15) & (y < 0.4)
    img[rect] = (0.1, 0.3, 0.8)
    return np.clip(np.round(img * 255), 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- golden


class Golden:
    def __init__(self) -> None:
        self.tensors: list[tuple[str, int, tuple[int, ...]]] = []
        self.chunks: list[np.ndarray] = []
        self.offset = 0

    def add(self, name: str, a: np.ndarray) -> None:
        a = np.ascontiguousarray(a, dtype="<f4")
        self.tensors.append((name, self.offset, tuple(a.shape)))
        self.chunks.append(a.reshape(-1))
        self.offset += a.size

    def bytes(self) -> bytes:
        return b"".join(c.tobytes() for c in self.chunks)

    def tolerance(self) -> float:
        """The manifest's ``golden.tolerance``: ``GOLDEN_TOLERANCE`` relative above 1, times
        the largest absolute latent value of the encoder's cases — float32's rounding grows
        with the values (an encoder trained with ``--where-weight`` has latents of tens),
        and a wrong channel order or crop moves a latent by its spread, far more."""
        big = max((float(np.abs(c).max()) for (name, _, _), c in zip(self.tensors, self.chunks)
                   if name.endswith(".mean") and c.size), default=1.0)
        return GOLDEN_TOLERANCE * max(1.0, big)


def ort_session(path: Path) -> ort.InferenceSession:
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def max_err(a, b) -> float:
    """Largest difference, relative to the reference where it exceeds 1 (trained weights
    give logits of tens, where fp32 reorderings differ by more than 1e-5 absolute)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))))


def rollout_pose(cfg: Config, tick: int) -> np.ndarray:
    """The pose block of rollout tick ``tick``: a plausible arm pose (model units, about
    1,200-1,800 us) that changes from tick to tick."""
    j = np.arange(cfg.num_joints, dtype=np.float32)
    return (0.75 + 0.1 * np.sin(0.7 * j + 0.9 * tick)).astype(np.float32)[None]


def make_golden(net: ArmPilotNet, enc: ort.InferenceSession, ctl: OrtController, seed: int):
    cfg = net.cfg
    rng = np.random.default_rng(seed + 1000)
    gold = Golden()
    # "rollout" compares each step with torch fed the same (onnxruntime) state; "rollout_free"
    # lets torch carry its own state through all 24 steps (drift, checked against tolerance).
    errs = {"encoder": 0.0, "step": 0.0, "rollout": 0.0, "rollout_free": 0.0}
    sn = state_names(cfg)
    out_names = ["mu", "sigma_raw", "alpha_logits"] + [o for _, o in sn]

    def torch_step(features, state):
        with torch.no_grad():
            outs = net.controller(torch.from_numpy(features), *(torch.from_numpy(s) for s in state))
        return [o.numpy() for o in outs]

    # encoder cases
    images = [
        normalise(synthetic_image(cfg.image_size)),
        rng.uniform(-1.0, 1.0, (1, 3, cfg.image_size, cfg.image_size)).astype(np.float32),
    ]
    means = []
    for k, img in enumerate(images):
        (mean,) = enc.run(["mean"], {"image": img})
        with torch.no_grad():
            ref = net.encoder(torch.from_numpy(img))[0].numpy()
        errs["encoder"] = max(errs["encoder"], max_err(mean, ref))
        gold.add(f"encoder.{k}.input", img)
        gold.add(f"encoder.{k}.mean", mean)
        means.append(mean)

    # single steps with random features and state
    for k in range(STEP_CASES):
        feats = (rng.standard_normal((1, cfg.feature_size)) * 0.5).astype(np.float32)
        state = [(rng.standard_normal((1, n)) * 0.5).astype(np.float32) for _, _, n in state_specs(cfg)]
        outs = ctl.run(out_names, {"features": feats, **{i: s for (i, _), s in zip(sn, state)}})
        for o, r in zip(outs, torch_step(feats, state)):
            errs["step"] = max(errs["step"], max_err(o, r))
        gold.add(f"step.{k}.features", feats)
        for (i, _), s in zip(sn, state):
            gold.add(f"step.{k}.{i}", s)
        for name, o in zip(out_names, outs):
            gold.add(f"step.{k}.{name}", o)

    # rollout: 4 ticks x 6 joints, state carried, prev_joint = mu of the top alpha logit
    state = zero_states(cfg)
    tstate = [s.copy() for s in state]
    prev = 0.0
    min_gap = float("inf")
    nj = cfg.num_joints
    for t in range(ROLLOUT_TICKS * nj):
        tick, j = divmod(t, nj)
        latent = means[0] if tick < ROLLOUT_TICKS // 2 else means[1]
        task = np.zeros((1, cfg.num_tasks), np.float32)
        task[0, ROLLOUT_TASK] = 1.0
        joint = np.zeros((1, nj), np.float32)
        joint[0, j] = 1.0
        blocks = [latent, task] + ([rollout_pose(cfg, tick)] if cfg.pose_input else [])
        prev_block = [np.float32([[prev]])] if cfg.autoregressive else []
        feats = np.concatenate(blocks + prev_block + [joint], axis=1).astype(np.float32)
        outs = ctl.run(out_names, {"features": feats, **{i: s for (i, _), s in zip(sn, state)}})
        for o, r in zip(outs, torch_step(feats, state)):
            errs["rollout"] = max(errs["rollout"], max_err(o, r))
        touts = torch_step(feats, tstate)
        for o, r in zip(outs, touts):
            errs["rollout_free"] = max(errs["rollout_free"], max_err(o, r))
        mu, sigma_raw, alpha = outs[:3]
        gold.add(f"rollout.{t}.features", feats)
        gold.add(f"rollout.{t}.mu", mu)
        gold.add(f"rollout.{t}.sigma_raw", sigma_raw)
        gold.add(f"rollout.{t}.alpha_logits", alpha)
        top2 = np.sort(alpha[0])[-2:]
        min_gap = min(min_gap, float(top2[1] - top2[0]))
        prev = float(mu[0, int(np.argmax(alpha[0]))])
        state, tstate = list(outs[3:]), list(touts[3:])
    for (_, o), s in zip(sn, state):
        gold.add(f"rollout.final.{o}", s)

    # raw: an 8-bit RGB frame (RAW_IMAGE_FILE, RAW_SCALE x the input size) through the
    # manifest's preprocessing — the crop (cfg.crop, the training pictures'), area average
    # (the runtime's fixed-point arithmetic, preprocess.py; with the whole frame an exact
    # box of RAW_SCALE^2 pixels), channel order, mean/std, layout — then the encoder, then
    # the first controller step of task ROLLOUT_TASK from a zero state with the features
    # in the manifest's order. The runtime redoes all of it with its own code (`check`).
    raw = synthetic_image(cfg.image_size * RAW_SCALE)
    img = network_input(raw, cfg.crop, cfg.image_size, IMAGE_MEAN, IMAGE_STD)
    (mean,) = enc.run(["mean"], {"image": img})
    task = np.zeros((1, cfg.num_tasks), np.float32)
    task[0, ROLLOUT_TASK] = 1.0
    joint = np.zeros((1, nj), np.float32)
    joint[0, 0] = 1.0
    # the pose block (if any) gets a non-zero pose of its own (raw.0.pose), so that a
    # manifest swapping `pose` and `prev_joint` (zero in a first step) fails `check`
    pose = np.linspace(-0.4, 0.6, nj, dtype=np.float32)[None] if cfg.pose_input else None
    blocks = [mean, task] + ([pose] if cfg.pose_input else [])
    prev_block = [np.float32([[0.0]])] if cfg.autoregressive else []
    feats = np.concatenate(blocks + prev_block + [joint], axis=1).astype(np.float32)
    zero = zero_states(cfg)
    outs = ctl.run(out_names, {"features": feats, **{i: s for (i, _), s in zip(sn, zero)}})
    gold.add("raw.0.mean", mean)
    if cfg.pose_input:
        gold.add("raw.0.pose", pose)
    for name, o in zip(["mu", "sigma_raw", "alpha_logits"], outs[:3]):
        gold.add(f"raw.0.{name}", o)
    return gold, errs, min_gap, raw


# --------------------------------------------------------------------------- main


def export_bundle(
    out: str | os.PathLike,
    seed: int = 0,
    checkpoint: str | None = None,
    name: str = "armpilot-default",
    version: str = "0.1.0",
    description: str | None = None,
    verbose: bool = True,
    bias: float = 1.0,
    format_version: int = FORMAT_VERSION,
) -> dict:
    """Write encoder.onnx, controller.onnx, (format 3) context.onnx, golden.bin and
    manifest.toml into `out`. ``bias`` is the manifest's ``[mdn] default_bias`` (the paper's
    b the runtime samples with); ``format_version`` 2 writes the one-graph controller.
    Returns the max torch-vs-onnxruntime errors and the smallest top-2 alpha-logit gap."""
    if not 0.0 <= bias <= 10.0:
        raise SystemExit(f"bias {bias}: expected 0..=10 (the runtime's range for b)")
    if format_version not in (2, 3):
        raise SystemExit(f"format_version {format_version}: expected 2 or 3")
    torch.set_num_threads(max(1, min(4, os.cpu_count() or 1)))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    net = build_net(seed, checkpoint)
    cfg = net.cfg
    if cfg.latched and format_version < 3:
        raise SystemExit(f"format_version {format_version}: the checkpoint's latent holds latched "
                         "dimensions, which need format 4 (written for it): leave --format-version out")
    if description is None:
        description = (
            f"trained weights from {Path(checkpoint).name}"
            if checkpoint
            else f"seeded untrained weights (seed {seed}); for tests and the simulator demo"
        )

    image = torch.zeros(1, 3, cfg.image_size, cfg.image_size)
    export_onnx(EncoderMean(net.encoder).eval(), (image,), out / ENCODER_FILE, ["image"], ["mean"])
    sn = state_names(cfg)
    feats = torch.zeros(1, cfg.feature_size)
    state = tuple(torch.from_numpy(z) for z in zero_states(cfg))
    outputs = ["mu", "sigma_raw", "alpha_logits"] + [o for _, o in sn]
    if format_version >= 3:
        export_onnx(ContextGraph(net.controller).eval(), (feats,), out / CONTEXT_FILE, ["features"], [CONTEXT_NAME])
        ctx = torch.zeros(1, context_size(cfg))
        export_onnx(HoistedStep(net.controller).eval(), (feats, ctx, *state), out / CONTROLLER_FILE,
                    ["features", CONTEXT_NAME] + [i for i, _ in sn], outputs)
        ctl = OrtController(ort_session(out / CONTROLLER_FILE), ort_session(out / CONTEXT_FILE), cfg_mask(cfg))
    else:
        (out / CONTEXT_FILE).unlink(missing_ok=True)
        export_onnx(net.controller, (feats, *state), out / CONTROLLER_FILE,
                    ["features"] + [i for i, _ in sn], outputs)
        ctl = OrtController(ort_session(out / CONTROLLER_FILE))

    gold, errs, min_gap, raw = make_golden(net, ort_session(out / ENCODER_FILE), ctl, seed)
    (out / GOLDEN_FILE).write_bytes(gold.bytes())
    Image.fromarray(raw).save(out / RAW_IMAGE_FILE, optimize=True)

    listed = (ENCODER_FILE, CONTROLLER_FILE) + ((CONTEXT_FILE,) if format_version >= 3 else ()) + \
        (GOLDEN_FILE, RAW_IMAGE_FILE)
    files = {f: sha256(out / f) for f in listed}
    info = {"name": name, "version": version, "description": description, "bias": bias}
    (out / MANIFEST_FILE).write_text(manifest_text(cfg, info, files, gold, format_version))

    if verbose:
        print("max |torch - onnxruntime|:")
        for k, v in errs.items():
            print(f"  {k:12s} {v:.3e}")
        print(f"smallest top-2 alpha_logits gap in the rollout: {min_gap:.3e}")
        for f in listed + (MANIFEST_FILE,):
            print(f"  {out / f}: {(out / f).stat().st_size} bytes")
    # relative above 1, as the golden tolerance: float32's rounding grows with the latent
    scale = gold.tolerance() / GOLDEN_TOLERANCE
    worst, limit = max(errs["encoder"], errs["step"], errs["rollout"]), PARITY_LIMIT * scale
    if worst >= limit:
        raise SystemExit(f"torch and onnxruntime disagree: max abs error {worst:.3e} >= {limit:.3e} "
                         f"({PARITY_LIMIT} times the largest latent value {scale:.3g}, at least 1)")
    if errs["rollout_free"] >= gold.tolerance():
        raise SystemExit(f"free-running rollout drifts by {errs['rollout_free']:.3e} >= {gold.tolerance():.3e}")
    if min_gap < 2 * gold.tolerance():
        print(
            f"warning: rollout top-2 alpha_logits gap {min_gap:.2e} is close to the golden "
            "tolerance; a runtime that recomputes prev_joint may pick another component",
            file=sys.stderr,
        )
    return {**errs, "min_alpha_gap": min_gap}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m armpilot_export", description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, help="bundle directory to write")
    p.add_argument("--seed", type=int, default=0, help="seed of the untrained weights and golden inputs")
    p.add_argument("--checkpoint", help="ArmPilotNet state_dict saved by a trainer (torch.save)")
    p.add_argument("--name", default="armpilot-default", help="[model].name")
    p.add_argument("--model-version", default="0.1.0", help="[model].version")
    p.add_argument("--description", help="[model].description")
    p.add_argument("--bias", type=float, default=1.0, help="[mdn].default_bias: the paper's b, 0..=10")
    p.add_argument("--format-version", type=int, default=FORMAT_VERSION, choices=(2, 3),
                   help="3: the latent's share of the LSTM hoisted into context.onnx, run once a "
                        "tick; 2: one step graph (for runtimes before format 3)")
    a = p.parse_args(argv)
    export_bundle(a.out, a.seed, a.checkpoint, a.name, a.model_version, a.description, bias=a.bias,
                  format_version=a.format_version)


if __name__ == "__main__":
    main()
