"""Start a training run from an exported bundle (``--init-bundle``): its encoder and
controller weights read back from the ONNX files into the PyTorch networks.

A bundle is what a run leaves behind for the robot (``models/default`` is one); its
run directory (``state.pt``, the latents, the datasets) may be long gone. The encoder's
BatchNorms were folded into its convolutions at export, so each comes back as the folded
convolution with an identity BatchNorm (scale 1, shift the folded bias, statistics 0 and
1 - eps): the same function in evaluation mode, which is how the latents and the export
use it. The controller's gate weights were split at export into the latent's share (the
context graph) and the rest (the step graph); they are joined again. The means' scale
(``--mu-scale-us``) is taken out of the head. The generator, the discriminator and the
logvar head are not in a bundle: they stay seeded, so such a run trains the controller
(and may run the joint stage), not the VAE-GAN. With ``--fresh-controller`` only the
encoder is read: the run's controller stays the seeded one, trained from scratch on the
bundle's latent, and it may be another network than the bundle's (``--no-autoregressive``,
``--single-task K``: the paper's ablation rows on one encoder).

Every import is checked: the rebuilt networks must compute what onnxruntime computes from
the bundle's files, on a synthetic picture and a random controller step, to 1e-4 (the
encoder alone with ``--fresh-controller``).
"""

from __future__ import annotations

import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_export.model import ArmPilotNet  # noqa: E402

from .nets import fold_mu_scale  # noqa: E402


def latched_of(bundle: str) -> tuple:
    """The latent dimensions the bundle's runtime holds from the task's first tick (its
    manifest's ``encoder.latched``, format 4; none if it lists none)."""
    import tomllib
    path = os.path.join(bundle, "manifest.toml")
    try:
        with open(path, "rb") as f:
            held = tomllib.load(f).get("encoder", {}).get("latched", [])
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise SystemExit(f"--init-bundle: {path}: cannot read the manifest ({e})")
    if not isinstance(held, list) or not all(isinstance(d, int) for d in held):
        raise SystemExit(f"--init-bundle: {path}: encoder.latched {held!r}: expected a list of latent dimensions")
    return tuple(held)


def crop_of(bundle: str) -> tuple:
    """The crop of the camera frame the bundle's encoder reads (its manifest's
    ``image.crop``; the whole frame if it says none)."""
    import tomllib
    path = os.path.join(bundle, "manifest.toml")
    try:
        with open(path, "rb") as f:
            crop = tomllib.load(f).get("image", {}).get("crop", [0.0, 0.0, 1.0, 1.0])
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise SystemExit(f"--init-bundle: {path}: cannot read the manifest ({e})")
    if not isinstance(crop, list) or len(crop) != 4:
        raise SystemExit(f"--init-bundle: {path}: image.crop {crop!r}: expected [x0, y0, x1, y1]")
    return tuple(float(v) for v in crop)


def _inits(path: str) -> dict:
    import onnx
    from onnx import numpy_helper
    if not os.path.exists(path):
        raise SystemExit(f"--init-bundle: {path}: no such file (expected a bundle written by "
                         "tools/armpilot_export)")
    m = onnx.load(path)
    return {i.name: numpy_helper.to_array(i) for i in m.graph.initializer}


def _by_shape(inits: dict, shape, path: str, what: str) -> list:
    """The initializers of ``shape``, in the file's (graph) order."""
    out = [v for v in inits.values() if tuple(v.shape) == tuple(shape)]
    if not out:
        raise SystemExit(f"--init-bundle: {path} has no {what} of shape {tuple(shape)}: the bundle's "
                         "network differs from these arguments' (--preset, --pose-input, "
                         "--motion-input, --no-autoregressive)")
    return out


def load(net: ArmPilotNet, bundle: str, mu_scale: float, controller: bool = True) -> None:
    """Fill ``net``'s encoder and controller from the bundle directory ``bundle`` (see the
    module docs), then check them against onnxruntime; ``controller=False`` keeps the
    seeded controller ``net`` came with (``--fresh-controller``), whatever its shape."""
    cfg = net.cfg
    enc_path = os.path.join(bundle, "encoder.onnx")
    ctl_path = os.path.join(bundle, "controller.onnx")
    ctx_path = os.path.join(bundle, "context.onnx")
    enc = _inits(enc_path)
    def t(a):
        return torch.from_numpy(np.array(a))
    with torch.no_grad():
        e = net.encoder
        convs = [m for m in e.conv if isinstance(m, torch.nn.Conv2d)]
        bns = [m for m in e.conv if isinstance(m, torch.nn.BatchNorm2d)]
        for i, conv in enumerate(convs):
            w = _by_shape(enc, conv.weight.shape, enc_path, f"conv {i} weight")
            b = _by_shape(enc, (conv.out_channels,), enc_path, f"conv {i} bias")
            # same-shaped layers are told apart by graph order: the i-th conv of this width
            k = sum(1 for c in convs[:i] if c.weight.shape == conv.weight.shape)
            conv.weight.copy_(t(w[k]))
            kb = sum(1 for c in convs[:i] if c.out_channels == conv.out_channels)
            if i == 0:
                conv.bias.copy_(t(b[kb]))
            else:
                bn = bns[i - 1]
                bn.weight.fill_(1.0)
                bn.bias.copy_(t(b[kb]))
                bn.running_mean.zero_()
                bn.running_var.fill_(1.0 - bn.eps)
        e.mean.weight.copy_(t(enc["encoder.mean.weight"]))
        e.mean.bias.copy_(t(enc["encoder.mean.bias"]))
    if not controller:  # the bundle's encoder alone; the controller stays the seeded one
        check(net, bundle, controller=False)
        return
    ctl, ctx = _inits(ctl_path), _inits(ctx_path)
    with torch.no_grad():
        c = net.controller
        n, lat = cfg.lstm_cells, cfg.latent_size
        context = _by_shape(ctx, (lat, cfg.lstm_layers * 4 * n), ctx_path, "latent weight")[0]
        gains = _by_shape(ctl, (4, n), ctl_path, "gate norms")  # gain, shift per layer, in order
        for k, cell in enumerate(c.cells):
            rest = cell.linear.weight.shape[1] - lat
            mats = _by_shape(ctl, (rest, 4 * n), ctl_path, f"layer {k} weight")
            m = mats[sum(1 for cc in c.cells[:k] if cc.linear.weight.shape == cell.linear.weight.shape)]
            w = np.concatenate([context[:, 4 * n * k:4 * n * (k + 1)].T, m.T], axis=1)
            cell.linear.weight.copy_(t(w))
            for g, ln in enumerate(cell.ln_gates):
                ln.weight.copy_(t(gains[2 * k][g]))
                ln.bias.copy_(t(gains[2 * k + 1][g]))
            cell.ln_cell.weight.copy_(t(ctl[f"controller.cells.{k}.ln_cell.weight"]))
            cell.ln_cell.bias.copy_(t(ctl[f"controller.cells.{k}.ln_cell.bias"]))
        c.head.weight.copy_(t(ctl["controller.head.weight"]))
        c.head.bias.copy_(t(ctl["controller.head.bias"]))
    check(net, bundle)
    fold_mu_scale(c, 1.0 / mu_scale)  # the head in the run's scaled units


def check(net: ArmPilotNet, bundle: str, tol: float = 1e-4, controller: bool = True) -> float:
    """The largest difference between ``net`` and onnxruntime on the bundle's files (a
    synthetic picture through the encoder; unless ``controller`` is false, one controller
    step from a random state with the context graph); over ``tol`` is an error naming the
    file."""
    import onnxruntime as ort
    from armpilot_export.export import normalise, state_specs, synthetic_image
    cfg = net.cfg
    net.eval()
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = {f: ort.InferenceSession(os.path.join(bundle, f"{f}.onnx"), opts, providers=["CPUExecutionProvider"])
            for f in (("encoder", "context", "controller") if controller else ("encoder",))}
    img = normalise(synthetic_image(cfg.image_size))
    with torch.no_grad():
        mine = net.encoder(torch.from_numpy(img))[0].numpy()
    theirs = sess["encoder"].run(None, {"image": img})[0]
    err_e = float(np.abs(mine - theirs).max())
    if err_e > tol:
        raise SystemExit(f"--init-bundle: {bundle}/encoder.onnx: the imported encoder differs by {err_e:.2e} "
                         f"(over {tol:g}): not a bundle of this architecture")
    if not controller:
        return err_e
    rng = np.random.default_rng(0)
    feats = rng.normal(0, 1, (1, cfg.feature_size)).astype(np.float32)
    feats[0, cfg.feature_size - cfg.num_joints:] = np.eye(cfg.num_joints)[0]
    specs = state_specs(cfg)
    state = [rng.normal(0, 0.5, (1, size)).astype(np.float32) for _, _, size in specs]
    if cfg.motion_input:
        state[-1][0, -1] = 1.0  # started
    context = sess["context"].run(None, {"features": feats})[0]
    feeds = {"features": feats, "context": context, **{name: s for (name, _, _), s in zip(specs, state)}}
    theirs = sess["controller"].run(None, feeds)
    with torch.no_grad():
        mine = net.controller(torch.from_numpy(feats), *[torch.from_numpy(s) for s in state])
    err_c = max(float(np.abs(a.numpy() - b).max()) for a, b in zip(mine, theirs))
    if err_c > tol:
        raise SystemExit(f"--init-bundle: {bundle}/controller.onnx: the imported controller differs by "
                         f"{err_c:.2e} (over {tol:g}): not a bundle of this architecture")
    return max(err_e, err_c)
