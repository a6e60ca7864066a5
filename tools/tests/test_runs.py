"""The trainer's whole runs on a dataset the Rust recorder wrote (the `dataset` fixture in
conftest.py): a run resumes where it stopped and ends with a bundle `armpilot check` accepts;
runs started from a bundle, with a future loss, not autoregressive, with a joint stage, and
the --no-vaegan ablation.
"""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_export.model import ArmPilotNet, Config, init_seeded  # noqa: E402
from armpilot_train.nets import fold_mu_scale  # noqa: E402
from armpilot_train.args import PRESETS  # noqa: E402
from armpilot_train.train import main  # noqa: E402

BIN = os.environ.get("ARMPILOT_BIN")
TINY = Config(conv_channels=tuple(PRESETS["tiny"]["conv"]))


def test_a_run_resumes_and_exports_a_bundle_that_checks(dataset, tmp_path):
    out = str(tmp_path / "run")
    args = ["--data", dataset, "--out", out, "--preset", "tiny", "--threads", "1", "--armpilot", BIN]
    with pytest.raises(SystemExit) as e:
        main(args + ["--stop-after", "latents"])
    assert e.value.code == 0
    assert os.path.exists(os.path.join(out, "latents.pt"))
    assert not os.path.exists(os.path.join(out, "bundle"))
    main(args + ["--resume"])
    hist = json.load(open(os.path.join(out, "history.json")))
    assert hist["stage"] == "export"
    assert [h["epoch"] for h in hist["history"] if h["stage"] == "controller"] == [1, 2]
    assert set(hist["seconds"]) >= {"vaegan", "latents", "controller"}
    assert os.path.exists(os.path.join(out, "recon", "vaegan_001.png"))
    r = subprocess.run([BIN, "check", os.path.join(out, "bundle")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    manifest = open(os.path.join(out, "bundle", "manifest.toml")).read()
    assert "trained on 3 episodes of demos" in manifest
    # the run exported as it stands (export_run): the same controller, another bias
    from armpilot_train import export_run
    again = str(tmp_path / "again")
    export_run.main([out, again, "--bias", "3", "--armpilot", BIN])
    again_manifest = open(os.path.join(again, "manifest.toml")).read()
    assert "default_bias = 3.0" in again_manifest and "at controller epoch 2" in again_manifest
    # what the bundle was trained on, in its own words (quotes and a line break survive TOML)
    said = str(tmp_path / "said")
    export_run.main([out, said, "--model-version", "1.2.3", "--armpilot", BIN,
                     "--description", 'trained on "3" sets\nT1 4 %'])
    r = subprocess.run([BIN, "check", said], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    import tomllib
    info = tomllib.loads(open(os.path.join(said, "manifest.toml")).read())["model"]
    assert info["version"] == "1.2.3" and info["description"] == 'trained on "3" sets\nT1 4 %'
    for f in ("encoder.onnx", "controller.onnx", "context.onnx"):
        assert open(os.path.join(out, "bundle", f), "rb").read() == open(os.path.join(again, f), "rb").read()


def first_bundle(dataset, tmp_path):
    """The model arguments of a tiny run with the pose and motion inputs, and its bundle."""
    model = ["--preset", "tiny", "--threads", "1", "--pose-input", "--pose-residual", "--mu-scale-us",
             "40", "--pose-gain", "10", "--motion-input", "--val", "0.34", "--armpilot", BIN]
    first = str(tmp_path / "first")
    main(["--data", dataset, "--out", first] + model)
    return model, os.path.join(first, "bundle")


def test_a_run_starts_from_a_bundle_and_its_export_computes_what_the_bundle_did(dataset, tmp_path):
    import onnxruntime as ort
    from armpilot_train import from_bundle
    model, src = first_bundle(dataset, tmp_path)
    # the imported networks compute what onnxruntime computes from the files
    net = init_seeded(ArmPilotNet(Config(conv_channels=TINY.conv_channels, pose_input=True, pose_residual=True,
                                         pose_center=0.75, pose_gain=10.0, motion_input=True)), 7)
    from_bundle.load(net, src, 40 / 2000)
    fold_mu_scale(net.controller, 40 / 2000)
    assert from_bundle.check(net, src) < 1e-4
    # a run from it: no controller epochs, so its bundle is the same function
    out = str(tmp_path / "from")
    main(["--data", dataset, "--out", out, "--init-bundle", src, "--ctl-epochs", "0"] + model)
    st = torch.load(os.path.join(out, "state.pt"), weights_only=False)["run"]
    assert st["init_bundle"] == os.path.abspath(src) and "vaegan" not in st["seconds"]
    new = os.path.join(out, "bundle")
    r = subprocess.run([BIN, "check", new], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    img = np.random.default_rng(1).uniform(-1, 1, (1, 3, 128, 128)).astype(np.float32)
    a, b = (ort.InferenceSession(os.path.join(d, "encoder.onnx"), opts).run(None, {"image": img})[0]
            for d in (src, new))
    assert np.abs(a - b).max() < 1e-4
    # a second run from it reuses the first's latents (the same encoder), episode by episode
    reuse = str(tmp_path / "reuse")
    main(["--data", dataset, "--out", reuse, "--init-bundle", src, "--ctl-epochs", "0",
          "--latents-from", os.path.join(out, "latents.pt")] + model)
    a, b = (torch.load(os.path.join(d, "latents.pt"), weights_only=False) for d in (out, reuse))
    assert a["episodes"] == b["episodes"] and all(torch.equal(x, y) for x, y in zip(a["latents"], b["latents"]))
    run = torch.load(os.path.join(reuse, "state.pt"), weights_only=False)["run"]
    assert run["latents_reused"] == len(a["episodes"]) and "latents_reused" not in st
    # a bundle of another architecture is refused, naming the file
    with pytest.raises(SystemExit) as e:
        main(["--data", dataset, "--out", str(tmp_path / "bad"), "--init-bundle", src, "--preset", "tiny",
              "--pose-input", "--pose-residual", "--threads", "1"])
    assert "controller.onnx" in str(e.value) and "--motion-input" in str(e.value)
    with pytest.raises(SystemExit) as e:
        main(["--data", dataset, "--out", str(tmp_path / "none"), "--init-bundle", str(tmp_path / "nope")]
             + model)
    assert "nope/encoder.onnx: no such file" in str(e.value)


def test_a_fresh_controller_keeps_only_the_bundles_encoder(dataset, tmp_path):
    model, src = first_bundle(dataset, tmp_path)
    out = str(tmp_path / "fresh")
    main(["--data", dataset, "--out", out, "--init-bundle", src, "--fresh-controller", "--ctl-epochs", "0",
          "--seed", "5"] + model)
    final = torch.load(os.path.join(out, "final.pt"), weights_only=False)["model"]
    bundled = torch.load(os.path.join(os.path.dirname(src), "final.pt"), weights_only=False)["model"]
    seeded = init_seeded(ArmPilotNet(Config(conv_channels=TINY.conv_channels, pose_input=True, pose_residual=True,
                                            pose_center=0.75, pose_gain=10.0, motion_input=True)), 5).state_dict()
    ctl = [k for k in final if k.startswith("controller.")]
    enc = ["encoder.conv.0.weight", "encoder.mean.weight", "encoder.mean.bias"]
    assert ctl and all(k in final for k in enc)
    # the controller is the seeded one of --seed 5, not the bundle's; the encoder the bundle's
    assert all(torch.allclose(final[k], seeded[k], atol=1e-6) for k in ctl)
    assert not all(torch.allclose(final[k], bundled[k], atol=1e-3) for k in ctl)
    assert all(torch.allclose(final[k], bundled[k], atol=1e-6) for k in enc)
    assert "the controller trained from scratch" in open(os.path.join(out, "bundle", "manifest.toml")).read()
    r = subprocess.run([BIN, "check", os.path.join(out, "bundle")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    # another network than the bundle's (the paper's ablations on one encoder): a controller
    # without the autoregression, one epoch, on the same encoder
    nar = str(tmp_path / "fresh-nar")
    main(["--data", dataset, "--out", nar, "--init-bundle", src, "--fresh-controller", "--ctl-epochs", "1",
          "--no-autoregressive"] + model)
    final = torch.load(os.path.join(nar, "final.pt"), weights_only=False)["model"]
    assert all(torch.allclose(final[k], bundled[k], atol=1e-6) for k in enc)
    assert final["controller.cells.0.linear.weight"].shape != bundled["controller.cells.0.linear.weight"].shape
    assert "autoregressive = false" in open(os.path.join(nar, "bundle", "manifest.toml")).read()
    r = subprocess.run([BIN, "check", os.path.join(nar, "bundle")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    for extra, said in ((["--distill-weight", "2"], "--distill-weight"), ([], "--init-bundle DIR")):
        args = ["--data", dataset, "--out", str(tmp_path / "no"), "--fresh-controller"] + extra + model
        if extra:
            args += ["--init-bundle", src]
        with pytest.raises(SystemExit) as e:
            main(args)
        assert "--fresh-controller" in str(e.value) and said in str(e.value)


def test_the_joint_stage_from_a_bundle_trains_its_encoder_on_the_controllers_loss(dataset, tmp_path):
    import onnxruntime as ort
    model, src = first_bundle(dataset, tmp_path)
    out = str(tmp_path / "joint")
    main(["--data", dataset, "--out", out, "--init-bundle", src, "--ctl-epochs", "0", "--joint-epochs", "1",
          "--joint-batch", "2", "--joint-lr", "1e-4", "--joint-encoder-lr", "1e-3"] + model)
    hist = json.load(open(os.path.join(out, "history.json")))
    joint = [h for h in hist["history"] if h["stage"] == "joint"]
    # the bundle carries no generator or discriminator: no VAE-GAN losses beside
    assert len(joint) == 1 and "feature_mse" not in joint[0] and math.isfinite(joint[0]["val_nll"])
    manifest = open(os.path.join(out, "bundle", "manifest.toml")).read()
    assert "from the bundle" in manifest and "1 joint epochs" in manifest
    # the folded BatchNorms keep the statistics from_bundle gave them (a batch's would be
    # another network)
    final = torch.load(os.path.join(out, "final.pt"), weights_only=False)["model"]
    bns = [k for k in final if k.startswith("encoder.") and k.endswith("running_mean")]
    assert bns and all(float(final[k].abs().max()) == 0.0 for k in bns)
    for k in bns:
        var = final[k.replace("running_mean", "running_var")]
        assert torch.allclose(var, torch.full_like(var, 1.0 - 1e-5))
    # and the encoder did learn: another function of the same picture
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    img = np.random.default_rng(2).uniform(-1, 1, (1, 3, 128, 128)).astype(np.float32)
    a, b = (ort.InferenceSession(os.path.join(d, "encoder.onnx"), opts).run(None, {"image": img})[0]
            for d in (src, os.path.join(out, "bundle")))
    assert np.abs(a - b).max() > 1e-4


def test_distillation_keeps_a_fine_tuned_controller_near_its_start(dataset, tmp_path):
    from armpilot_export.hoist import open_controller
    model, src = first_bundle(dataset, tmp_path)
    args = ["--data", dataset, "--init-bundle", src, "--ctl-epochs", "3", "--optimizer", "adam",
            "--lr", "0.01"] + model
    free, kept = str(tmp_path / "free"), str(tmp_path / "kept")
    main(args + ["--out", free])
    main(args + ["--out", kept, "--distill-weight", "50"])
    assert os.path.exists(os.path.join(kept, "teacher.pt")) and not os.path.exists(os.path.join(free, "teacher.pt"))
    ctl = {k: open_controller(d) for k, d in (("start", src), ("free", os.path.join(free, "bundle")),
                                                ("kept", os.path.join(kept, "bundle")))}
    m = ctl["start"]
    rng = np.random.default_rng(3)
    feeds = []
    for _ in range(8):
        f = (rng.standard_normal((1, TINY.feature_size + 6)) * 0.5).astype(np.float32)
        f[0, -6:] = np.eye(6, dtype=np.float32)[rng.integers(6)]
        feeds.append(f)
    names = ["h0", "c0", "h1", "c1", "h2", "c2"]
    state = {n: np.zeros((1, TINY.lstm_cells), np.float32) for n in names}
    state["motion"] = np.zeros((1, 13), np.float32)

    def means(c):  # each step's mixture mean (the softmax in numpy)
        out = []
        for f in feeds:
            mu, al = c.run(["mu", "alpha_logits"], {"features": f, **state})
            w = np.exp(al - al.max())
            out.append(float((w * mu).sum() / w.sum()))
        return np.array(out)
    base = means(m)
    d_free, d_kept = (float(np.abs(means(ctl[k]) - base).mean()) for k in ("free", "kept"))
    assert d_kept < 0.5 * d_free, (d_kept, d_free)
    with pytest.raises(SystemExit) as e:
        main(args + ["--out", str(tmp_path / "bad"), "--distill-weight", "-1"])
    assert "--distill-weight" in str(e.value)


def test_a_run_with_a_future_loss_trains_it_and_resumes_only_with_the_same_ticks(dataset, tmp_path):
    out = str(tmp_path / "run")
    args = ["--data", dataset, "--out", out, "--preset", "tiny", "--threads", "1", "--pose-input",
            "--pose-residual", "--stop-after", "controller"]
    with pytest.raises(SystemExit) as e:
        main(args + ["--future-ticks", "2,4", "--val", "0.34"])
    assert e.value.code == 0
    s = torch.load(os.path.join(out, "state.pt"), weights_only=False)
    assert s["run"]["future_ticks"] == [2, 4] and "aux" in s and "opt_a" in s
    errs = [h["val_future_error_us"] for h in s["run"]["history"] if h["stage"] == "controller"]
    assert len(errs) == 2 and all(math.isfinite(e) and e > 0 for e in errs)
    assert s["aux"]["lin.weight"].shape == (2 * TINY.num_joints, TINY.lstm_layers * TINY.lstm_cells)
    assert all(v["step"] > 0 for v in s["opt_a"]["state"].values())  # it was optimised
    with pytest.raises(SystemExit) as e:
        main(args + ["--future-ticks", "2", "--val", "0.34", "--resume", "--ctl-epochs", "3"])
    assert "--future-ticks 2,4, not 2" in str(e.value)


def test_a_run_not_autoregressive_trains_and_exports_a_bundle_that_checks(dataset, tmp_path):
    out = str(tmp_path / "run")
    main(["--data", dataset, "--out", out, "--preset", "tiny", "--threads", "1", "--armpilot", BIN,
          "--no-autoregressive", "--pose-input", "--pose-residual", "--motion-input", "--pose-gain", "10",
          "--future-ticks", "2", "--val", "0.34", "--keyframe-weight", "3"])
    hist = json.load(open(os.path.join(out, "history.json")))
    ctl = [h for h in hist["history"] if h["stage"] == "controller"]
    assert len(ctl) == 2 and all(math.isfinite(h["val_nll"]) for h in ctl)
    assert torch.load(os.path.join(out, "state.pt"), weights_only=False)["run"]["keyframe_weight"] == 3
    manifest = open(os.path.join(out, "bundle", "manifest.toml")).read()
    assert "autoregressive = false" in manifest
    assert 'features = ["latent", "task", "pose", "joint_index"]' in manifest
    r = subprocess.run([BIN, "check", os.path.join(out, "bundle")], capture_output=True, text=True)
    assert r.returncode == 0 and "not autoregressive" in r.stdout, r.stdout + r.stderr


def test_export_run_refuses_what_is_not_a_run(tmp_path):
    from armpilot_train import export_run
    with pytest.raises(SystemExit) as e:
        export_run.main([str(tmp_path), str(tmp_path / "b")])
    assert "state.pt: no such file" in str(e.value)
    torch.save({"model": {}}, tmp_path / "state.pt")
    with pytest.raises(SystemExit) as e:
        export_run.main([str(tmp_path), str(tmp_path / "b")])
    assert "not a trainer state" in str(e.value)
    assert not (tmp_path / "b").exists()


def test_the_joint_stage_and_no_vaegan_runs_train_resume_and_export(dataset, tmp_path):
    base = ["--data", dataset, "--preset", "tiny", "--threads", "1", "--armpilot", BIN, "--val", "0.34"]
    # the full network with one joint epoch after its controller
    out = str(tmp_path / "joint")
    main(base + ["--out", out, "--joint-epochs", "1", "--joint-batch", "2", "--joint-lr", "1e-4",
                 "--joint-encoder-lr", "2e-5"])
    s = torch.load(os.path.join(out, "state.pt"), weights_only=False)
    assert s["opt_c"]["param_groups"][0]["lr"] == 1e-4 and s["opt_e"]["param_groups"][0]["lr"] == 2e-5
    # the joint stage starts its optimisers afresh: the controller's moments count its one step
    # (2 training windows, 2 a step), not the controller stage's
    assert {float(v["step"]) for v in s["opt_c"]["state"].values()} == {1.0}
    hist = json.load(open(os.path.join(out, "history.json")))
    stages = [h["stage"] for h in hist["history"]]
    assert "vaegan" in stages and stages.count("controller") == 2 and stages.count("joint") == 1
    assert hist["joint_epoch"] == 1 and "joint" in hist["seconds"]
    assert "1 joint epochs" in open(os.path.join(out, "bundle", "manifest.toml")).read()
    # the ablation: no VAE-GAN stage, no latents, the joint stage alone; stopped and resumed
    out = str(tmp_path / "novae")
    args = base + ["--out", out, "--no-vaegan", "--joint-epochs", "2", "--joint-batch", "2"]
    with pytest.raises(SystemExit):
        main(args + ["--stop-after", "joint", "--joint-epochs", "1"])
    s = torch.load(os.path.join(out, "state.pt"), weights_only=False)
    assert s["run"]["joint_epoch"] == 1 and s["run"]["no_vaegan"]
    assert not os.path.exists(os.path.join(out, "latents.pt"))
    # exported as it stands, mid-run: the bundle says how far the ablation had gone
    from armpilot_train import export_run
    mid = str(tmp_path / "mid")
    export_run.main([out, mid, "--armpilot", BIN])
    assert "novae at controller epoch 0, joint epoch 1, no VAE-GAN" in \
        open(os.path.join(mid, "manifest.toml")).read()
    main(args + ["--resume"])  # --joint-epochs 2: the second epoch, then the export
    hist = json.load(open(os.path.join(out, "history.json")))
    assert [(h["stage"], h["epoch"]) for h in hist["history"]] == [("joint", 1), ("joint", 2)]
    assert all(math.isfinite(h["val_nll"]) for h in hist["history"])
    # stopped and resumed, it trained what one run of two epochs does: the same weights
    whole = str(tmp_path / "whole")
    main(base + ["--out", whole, "--no-vaegan", "--joint-epochs", "2", "--joint-batch", "2"])
    resumed, straight = (torch.load(os.path.join(d, "state.pt"), weights_only=False)["model"] for d in (out, whole))
    assert resumed.keys() == straight.keys() and all(torch.equal(resumed[k], straight[k]) for k in resumed)
    manifest = open(os.path.join(out, "bundle", "manifest.toml")).read()
    assert "no VAE-GAN" in manifest and "2 joint epochs" in manifest
    r = subprocess.run([BIN, "check", os.path.join(out, "bundle")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    # refused: resuming it as a VAE-GAN run, or starting it from another run's encoder
    with pytest.raises(SystemExit) as e:
        main(base + ["--out", out, "--resume", "--joint-epochs", "3"])
    assert "--no-vaegan run" in str(e.value)
    with pytest.raises(SystemExit) as e:
        main(base + ["--out", str(tmp_path / "x"), "--no-vaegan", "--init-from", os.path.join(out, "state.pt")])
    assert "--init-from" in str(e.value)
