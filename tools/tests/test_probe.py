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
    seqs = [
        seq(0, 0, [0.65, 0.1, 1.2, 1.2, 0.2, 0.1, 1.3]),  # closed at the start: not a grasp
        seq(1, 0, [0.65, 1.2, 1.2, 1.2, 0.8]),  # opens, never closes
        seq(2, 4, [0.65, 1.3, 0.5, 0.1, 1.3, 0.1]),  # closes at tick 3
    ]
    X, Y, T = grasp_rows(lambda e, i: np.array([e, i], np.float32), seqs)
    assert T.tolist() == [0, 4]
    assert np.allclose(Y[:, 0], [0.04, 0.03])  # ticks 4 and 3
    assert X.tolist() == [[0, 0], [2, 0]]  # each from the episode's first picture


def test_the_ridge_finds_a_linear_target():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 8))
    Y = np.repeat(X[:, :1] * 0.05, 6, axis=1)
    base, lam, e = ridge(X[:150], Y[:150], X[150:], Y[150:], 1)
    assert e.mean() < 0.1 * base.mean(), (base, lam, e)
