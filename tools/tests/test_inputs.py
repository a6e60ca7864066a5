"""The controller's input blocks as the trainer builds them: the pose, the motion (the pose
change the exported graph carries), latent noise, pushed commands, and a controller widened
for a pose block.
"""

import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_export.model import ArmPilotNet, Config, init_seeded  # noqa: E402
from armpilot_train import data  # noqa: E402
from armpilot_train.nets import SeqController  # noqa: E402
from armpilot_train.batches import latent_spread  # noqa: E402
from armpilot_train.args import PRESETS  # noqa: E402
from armpilot_train.train import batch_of  # noqa: E402

TINY = Config(conv_channels=tuple(PRESETS["tiny"]["conv"]))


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
