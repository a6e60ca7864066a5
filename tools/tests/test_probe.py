"""The research probe's targets (armpilot_train.probe_where): where an episode's first grasp is."""

import os
import sys
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_train.probe_where import grasp_rows, ridge  # noqa: E402


def seq(episode, task, gripper):
    poses = np.zeros((len(gripper), 6), np.float32)
    poses[:, 0] = np.arange(len(gripper)) / 100  # the base's pose tells the tick
    poses[:, 5] = gripper
    return SimpleNamespace(episode=episode, task=task, frames=np.arange(len(gripper)) * 8, poses=poses)


def test_the_first_grasp_is_the_first_close_after_an_open():
    # the models' gripper value: 1.29 shut, 0.08 wide open (it falls as the fingers open)
    seqs = [
        seq(0, 0, [0.65, 1.29, 1.29, 1.2, 1.29]),  # shut from the start, never opened
        seq(1, 0, [0.65, 1.29, 0.4, 0.08, 0.08, 0.6]),  # opens, never closes again
        seq(2, 4, [0.65, 1.29, 0.6, 0.3, 0.08, 0.9, 1.2, 1.29]),  # open at tick 3, shut at 6
        seq(3, 0, [0.65, 0.2, 1.1, 0.08]),  # opens at once, shut at tick 2
    ]
    X, Y, T = grasp_rows(lambda e, i: np.array([e, i], np.float32), seqs)
    assert T.tolist() == [4, 0]
    assert np.allclose(Y[:, 0], [0.06, 0.02])  # ticks 6 and 2
    assert X.tolist() == [[2, 0], [3, 0]]  # each from the episode's first picture


def test_the_ridge_finds_a_linear_target():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 8))
    Y = np.repeat(X[:, :1] * 0.05, 6, axis=1)
    base, lam, e = ridge(X[:150], Y[:150], X[150:], Y[150:], 1)
    assert e.mean() < 0.1 * base.mean(), (base, lam, e)
