"""The trainer's parts: its sequence controller is the exported one, the losses (MDN,
future, sigma floor) and each one decreasing over a few steps, the windows an epoch draws,
distillation's teacher, single-task runs and keyframe weights, and a joint step reaching the
encoder. Whole runs are in test_runs.py, the controller's input blocks in test_inputs.py.

The dataset (the `dataset` fixture in conftest.py) is written by the Rust recorder: set
ARMPILOT_BIN to the armpilot binary (CI: target/debug/armpilot); without it the tests that
need a dataset are skipped.
"""

import math
import os
import sys

import numpy as np
import pytest
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_export.model import ArmPilotNet, Config, Encoder, init_seeded  # noqa: E402
from armpilot_train import data  # noqa: E402
from armpilot_train.nets import Discriminator, FutureHead, SeqController, fold_mu_scale, kl_loss, mdn_nll  # noqa: E402
from armpilot_train.batches import futures_batch  # noqa: E402
from armpilot_train.args import PRESETS  # noqa: E402
from armpilot_train.train import batch_of, main  # noqa: E402

TINY = Config(conv_channels=tuple(PRESETS["tiny"]["conv"]))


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
    (["--where-objects", "2"], "--where-objects needs --where-weight"),
    (["--where-weight", "1", "--where-objects", "99"], "--where-objects 99.0: expected seconds 0..=60"),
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
