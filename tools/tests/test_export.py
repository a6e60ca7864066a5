"""Exporter checks (run by hand: `cd tools && python -m pytest tests`)."""

from __future__ import annotations

import hashlib
import sys
import tomllib
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

TOOLS = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(TOOLS))

from armpilot_export.export import export_bundle  # noqa: E402
from armpilot_export.hoist import open_controller  # noqa: E402
from armpilot_export.model import ArmPilotNet, Config, init_seeded  # noqa: E402

DEFAULT_BUNDLE = TOOLS.parent / "models" / "default"
SEEDED_BUNDLE = TOOLS.parent / "tests" / "fixtures" / "seeded"

# Keys of src/model/manifest.rs (serde deny_unknown_fields): required, optional.
SCHEMA = {
    "": ({"format_version", "model", "image", "encoder", "controller", "mdn", "control",
          "tasks", "joints", "files"}, {"golden"}),
    "model": ({"name", "version"}, {"description"}),
    "image": ({"width", "height", "channel_order", "layout", "mean", "std"}, {"crop"}),
    "encoder": ({"file", "input", "output", "latent_size"}, set()),
    "controller": ({"file", "features_input", "features", "state", "mu", "sigma", "alpha"},
                   {"autoregressive", "context"}),
    "controller.context": ({"file", "output", "size"}, set()),
    "controller.state": ({"input", "output", "size"}, set()),
    "mdn": ({"components", "sigma_activation", "default_bias"}, set()),
    "control": ({"rate_hz"}, set()),
    "joints": ({"name", "pulse_offset", "pulse_scale"}, set()),
    "golden": ({"file", "tolerance", "tensors"}, {"raw_image", "raw_task"}),
    "golden.tensors": ({"name", "offset", "shape"}, set()),
}

# Ops the bundle may use: all are implemented by tract-onnx 0.23 (the runtime's engine).
ALLOWED_OPS = {
    "Conv", "LeakyRelu", "Flatten", "Reshape", "Gemm", "MatMul", "Add", "Mul", "Sigmoid",
    "Tanh", "Concat", "Slice", "Split", "LayerNormalization", "Constant", "Identity",
    "Softmax",  # the keypoint encoder's (--keypoints)
}


def check_keys(table: dict, where: str) -> None:
    required, optional = SCHEMA[where]
    keys = set(table)
    assert required <= keys, f"[{where}] misses {required - keys}"
    assert keys <= required | optional, f"[{where}] has unknown keys {keys - required - optional}"


def expected_golden_names(pose: bool = False, motion: bool = False) -> list[str]:
    st = ["h0", "c0", "h1", "c1", "h2", "c2"] + (["motion"] if motion else [])
    out = [s + "_out" for s in st]
    names = []
    for k in range(2):
        names += [f"encoder.{k}.input", f"encoder.{k}.mean"]
    for k in range(4):
        names += [f"step.{k}.{n}" for n in ["features", *st, "mu", "sigma_raw", "alpha_logits", *out]]
    for t in range(24):
        names += [f"rollout.{t}.{n}" for n in ["features", "mu", "sigma_raw", "alpha_logits"]]
    names += [f"rollout.final.{o}" for o in out]
    names += [f"raw.0.{n}" for n in ["mean"] + (["pose"] if pose else []) + ["mu", "sigma_raw", "alpha_logits"]]
    return names


def io_shapes(values) -> list[tuple[str, list[int]]]:
    return [(v.name, [d.dim_value for d in v.type.tensor_type.shape.dim]) for v in values]


def check_bundle(d: Path, cfg: Config = Config(), version: int = 3, fresh: bool = True) -> dict:
    """Every field, file and golden case of the bundle ``d``; ``fresh``: exported by this
    exporter now (not a committed bundle of an earlier one)."""
    m = tomllib.loads((d / "manifest.toml").read_text())
    check_keys(m, "")
    for t in ["model", "image", "encoder", "controller", "mdn", "control", "golden"]:
        check_keys(m[t], t)
    for s in m["controller"]["state"]:
        check_keys(s, "controller.state")
    for j in m["joints"]:
        check_keys(j, "joints")
    for t in m["golden"]["tensors"]:
        check_keys(t, "golden.tensors")

    assert m["format_version"] == version
    assert ("context" in m["controller"]) == (version >= 3)
    if version >= 3:
        check_keys(m["controller"]["context"], "controller.context")
    assert m["golden"]["raw_image"] in m["files"]
    assert m["tasks"] == ["pick_place", "push_plate", "push_box", "close_pliers", "towel_rub"]
    assert [j["name"] for j in m["joints"]] == ["base", "shoulder", "elbow", "wrist", "wrist_rotate", "gripper"]
    assert m["joints"][-1]["pulse_offset"] == 2400.0 and m["joints"][-1]["pulse_scale"] == -1400.0
    assert m["controller"]["features"] == cfg.feature_blocks
    assert {k: v for k, v in m["mdn"].items() if k != "default_bias"} == \
        {"components": cfg.components, "sigma_activation": "exp"}
    assert 0.0 <= m["mdn"]["default_bias"] <= 10.0

    # hashes cover every other file in the bundle
    assert set(m["files"]) == {p.name for p in d.iterdir() if p.name != "manifest.toml"}
    for name, h in m["files"].items():
        assert hashlib.sha256((d / name).read_bytes()).hexdigest() == h, name

    # ONNX graphs: names, static shapes, no external data, supported ops
    st = m["controller"]["state"]
    enc = onnx.load(str(d / m["encoder"]["file"]))
    ctl = onnx.load(str(d / m["controller"]["file"]))
    cx = m["controller"].get("context")
    ctx = onnx.load(str(d / cx["file"])) if cx else None
    for g in (enc, ctl) + ((ctx,) if ctx else ()):
        onnx.checker.check_model(g)
        assert all(t.data_location != onnx.TensorProto.EXTERNAL for t in g.graph.initializer)
        assert {n.op_type for n in g.graph.node} <= ALLOWED_OPS
        assert [o.version for o in g.opset_import if o.domain in ("", "ai.onnx")] == [17]
    assert io_shapes(enc.graph.input) == [("image", [1, 3, 128, 128])]
    L, F, N, M = cfg.latent_size, cfg.feature_size, cfg.lstm_cells, cfg.components
    assert io_shapes(enc.graph.output) == [("mean", [1, L])]
    sizes = [N] * (2 * cfg.lstm_layers) + ([2 * cfg.num_joints + 1] if cfg.motion_input else [])
    assert [s["size"] for s in st] == sizes
    C = cfg.lstm_layers * 4 * N  # the context: the latent's share of every layer's gates
    hoisted = [("context", [1, C])] if cx else []
    if cx:
        assert cx["size"] == C
        assert io_shapes(ctx.graph.input) == [("features", [1, F])]
        assert io_shapes(ctx.graph.output) == [("context", [1, C])]
    assert io_shapes(ctl.graph.input) == [("features", [1, F])] + hoisted + \
        [(s["input"], [1, n]) for s, n in zip(st, sizes)]
    assert io_shapes(ctl.graph.output) == [(n, [1, M]) for n in ("mu", "sigma_raw", "alpha_logits")] + [
        (s["output"], [1, n]) for s, n in zip(st, sizes)
    ]

    # golden layout: contiguous, in order, filling the file exactly
    gold = np.fromfile(d / m["golden"]["file"], dtype="<f4")
    tensors = m["golden"]["tensors"]
    assert [t["name"] for t in tensors] == expected_golden_names(cfg.pose_input, cfg.motion_input)
    off = 0
    G = {}
    for t in tensors:
        assert t["offset"] == off
        n = int(np.prod(t["shape"]))
        G[t["name"]] = gold[off : off + n].reshape(t["shape"])
        off += n
    assert off == gold.size
    assert all(G[f"encoder.{k}.input"].shape == (1, 3, 128, 128) for k in range(2))

    # replay through onnxruntime
    tol = m["golden"]["tolerance"]
    # relative above 1: the largest latent value of the encoder's cases scales it (bundles
    # exported before that say 1e-4, which is never looser)
    big = max(float(np.abs(v).max()) for k, v in G.items() if k.endswith(".mean"))
    assert tol == pytest.approx(1e-4 * max(1.0, big), rel=1e-6) or (fresh is False and tol == 1e-4)
    es = ort.InferenceSession(str(d / "encoder.onnx"), providers=["CPUExecutionProvider"])
    cs = open_controller(d)  # the context first (format 3), as the runtime runs it
    outs = ["mu", "sigma_raw", "alpha_logits"] + [s["output"] for s in st]
    for k in range(2):
        (mean,) = es.run(None, {"image": G[f"encoder.{k}.input"]})
        np.testing.assert_allclose(mean, G[f"encoder.{k}.mean"], atol=tol, rtol=0)
    for k in range(4):
        feed = {"features": G[f"step.{k}.features"], **{s["input"]: G[f"step.{k}.{s['input']}"] for s in st}}
        for name, v in zip(outs, cs.run(outs, feed)):
            np.testing.assert_allclose(v, G[f"step.{k}.{name}"], atol=tol, rtol=0)
    state = [np.zeros((1, s["size"]), np.float32) for s in st]
    prev = 0.0
    for t in range(24):
        f = G[f"rollout.{t}.features"]
        tick, j = divmod(t, 6)
        latent = G["encoder.0.mean"] if tick < 2 else G["encoder.1.mean"]
        np.testing.assert_array_equal(f[0, :L], latent[0])
        np.testing.assert_array_equal(f[0, L:L + 5], np.eye(5, dtype=np.float32)[1])
        p = L + 5 + (6 if cfg.pose_input else 0)
        if cfg.pose_input:  # a plausible pose, the same for the tick's six steps
            assert np.all((0.5 < f[0, L + 5:p]) & (f[0, L + 5:p] < 1.0))
            np.testing.assert_array_equal(f[0, L + 5:p], G[f"rollout.{tick * 6}.features"][0, L + 5:p])
        if cfg.autoregressive:
            assert f[0, p] == np.float32(prev)
            p += 1
        np.testing.assert_array_equal(f[0, p:], np.eye(6, dtype=np.float32)[j])
        res = cs.run(outs, {"features": f, **{s["input"]: x for s, x in zip(st, state)}})
        for name, v in zip(outs[:3], res[:3]):
            np.testing.assert_allclose(v, G[f"rollout.{t}.{name}"], atol=tol, rtol=0)
        prev = float(G[f"rollout.{t}.mu"][0, np.argmax(G[f"rollout.{t}.alpha_logits"][0])])
        state = res[3:]
    for s, x in zip(st, state):
        np.testing.assert_allclose(x, G[f"rollout.final.{s['output']}"], atol=tol, rtol=0)
    return m


def test_export_seeded(tmp_path):
    res = export_bundle(tmp_path, seed=0, verbose=False)
    assert max(res["encoder"], res["step"], res["rollout"]) < 1e-5
    m = check_bundle(tmp_path)
    assert m["model"]["name"] == "armpilot-default"
    assert m["mdn"]["default_bias"] == 1.0
    total = sum(p.stat().st_size for p in tmp_path.iterdir())
    assert total < 15 * 1024 * 1024
    # the untrained demo model stays near home: mu in model units ~0.75 (pulse ~1500 us)
    gold = np.fromfile(tmp_path / "golden.bin", dtype="<f4")
    for t in m["golden"]["tensors"]:
        if t["name"].startswith("rollout.") and t["name"].endswith(".mu"):
            mu = gold[t["offset"] : t["offset"] + 50]
            assert 0.5 < mu.min() and mu.max() < 1.0


def test_format_2_is_still_written_and_computes_what_format_3_does(tmp_path):
    """``format_version=2``: one step graph, no context (for runtimes before format 3); the
    same network, so its golden vectors match format 3's to float rounding, and both pass
    `armpilot check` (with ARMPILOT_BIN)."""
    import os
    import subprocess

    v3, v2 = tmp_path / "v3", tmp_path / "v2"
    export_bundle(v3, seed=0, verbose=False)
    export_bundle(v2, seed=0, verbose=False, format_version=2)
    check_bundle(v2, version=2)
    assert not (v2 / "context.onnx").exists()
    assert (v2 / "encoder.onnx").read_bytes() == (v3 / "encoder.onnx").read_bytes()
    g2, g3 = (np.fromfile(d / "golden.bin", dtype="<f4") for d in (v2, v3))
    t2, t3 = (tomllib.loads((d / "manifest.toml").read_text())["golden"]["tensors"] for d in (v2, v3))
    assert t2 == t3
    np.testing.assert_allclose(g2, g3, atol=2e-6, rtol=0)
    binary = os.environ.get("ARMPILOT_BIN")
    if binary:
        for d in (v2, v3):
            r = subprocess.run([binary, "check", str(d)], capture_output=True, text=True)
            assert r.returncode == 0, r.stdout + r.stderr


def test_export_checkpoint(tmp_path):
    net = init_seeded(ArmPilotNet(Config()), seed=7)
    ckpt = tmp_path / "net.pt"
    torch.save({"state_dict": net.state_dict()}, ckpt)
    out = tmp_path / "bundle"
    export_bundle(out, seed=0, checkpoint=str(ckpt), name="ckpt-test", verbose=False, bias=2.5)
    m = check_bundle(out)
    assert m["model"]["name"] == "ckpt-test" and "net.pt" in m["model"]["description"]
    assert m["mdn"]["default_bias"] == 2.5
    with pytest.raises(SystemExit, match="bias 11"):
        export_bundle(tmp_path / "b11", seed=0, checkpoint=str(ckpt), verbose=False, bias=11.0)
    assert not (tmp_path / "b11").exists(), "refused before anything is written"
    # the exported controller computes the checkpoint's network, not the seed-0 one
    cs = open_controller(out)
    feats = np.random.default_rng(3).standard_normal((1, 268)).astype(np.float32)
    state = [np.zeros((1, 100), np.float32)] * 6
    names = [s["input"] for s in m["controller"]["state"]]
    mu = cs.run(["mu"], {"features": feats, **dict(zip(names, state))})[0]
    with torch.no_grad():
        ref = net.controller(torch.from_numpy(feats), *(torch.from_numpy(s) for s in state))[0].numpy()
    np.testing.assert_allclose(mu, ref, atol=1e-5, rtol=0)


def test_export_of_an_encoder_with_large_latents_checks_relative_to_them(tmp_path):
    # An encoder whose latents reach tens (a VAE-GAN trained with --where-weight can):
    # float32 rounding grows with them, so the golden tolerance and the torch/onnxruntime
    # parity limit are relative above 1; the bundle still replays in check_bundle.
    net = init_seeded(ArmPilotNet(Config()), seed=7)
    with torch.no_grad():
        net.encoder.mean.weight.mul_(60.0)
        net.encoder.mean.bias.mul_(60.0)
    ckpt = tmp_path / "big.pt"
    torch.save({"state_dict": net.state_dict()}, ckpt)
    out = tmp_path / "bundle"
    res = export_bundle(out, seed=0, checkpoint=str(ckpt), verbose=False)
    m = check_bundle(out)
    assert m["golden"]["tolerance"] > 1e-3, "the latents are tens: the tolerance with them"
    # float32 rounding at this scale is past the absolute 1e-5: the case needs the rule
    assert max(res["encoder"], res["step"], res["rollout"]) > 1e-5


def test_committed_bundles():
    """The shipped, trained default (its network's options read from its manifest: a pose
    block, a last-motion state) and the seeded test bundle."""
    m = tomllib.loads((DEFAULT_BUNDLE / "manifest.toml").read_text())
    trained = Config(pose_input="pose" in m["controller"]["features"],
                     motion_input=any(s["input"] == "motion" for s in m["controller"]["state"]))
    assert trained.pose_input and trained.motion_input
    check_bundle(DEFAULT_BUNDLE, trained, fresh=False)
    check_bundle(SEEDED_BUNDLE, fresh=False)


def test_install_refuses_a_head_whose_samples_overflow(tmp_path):
    """Issue 13 §1: weights giving sigma_raw = 100 in the MDN head, with golden vectors
    consistent with them, pass `check` (the vectors replay) but must not become
    current: install's warm-up samples every joint and refuses the non-finite sample."""
    import os
    import subprocess

    binary = os.environ.get("ARMPILOT_BIN")
    if not binary:
        pytest.skip("ARMPILOT_BIN not set")
    cfg = Config()
    net = init_seeded(ArmPilotNet(cfg), 0)
    m = cfg.components
    with torch.no_grad():
        net.controller.head.bias[m:2 * m] = 100.0
    from dataclasses import asdict
    ckpt = tmp_path / "sigma100.pt"
    torch.save({"model": net.state_dict(), "config": asdict(cfg)}, ckpt)
    bundle = tmp_path / "sigma100"
    export_bundle(str(bundle), seed=0, checkpoint=str(ckpt), name="sigma100", version="1.0.0",
                  description="sigma_raw 100")
    r = subprocess.run([binary, "check", str(bundle)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    config = TOOLS.parent / "board" / "sim.toml"
    store = tmp_path / "store"
    r = subprocess.run([binary, "install", "--config", str(config), "--store", str(store), str(bundle)],
                       capture_output=True, text=True)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "warm-up" in r.stderr and "sampled value is inf" in r.stderr, r.stderr
    assert not (store / "current").exists()


def test_export_not_autoregressive(tmp_path):
    """The paper's "no autoregressive" ablation keeps the per-joint call: no prev_joint
    block, `autoregressive = false` in the manifest, the LSTM state advanced at joint 0 and
    held at the tick's other joints, each joint's mixture its own; the golden vectors replay
    and `armpilot check` (with ARMPILOT_BIN) accepts the bundle."""
    import os
    import subprocess
    from dataclasses import asdict

    cfg = Config(latent_size=32, lstm_cells=32, components=5, conv_channels=(4, 8, 8, 16), pose_input=True,
                 pose_residual=True, motion_input=True, pose_center=0.75, pose_gain=10.0,
                 autoregressive=False)
    net = init_seeded(ArmPilotNet(cfg), 1)
    ckpt = tmp_path / "noar.pt"
    torch.save({"model": net.state_dict(), "config": asdict(cfg)}, ckpt)
    out = tmp_path / "bundle"
    export_bundle(str(out), seed=1, checkpoint=str(ckpt), name="noar", verbose=False)
    m = check_bundle(out, cfg)
    assert m["controller"]["features"] == ["latent", "task", "pose", "joint_index"]
    assert tomllib.loads((out / "manifest.toml").read_text())["controller"]["autoregressive"] is False
    # one tick through the exported graph: the state moves at joint 0 only, mixtures differ
    ctl = open_controller(out)
    names = [o.name for o in ctl.step.get_outputs()]
    state = {i.name: np.zeros(i.shape, np.float32) for i in ctl.step.get_inputs()
             if i.name not in ("features", "context")}
    base = np.random.default_rng(0).standard_normal((1, cfg.feature_size - cfg.num_joints)).astype(np.float32)
    mus, states = [], []
    for j in range(cfg.num_joints):
        feats = np.concatenate([base, np.eye(cfg.num_joints, dtype=np.float32)[j:j + 1]], axis=1)
        outs = dict(zip(names, ctl.run(names, {"features": feats, **state})))
        state = {k: outs[k + "_out"] for k in state}
        mus.append(outs["mu"])
        states.append(state["h0"].copy())
    assert np.abs(states[0]).sum() > 0
    assert all(np.array_equal(states[0], s) for s in states[1:])
    assert all(not np.allclose(mus[0], mu) for mu in mus[1:])
    binary = os.environ.get("ARMPILOT_BIN")
    if binary:
        r = subprocess.run([binary, "check", str(out)], capture_output=True, text=True)
        assert r.returncode == 0, r.stdout + r.stderr
        # a prev_joint block contradicts autoregressive = false: refused, naming the field
        man = out / "manifest.toml"
        text = man.read_text()
        man.write_text(text.replace('"pose", "joint_index"]', '"pose", "prev_joint", "joint_index"]'))
        r = subprocess.run([binary, "check", str(out)], capture_output=True, text=True)
        assert r.returncode != 0 and "controller.autoregressive" in r.stdout + r.stderr, r.stdout + r.stderr


@pytest.mark.parametrize("residual,motion", [(False, False), (True, False), (True, True)],
                         ids=["absolute", "residual", "residual-motion"])
def test_export_with_a_pose_block(tmp_path, residual, motion):
    """A controller taking the arm's pose (its means absolute, or offsets from the pose
    that the graph adds back; with ``motion``, the pose conditioned and the last tick's
    motion derived in the graph from a state tensor of its own): the manifest lists the
    block after the task, the golden vectors replay, and `armpilot check` (with
    ARMPILOT_BIN) accepts it — and refuses the same manifest with the pose and prev_joint
    blocks swapped (the raw case's own pose)."""
    import os
    import subprocess
    from dataclasses import asdict

    cfg = Config(latent_size=32, lstm_cells=32, components=5, conv_channels=(4, 8, 8, 16), pose_input=True,
                 pose_residual=residual, motion_input=motion, pose_center=0.75 if motion else 0.0,
                 pose_gain=10.0 if motion else 1.0)
    net = init_seeded(ArmPilotNet(cfg), 1)
    ckpt = tmp_path / "pose.pt"
    torch.save({"model": net.state_dict(), "config": asdict(cfg)}, ckpt)
    out = tmp_path / "bundle"
    export_bundle(str(out), seed=1, checkpoint=str(ckpt), name="pose", verbose=False)
    m = check_bundle(out, cfg)
    assert m["controller"]["features"] == ["latent", "task", "pose", "prev_joint", "joint_index"]
    binary = os.environ.get("ARMPILOT_BIN")
    if binary:
        r = subprocess.run([binary, "check", str(out)], capture_output=True, text=True)
        assert r.returncode == 0, r.stdout + r.stderr
        man = out / "manifest.toml"
        text = man.read_text()
        order = '"pose", "prev_joint"'
        assert order in text
        man.write_text(text.replace(order, '"prev_joint", "pose"'))
        r = subprocess.run([binary, "check", str(out)], capture_output=True, text=True)
        assert r.returncode != 0 and "raw image" in r.stdout + r.stderr, r.stdout + r.stderr
