"""The research probe's targets (armpilot_train.probe_where): where an episode's first grasp is,
and where its objects stood."""

import os
import sys
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_train.probe_where import grasp_rows, object_places, ridge  # noqa: E402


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


def test_object_places_are_read_from_the_first_latent_in_mm():
    # A latent that holds the wrap's place (and noise) against one that holds only noise:
    # the first reads it to a few mm, the second no better than the per-task mean; an
    # episode without `objects` (a robot's) is left out.
    rng = np.random.default_rng(1)
    n = 60
    wrap = rng.uniform([150, -200], [260, 200], (n, 2))
    plate = rng.uniform([150, -200], [260, 200], (n, 2))
    eps = [SimpleNamespace(objects=[{"kind": "wrap", "at_mm": list(w)}, {"kind": "plate", "at_mm": list(p)}])
           for w, p in zip(wrap, plate)] + [SimpleNamespace(objects=[])]
    seqs = [SimpleNamespace(episode=e, task=0, frames=np.array([0])) for e in range(n + 1)]
    noise = rng.normal(size=(n + 1, 6))
    split = SimpleNamespace(train=[[q] for q in seqs[:40]] + [[seqs[n]]], val=seqs[40:n], episodes=eps, scenes=0)
    holds = np.concatenate([np.vstack([wrap, [[0, 0]]]) / 100, noise], 1)
    [(task, ntr, nva, kinds, base, lam, e)] = object_places(lambda ep, i: holds[ep], split)
    assert (task, ntr, nva, kinds) == (0, 40, 20, ["wrap", "plate"])
    assert e[0] < 5 and base[0] > 40, (base, e)  # the wrap: read
    assert e[1] > 0.8 * base[1], (base, e)  # the plate: not in the latent
    [(_, _, _, _, base, _, e)] = object_places(lambda ep, i: noise[ep], split)
    assert e[0] > 0.8 * base[0], (base, e)


def test_scenes_add_to_the_ridges_fit_not_to_its_score():
    # Six demonstrations train, twenty validate; a latent holding the wrap's place among
    # 16 dimensions of noise: six rows cannot fit it, six and a hundred scenes can
    # (``--scenes``: the last ``scenes`` episodes, their first picture each).
    rng = np.random.default_rng(2)
    n_demo, n_scene = 26, 100
    wrap = rng.uniform([150, -200], [260, 200], (n_demo + n_scene, 2))
    eps = [SimpleNamespace(objects=[{"kind": "wrap", "at_mm": list(w)}], meta={"task": 1}) for w in wrap]
    holds = np.concatenate([wrap / 100, rng.normal(size=(len(wrap), 16))], 1)
    seqs = [SimpleNamespace(episode=e, task=0, frames=np.array([0])) for e in range(n_demo)]
    split = SimpleNamespace(train=[[q] for q in seqs[:6]], val=seqs[6:], episodes=eps[:n_demo], scenes=0)
    [(_, ntr, nva, _, base, _, alone)] = object_places(lambda ep, i: holds[ep], split)
    assert (ntr, nva) == (6, 20)
    split.episodes, split.scenes = eps, n_scene
    [(_, ntr, nva, _, _, _, with_scenes)] = object_places(lambda ep, i: holds[ep], split)
    assert (ntr, nva) == (106, 20), "the scenes fit; the same twenty score"
    assert with_scenes[0] < 5 and alone[0] > 4 * with_scenes[0], (base, alone, with_scenes)
