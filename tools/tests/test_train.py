"""The trainer: its sequence controller is the exported one, each loss goes down over a few
steps, a run resumes where it stopped, and it ends with a bundle `armpilot check` accepts.

The dataset is written by the Rust recorder: set ARMPILOT_BIN to the armpilot binary
(CI: target/debug/armpilot); without it the tests that need a dataset are skipped.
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
from armpilot_export.model import ArmPilotNet, Config, Encoder, init_seeded  # noqa: E402
from armpilot_train import data  # noqa: E402
from armpilot_train.nets import Discriminator, FutureHead, SeqController, fold_mu_scale, kl_loss, mdn_nll  # noqa: E402
from armpilot_train.batches import futures_batch, latent_spread  # noqa: E402
from armpilot_train.args import PRESETS  # noqa: E402
from armpilot_train.train import batch_of, main  # noqa: E402

BIN = os.environ.get("ARMPILOT_BIN")
TINY = Config(conv_channels=tuple(PRESETS["tiny"]["conv"]))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    if not BIN:
        pytest.skip("ARMPILOT_BIN not set")
    d = tmp_path_factory.mktemp("ds") / "demos"
    subprocess.run([BIN, "record", "--sim", "--task", "4", "--episodes", "3", "--seed", "5",
                    "--out", str(d)], check=True, capture_output=True)
    return str(d)


@pytest.mark.parametrize("cfg", [TINY, Config(conv_channels=TINY.conv_channels, pose_input=True,
                                                pose_residual=True)], ids=["paper", "pose-residual"])
def test_the_sequence_controller_is_the_step_controller(cfg):
    torch.manual_seed(0)
    net = init_seeded(ArmPilotNet(cfg), 3).eval()
    feats = torch.randn(2, 7, cfg.feature_size)
    mu, sr, al = SeqController(net.controller)(feats)
    for b in range(2):
        state = net.controller.zero_state(1)
        for t in range(7):
            out = net.controller(feats[b:b + 1, t], *state)
            state = list(out[3:])
            for got, want in zip((mu, sr, al), out[:3]):
                assert torch.allclose(got[b, t], want[0], atol=1e-5)


def test_the_sequence_controller_is_the_step_controller_not_autoregressive():
    """Not autoregressive: the sequence form runs one LSTM step a tick on [latent | task |
    pose]; the exported step, called per joint with the joint one-hot appended, gives every
    joint's mixture of that tick (the state moving at joint 0 only)."""
    cfg = Config(conv_channels=TINY.conv_channels, pose_input=True, pose_residual=True, motion_input=True,
                 pose_center=0.75, pose_gain=10.0, autoregressive=False)
    torch.manual_seed(0)
    net = init_seeded(ArmPilotNet(cfg), 3).eval()
    nj, ticks = cfg.num_joints, 4
    tick_feats = torch.randn(1, ticks, cfg.feature_size - nj) * 0.5
    mu, sr, al = SeqController(net.controller)(tick_feats)
    assert mu.shape == (1, ticks * nj, cfg.components)
    state = net.controller.zero_state(1)
    for t in range(ticks):
        for j in range(nj):
            f = torch.cat([tick_feats[:, t], torch.eye(nj)[j:j + 1]], dim=1)
            out = net.controller(f, *state)
            state = list(out[3:])
            for got, want in zip((mu, sr, al), out[:3]):
                assert torch.allclose(got[0, t * nj + j], want[0], atol=1e-5)


def tick_features(cfg, ticks, gen):
    """Features laid out as the runtime feeds them: per tick one step per joint, the pose
    the same for the tick's steps, the joint one-hot cycling."""
    nj = cfg.num_joints
    at = cfg.latent_size + cfg.num_tasks
    f = torch.randn(1, ticks * nj, cfg.feature_size, generator=gen)
    pose = 0.75 + 0.05 * torch.randn(ticks, nj, generator=gen)
    f[0, :, at:at + nj] = pose.repeat_interleave(nj, dim=0)
    f[0, :, cfg.feature_size - nj:] = torch.eye(nj).repeat(ticks, 1)
    return f


def test_the_motion_block_is_the_pose_change_the_graph_carries():
    cfg = Config(conv_channels=TINY.conv_channels, pose_input=True, pose_residual=True,
                 pose_center=0.75, pose_gain=10.0, motion_input=True)
    torch.manual_seed(0)
    net = init_seeded(ArmPilotNet(cfg), 3).eval()
    feats = tick_features(cfg, 4, torch.Generator().manual_seed(1))
    nj = cfg.num_joints
    at = cfg.latent_size + cfg.num_tasks
    x = net.controller.sequence_input(feats)
    assert x.shape[-1] == cfg.lstm_input_size == cfg.feature_size + nj
    pose = feats[0, ::nj, at:at + nj]
    motion = x[0, ::nj, at + nj:at + 2 * nj]
    assert torch.all(motion[0] == 0)  # nothing before the first tick
    assert torch.allclose(motion[1:], (pose[1:] - pose[:-1]) * 50.0, atol=1e-5)
    assert torch.allclose(x[0, ::nj, at:at + nj], (pose - 0.75) * 10.0, atol=1e-6)
    mu, sr, al = SeqController(net.controller)(feats)
    state = net.controller.zero_state(1)
    assert len(state) == 2 * cfg.lstm_layers + 1 and state[-1].shape == (1, 2 * nj + 1)
    for t in range(feats.shape[1]):
        out = net.controller(feats[:, t], *state)
        state = list(out[3:])
        for got, want in zip((mu, sr, al), out[:3]):
            assert torch.allclose(got[0, t], want[0], atol=1e-5)
    # the motion columns of the LSTM's input weights are used: zeroed, the predictions
    # after the first tick change, and the first tick's (motion 0) do not
    with torch.no_grad():
        for cell in net.controller.cells:
            cell.linear.weight[:, at + nj:at + 2 * nj] = 0.0
    blind = SeqController(net.controller)(feats)[0]
    assert torch.allclose(blind[0, :nj], mu[0, :nj], atol=1e-6)
    assert not torch.allclose(blind[0, nj:], mu[0, nj:], atol=1e-4)


def test_the_sigma_floor_bounds_what_a_still_joint_can_buy():
    target = torch.full((1, 4), 0.75)
    mu = torch.full((1, 4, 2), 0.75)
    alpha = torch.zeros(1, 4, 2)
    mask = torch.ones(1, 4)
    tiny = torch.full((1, 4, 2), math.log(1e-6))
    at_floor = torch.full((1, 4, 2), math.log(0.005))
    floored = mdn_nll(mu, tiny, alpha, target, mask, sigma_floor=0.005)
    assert floored.item() == pytest.approx(mdn_nll(mu, at_floor, alpha, target, mask, 0.005).item())
    # the old floor (1e-4 model units) lets it buy about log(50) more a step
    old = mdn_nll(mu, tiny, alpha, target, mask)
    assert floored.item() - old.item() == pytest.approx(math.log(50.0), rel=1e-4)


def test_an_epoch_draws_windows_per_episode():
    s = data.Sequence(0, 0, np.arange(30), np.zeros((30, 6), np.float32), np.zeros((30, 6), np.float32),
                      np.ones(30, bool))
    split = data.Split([None], [[s], [s]], [])
    rng = np.random.default_rng(0)
    assert len(split.epoch(rng, 8)) == 2
    windows = split.epoch(rng, 8, per_episode=5)
    assert len(windows) == 10 and all(len(w.frames) == 8 for w in windows)
    assert len({int(w.frames[0]) for w in windows}) > 1  # not all from the start


def test_validation_sees_every_tick_of_an_episode_that_starts_with_the_policy():
    # A --takeover-until-stuck episode: the policy's own (flagged, never a target) steps for
    # the first 10 ticks, the demonstrator's after; 21 ticks, windows of 8.
    valid = np.arange(21) >= 10
    s = data.Sequence(0, 0, np.arange(21), np.zeros((21, 6), np.float32), np.zeros((21, 6), np.float32),
                      valid)
    assert not data.cut(s, 8).valid.any()  # the first window alone measures nothing
    split = data.Split([None], [], [s, s])
    windows = split.val_windows(8)
    assert [len(w.frames) for w in windows] == [8, 8, 5] * 2
    assert np.concatenate([w.frames for w in windows[:3]]).tolist() == list(range(21))
    assert sum(int(w.valid.sum()) for w in windows) == 2 * 11
    assert [len(w.frames) for w in split.val_windows(0)] == [21, 21]


@pytest.mark.parametrize("bad,why", [
    (["--motion-input"], "need --pose-input"),
    (["--pose-input", "--pose-gain", "0"], "--pose-gain 0.0"),
    (["--sigma-floor-us", "0"], "--sigma-floor-us 0.0"),
    (["--windows-per-episode", "0"], "--windows-per-episode 0"),
    (["--dropout", "1"], "--dropout 1.0"),
    (["--future-ticks", "4,x"], "expected ticks like 4,8"),
    (["--future-ticks", "4,4"], "expected distinct ticks"),
    (["--future-ticks", "0"], "expected distinct ticks 1..=1000"),
    (["--future-ticks", "4", "--future-weight", "0"], "--future-weight 0.0"),
    (["--where-seconds", "2,x"], "expected seconds like 2,4,8"),
    (["--where-seconds", "0"], "more than 0, at most 60 s"),
    (["--where-seconds", ","], "--where-seconds (none)"),
    (["--where-weight", "-1"], "--where-weight -1.0: expected 0..=100"),
    (["--distill-skip", "x"], "it needs --distill-weight"),
    (["--distill-weight", "4", "--distill-skip", "elsewhere"], "--distill-skip elsewhere: not one of --data"),
])
def test_bad_controller_arguments_are_refused_before_anything_runs(tmp_path, bad, why):
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as e:
        main(["--data", str(tmp_path / "no-such-dataset"), "--out", str(out), "--preset", "tiny"] + bad)
    assert why in str(e.value)
    assert not out.exists()


def test_futures_are_later_poses_minus_the_pose_and_stay_put_past_the_end():
    poses = np.arange(5, dtype=np.float32)[:, None] * np.float32([[1.0, 10.0]])  # (T 5, J 2)
    f = data.futures_of(poses, (1, 3))
    assert f.shape == (5, 4)
    # tick 1: one tick later (pose 2 - pose 1), three ticks later (pose 4 - pose 1)
    assert f[1].tolist() == [1.0, 10.0, 3.0, 30.0]
    # tick 3: the last pose past the end (pose 4 - pose 3; three later is also pose 4)
    assert f[3].tolist() == [1.0, 10.0, 1.0, 10.0]
    assert f[4].tolist() == [0.0, 0.0, 0.0, 0.0]
    assert data.futures_of(poses, ()) is None
    s = data.Sequence(0, 0, np.arange(5), poses, poses, np.ones(5, bool), f)
    w = data.cut(s, 2)
    assert w.futures.tolist() == f[:2].tolist()
    # batched: each tick's row for its joints' steps, zero padding after
    b = futures_batch([w], 6)
    assert b.shape == (1, 6, 4)
    assert b[0, 0].tolist() == b[0, 1].tolist() == f[0].tolist()
    assert b[0, 2].tolist() == b[0, 3].tolist() == f[1].tolist()
    assert b[0, 4:].abs().sum().item() == 0.0


def test_the_future_loss_is_in_microseconds_and_masked():
    head = FutureHead(3, 2, (4,), unit=0.02)
    with torch.no_grad():
        head.lin.weight.zero_()
        head.lin.bias.zero_()
    h = torch.zeros(1, 2, 3)
    target = torch.tensor([[[0.01, 0.03], [5.0, 5.0]]])  # 20 us and 60 us; the 2nd step masked
    loss, us = head.loss(h, target, torch.tensor([[1.0, 0.0]]))
    assert us.item() == pytest.approx(40.0)  # the mean of 20 and 60 us
    assert loss.item() == pytest.approx(1.0)  # in units of 40 us: 40 us is one


def test_a_scaled_residual_head_folds_into_the_exported_controller():
    cfg = Config(conv_channels=TINY.conv_channels, pose_input=True, pose_residual=True)
    torch.manual_seed(0)
    net = init_seeded(ArmPilotNet(cfg), 3).eval()
    feats = torch.randn(1, 5, cfg.feature_size)
    before = SeqController(net.controller)(feats)[0]
    fold_mu_scale(net.controller, 1 / 0.02)  # as the trainer starts: the same means
    scaled = SeqController(net.controller, 0.02)
    np.testing.assert_allclose(scaled(feats)[0].detach(), before.detach(), atol=1e-6)
    with torch.no_grad():  # training moves the head's means in units of 0.02
        net.controller.head.bias[:cfg.components] += 1.0
    trained = scaled(feats)
    assert torch.allclose(trained[0], before + 0.02, atol=1e-5)
    fold_mu_scale(net.controller, 0.02)  # as the trainer exports
    state = net.controller.zero_state(1)
    for t in range(5):
        out = net.controller(feats[:, t], *state)
        state = list(out[3:])
        for got, want in zip(trained, out[:3]):
            assert torch.allclose(got[0, t], want[0], atol=1e-5)


def test_offsets_and_targets(dataset):
    split = data.load(dataset, 4.0, 8, 0.34, 0)
    assert len(split.train) == 2 and len(split.val) == 1, "split by episode"
    copies = split.train[0]
    assert len(copies) == 8
    ep = split.episodes[copies[0].episode]
    for s in copies:
        # 4 Hz: consecutive ticks ~0.25 s apart; the target is the next tick's command.
        dt = np.diff(ep.t_s[s.frames])
        assert np.all(np.abs(dt[:-1] - 0.25) < 0.04)
        assert np.allclose(s.targets[:-1], ep.y[s.frames[1:]])
    starts = sorted(ep.t_s[s.frames[0]] for s in copies)
    assert starts[0] == 0.0 and 0.15 < starts[-1] < 0.25, "offsets spread over one tick"


def _losses_fall(step, n=15):
    first = step()
    for _ in range(n):
        last = step()
    assert last < first, f"{first} -> {last}"


def test_each_loss_decreases_over_a_few_steps(dataset):
    torch.manual_seed(0)
    split = data.load(dataset, 4.0, 2, 0.0, 0)
    net = init_seeded(ArmPilotNet(TINY), 0)
    disc = Discriminator(PRESETS["tiny"]["disc"])
    x = torch.from_numpy(data.normalise(np.stack([split.episodes[0].image(i) for i in range(0, 80, 10)])))
    bce = torch.nn.BCEWithLogitsLoss()
    opt_d = torch.optim.Adam(disc.parameters(), 1e-3)

    def d_step():
        with torch.no_grad():
            recon = net.generator(net.encoder(x)[0])
        dr, dx = disc(x)[0], disc(recon)[0]
        loss = (bce(dr, torch.ones_like(dr)) + bce(dx, torch.zeros_like(dx))) / 2
        opt_d.zero_grad()
        loss.backward()
        opt_d.step()
        return loss.item()

    _losses_fall(d_step)
    opt = torch.optim.Adam(list(net.encoder.parameters()) + list(net.generator.parameters()), 1e-3)

    def eg_step():
        mean, logvar = net.encoder(x)
        recon = net.generator(Encoder.sample(mean, logvar))
        feat = torch.mean((disc(x)[1].detach() - disc(recon)[1]) ** 2)
        loss = feat + kl_loss(mean, logvar, 128)
        opt.zero_grad()
        loss.backward()
        opt.step()
        return feat.item()

    _losses_fall(eg_step)
    net.eval()
    with torch.no_grad():
        lat = [net.encoder(torch.from_numpy(data.normalise(ep.images())))[0] for ep in split.episodes]
    xs, ys, ms = batch_of([c[0] for c in split.train], lat, TINY)
    seq = SeqController(net.controller)
    opt_c = torch.optim.RMSprop(net.controller.parameters(), lr=0.003, alpha=0.999)

    def c_step():
        loss = mdn_nll(*seq(xs), ys, ms)
        opt_c.zero_grad()
        loss.backward()
        opt_c.step()
        return loss.item()

    _losses_fall(c_step)
    # the future loss falls too, and it trains the LSTM (not only its own head)
    split = data.load(dataset, 4.0, 2, 0.0, 0, horizons=(2, 4))
    batch = [c[0] for c in split.train]
    fb = futures_batch(batch, xs.shape[1])
    head = FutureHead(TINY.lstm_layers * TINY.lstm_cells, TINY.num_joints, (2, 4))
    opt_f = torch.optim.Adam(list(net.controller.parameters()) + list(head.parameters()), 1e-3)

    def f_step():
        loss, _ = head.loss(seq.hidden(xs), fb, ms)
        opt_f.zero_grad()
        loss.backward()
        assert net.controller.cells[0].linear.weight.grad.abs().sum() > 0
        opt_f.step()
        return loss.item()

    _losses_fall(f_step)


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


def test_a_resumed_stage_distils_from_the_saved_teacher_a_fresh_one_from_now(tmp_path):
    from armpilot_train.distill import Distiller
    ctl = init_seeded(ArmPilotNet(TINY), 0).controller
    path = str(tmp_path / "teacher.pt")
    first = {k: v.clone() for k, v in ctl.state_dict().items()}
    Distiller(ctl, 1.0, 1.0, path, fresh=True)
    with torch.no_grad():
        for p in ctl.parameters():
            p.add_(0.5)
    resumed = Distiller(ctl, 1.0, 1.0, path, fresh=False).seq
    assert all(torch.equal(v, first[k]) for k, v in resumed.ctl.state_dict().items())
    again = Distiller(ctl, 1.0, 1.0, path, fresh=True).seq  # a new run in the same directory
    assert all(torch.equal(v, ctl.state_dict()[k]) for k, v in again.ctl.state_dict().items())
    assert not any(p.requires_grad for p in again.ctl.parameters())


def test_distill_skip_leaves_a_datasets_windows_out_of_the_teacher(tmp_path):
    from types import SimpleNamespace

    from armpilot_train.distill import episodes_under, pad_mask
    a, a10, b = (tmp_path / n for n in ("a", "a10", "b"))
    eps = [SimpleNamespace(path=str(d / "episodes" / f"{k:06}")) for d in (a, a10, b) for k in range(2)]
    assert episodes_under(eps, [str(a)]) == {0, 1}  # not a10's, whose name starts the same
    assert episodes_under(eps, [str(b), str(a10)]) == {2, 3, 4, 5}
    assert episodes_under(eps, []) == frozenset()
    seqs = [data.Sequence(e, 0, np.arange(n), np.zeros((n, 6), np.float32), np.zeros((n, 6), np.float32),
                          np.ones(n, bool)) for e, n in ((0, 5), (3, 8), (5, 3))]
    m = pad_mask(seqs, 8, episodes_under(eps, [str(a10)]))
    assert m.sum(1).tolist() == [5.0, 0.0, 3.0]  # episode 3 is a10's: out; padding out
    assert pad_mask(seqs, 8).sum(1).tolist() == [5.0, 8.0, 3.0]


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


def test_the_pose_block_is_the_tick_command_repeated_and_only_it_gets_noise():
    cfg = Config(conv_channels=TINY.conv_channels, pose_input=True)
    t, j = 3, cfg.num_joints
    rng = np.random.default_rng(1)
    y = rng.uniform(0.3, 1.1, (t + 1, j)).astype(np.float32)
    s = data.Sequence(0, 2, np.arange(t), y[1:], y[:-1], np.ones(t, bool))
    lat = [torch.randn(t, cfg.latent_size)]
    x, _, _ = batch_of([s], lat, cfg)
    assert x.shape == (1, t * j, cfg.feature_size)
    at = cfg.latent_size + cfg.num_tasks
    for k in range(t * j):
        np.testing.assert_array_equal(x[0, k, at:at + j].numpy(), y[k // j])
    assert cfg.feature_blocks == ["latent", "task", "pose", "prev_joint", "joint_index"]
    noisy, _, _ = batch_of([s], lat, cfg, pose_noise=0.01, gen=torch.Generator().manual_seed(0))
    diff = (noisy - x)[0].abs()
    assert diff[:, at:at + j].max() > 0.001
    assert diff[:, :at].max() == 0 and diff[:, at + j:].max() == 0
    # a window of the sequence keeps its poses aligned with its frames
    w = data.cut(s, 2)
    assert len(w.poses) == len(w.frames) == 2


def test_latent_noise_moves_only_the_latent_block_and_once_a_tick():
    cfg = Config(conv_channels=TINY.conv_channels)
    t, j = 4, cfg.num_joints
    y = np.full((t, j), 0.75, np.float32)
    s = data.Sequence(0, 1, np.arange(t), y, y, np.ones(t, bool))
    # two episodes; the spread is over the pictures of the episodes named, each once
    lat = [torch.randn(t, cfg.latent_size) * torch.linspace(0.1, 2.0, cfg.latent_size),
           torch.full((t, cfg.latent_size), 100.0)]
    spread = latent_spread(lat, [s, s])
    np.testing.assert_allclose(spread.numpy(), lat[0].std(dim=0).numpy(), rtol=1e-5)
    x, _, _ = batch_of([s], lat, cfg)
    noisy, _, _ = batch_of([s], lat, cfg, gen=torch.Generator().manual_seed(0), latent_noise=0.5 * spread)
    d = (noisy - x)[0]
    L = cfg.latent_size
    assert d[:, L:].abs().max() == 0  # task, previous joint, joint one-hot untouched
    assert d[:, :L].abs().max() > 0.01
    for k in range(t):  # one draw a tick, shared by its joint steps
        for q in range(1, j):
            assert torch.equal(d[k * j, :L], d[k * j + q, :L])
    assert not torch.equal(d[0, :L], d[j, :L])  # a fresh draw each tick
    # the draw scales with each dimension's spread
    per_dim = d[::j, :L].abs().mean(0)
    assert per_dim[-32:].mean() > 5 * per_dim[:32].mean()


def test_pushed_commands_are_inputs_but_never_targets():
    # An episode at 8 Hz (exact binary times) whose steps 8..=15 were pushed (flags
    # PERTURBED, DART).
    n, j = 40, 6

    class Ep:
        t_s = np.arange(n) * 0.125
        y = np.linspace(0.4, 0.8, n * j).reshape(n, j).astype(np.float32)
        flags = np.zeros(n, np.int64)

    Ep.flags[8:16] = data.PERTURBED
    Ep.flags[0] |= 1  # START, not a push
    (s,) = data.sequences_of(Ep, 0, 1, rate=2.0, offsets=1)  # every 4th step
    assert list(s.frames) == [0, 4, 8, 12, 16, 20, 24, 28, 32, 36]
    # tick k's target is step frames[k+1]: pushed for the ticks at 4 and 8 only
    assert list(s.valid) == [True, False, False, True, True, True, True, True, True, True]
    # its pose is the pushed command all the same
    np.testing.assert_array_equal(s.poses[2], Ep.y[8])
    lat = [torch.randn(n, TINY.latent_size)]
    _, _, m = batch_of([s], lat, TINY)
    assert m.shape == (1, len(s.frames) * j)
    np.testing.assert_array_equal(m[0].reshape(-1, j)[:, 0].numpy(), s.valid.astype(np.float32))
    w = data.cut(s, 3)
    assert len(w.valid) == 3 and not w.valid[1]


def test_widening_a_controller_for_a_pose_block_keeps_what_it_computes():
    from armpilot_train.batches import widen_for_pose
    old = init_seeded(ArmPilotNet(TINY), 1)
    cfg = Config(conv_channels=TINY.conv_channels, pose_input=True)
    new = ArmPilotNet(cfg)
    opt = torch.optim.RMSprop(old.controller.parameters(), lr=0.003, alpha=0.999)
    x = torch.randn(1, TINY.feature_size)
    st = [torch.zeros(1, TINY.lstm_cells)] * 6
    old.controller(x, *st)[0].sum().backward()
    opt.step()
    model, state = widen_for_pose(old.state_dict(), opt.state_dict(), new, cfg)
    new.load_state_dict(model)
    opt2 = torch.optim.RMSprop(new.controller.parameters(), lr=0.003, alpha=0.999)
    opt2.load_state_dict(state)
    at = TINY.latent_size + TINY.num_tasks
    xn = torch.cat([x[:, :at], torch.rand(1, 6), x[:, at:]], 1)
    old.eval()
    new.eval()
    with torch.no_grad():
        for a, b in zip(old.controller(x, *st), new.controller(xn, *st)):
            torch.testing.assert_close(a, b, atol=1e-5, rtol=0)
    sq = [s["square_avg"] for s in opt2.state_dict()["state"].values() if s["square_avg"].dim() == 2]
    assert len(sq) >= 3
    for q in sq[:3]:  # the three layers' input weights: the new columns hold the row's mean
        rest = torch.cat([q[:, :at], q[:, at + 6:]], dim=1)
        torch.testing.assert_close(q[:, at:at + 6], rest.mean(1, keepdim=True).expand(-1, 6))
        assert rest.max() > 0


def test_pose_residual_means_are_offsets_from_the_joints_pose():
    cfg = Config(conv_channels=TINY.conv_channels, pose_input=True, pose_residual=True)
    net = init_seeded(ArmPilotNet(cfg), 2).eval()
    at = cfg.latent_size + cfg.num_tasks
    f = torch.zeros(1, cfg.feature_size)
    f[0, at:at + 6] = torch.tensor([0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
    f[0, -6 + 3] = 1.0  # predicting joint 3
    g = f.clone()
    g[0, at + 3] += 0.1  # that joint's pose moves; the other joints' poses do not matter here
    state = net.controller.zero_state(1)
    with torch.no_grad():
        a = net.controller(f, *state)[0]
        b = net.controller(g, *state)[0]
    # the seeded head starts near "stay": means within ~0.01 of the joint's pose
    assert (a - 0.8).abs().max() < 0.02
    # moving the pose moves the means by as much (plus what the LSTM makes of the input)
    assert ((b - a) - 0.1).abs().max() < 0.02


def test_latents_follow_their_episodes_into_a_single_task_run(tmp_path):
    """--latents-from a run on all tasks into a --single-task run (whose split lists other
    episodes, in another order): each episode gets its own latents, by key, or by the
    unfiltered load's order for a latents file that lists none."""
    from types import SimpleNamespace

    from armpilot_train.util import aligned_latents, episode_key

    eps = [SimpleNamespace(path=str(tmp_path / f"episodes/{i:06d}")) for i in range(4)]
    lat = [torch.full((2, 3), float(i)) for i in range(4)]
    split = SimpleNamespace(episodes=[eps[2], eps[0]])
    listed = {"latents": lat, "episodes": [episode_key(e) for e in eps]}
    for saved, order in ((listed, None), ({"latents": lat}, lambda: eps)):
        got = aligned_latents(saved, split, order)
        assert [float(g[0, 0]) for g in got] == [2.0, 0.0]
    other = SimpleNamespace(episodes=[SimpleNamespace(path=str(tmp_path / "elsewhere"))])
    with pytest.raises(SystemExit, match="not encoded"):
        aligned_latents(listed, other, None)
    with pytest.raises(SystemExit, match="4 episodes encoded, 3 listed"):
        aligned_latents({"latents": lat}, split, lambda: eps[:3])


def test_a_single_task_controller_ignores_the_task_block_it_never_saw():
    """--single-task trains with the task block all zeros; the exported controller gets
    its weights there zeroed, so the runtime's one-hot changes nothing."""
    from armpilot_train.nets import drop_task_vector

    net = init_seeded(ArmPilotNet(TINY), 3).eval()
    ctl, cfg = net.controller, TINY
    f = torch.randn(1, cfg.feature_size, generator=torch.Generator().manual_seed(1))
    f[:, cfg.latent_size:cfg.latent_size + cfg.num_tasks] = 0.0
    g = f.clone()
    g[:, cfg.latent_size + 2] = 1.0
    with torch.no_grad():
        assert not torch.equal(ctl(f, *ctl.zero_state())[0], ctl(g, *ctl.zero_state())[0])
        drop_task_vector(ctl)
        for a, b in zip(ctl(f, *ctl.zero_state()), ctl(g, *ctl.zero_state())):
            assert torch.equal(a, b)


def test_keyframe_weights_favour_the_ticks_where_the_motion_changes():
    from armpilot_train.batches import keyframe_weights
    j = 6
    # a joint that holds still, then moves at a steady speed, then stops: the changes are
    # at the start (tick 2 -> 3 moves first) and the stop (tick 6 -> 7 holds again)
    y = np.array([0.5, 0.5, 0.5, 0.51, 0.52, 0.53, 0.54, 0.54, 0.54, 0.54], np.float32)
    poses = np.repeat(y[:, None], j, 1)
    targets = np.vstack([poses[1:], poses[-1:]])
    valid = np.ones(len(y), bool)
    valid[8] = False  # a pushed target: never a target, whatever its weight would be
    s = data.Sequence(episode=0, task=0, frames=np.arange(len(y)), targets=targets, poses=poses, valid=valid)
    w = keyframe_weights([s], len(y) * j + 6, gain=4.0).reshape(-1, j)[:, 0].numpy()
    assert w[8] == 0 and (w[len(y):] == 0).all()          # pushed, and padding
    assert w[2] > 1.5 and w[6] > 1.5                       # start and stop weigh more
    assert np.allclose(w[[0, 1, 3, 4, 5, 7, 9]], 1.0, atol=1e-3)  # steady ticks weigh 1
    # the mean weight over valid ticks is 1 + gain (the changes normalised by their mean)
    assert np.isclose(w[:len(y)][valid].mean(), 5.0, atol=1e-3)


def test_a_joint_step_teaches_the_encoder_through_the_controller(dataset):
    """The joint stage's step: the MDN loss reaches the encoder's weights (not only the
    controller's), the loss falls over a few steps, with and without the VAE-GAN losses."""
    from types import SimpleNamespace
    from armpilot_train import joint
    from armpilot_train.util import Frames
    split = data.load(dataset, 4.0, 2, 0.0, 0)
    pr = dict(PRESETS["tiny"], window=6)
    for vaegan in (True, False):
        torch.manual_seed(0)
        net = init_seeded(ArmPilotNet(TINY), 0)
        disc = Discriminator(pr["disc"])
        j = SimpleNamespace(net=net, disc=disc, seq=SeqController(net.controller), cfg=TINY, pr=pr,
                            frames=Frames(split), dev=torch.device("cpu"), floor=1e-4, task_vector=True,
                            pose_noise=0.0, batch=3, per_episode=1, seed=0, vaegan=vaegan,
                            bce=torch.nn.BCEWithLogitsLoss(),
                            opt_c=torch.optim.Adam(net.controller.parameters(), 3e-3),
                            opt_e=torch.optim.Adam(net.encoder.parameters(), 1e-3),
                            opt_g=torch.optim.Adam(net.generator.parameters(), 1e-3),
                            opt_d=torch.optim.Adam(disc.parameters(), 1e-3))
        cuts = [data.cut(c[0], 6) for c in split.train]  # fixed windows from the start
        enc0 = {k: v.clone() for k, v in net.encoder.state_dict().items()}
        gen0 = {k: v.clone() for k, v in net.generator.state_dict().items()}
        gen = torch.Generator().manual_seed(0)
        first = joint.step(j, cuts, gen)
        assert set(first) == ({"nll", "loss_d", "feature_mse", "pixel_mse", "gan"} if vaegan else {"nll"})
        moved = max((net.encoder.state_dict()[k].float() - v.float()).abs().max().item() for k, v in enc0.items())
        assert moved > 0, "the encoder's weights must move"
        same_gen = all(torch.equal(net.generator.state_dict()[k], v) for k, v in gen0.items())
        assert same_gen == (not vaegan), "the generator trains only with the VAE-GAN losses"
        _losses_fall(lambda: joint.step(j, cuts, gen)["nll"], n=12)
        val, us = joint.validate(j, [c[0] for c in split.train])
        assert math.isfinite(val) and us > 0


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
    main(args + ["--resume"])  # --joint-epochs 2: the second epoch, then the export
    hist = json.load(open(os.path.join(out, "history.json")))
    assert [(h["stage"], h["epoch"]) for h in hist["history"]] == [("joint", 1), ("joint", 2)]
    assert all(math.isfinite(h["val_nll"]) for h in hist["history"])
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
