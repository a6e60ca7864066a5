"""The VAE-GAN stage's "where" loss (``--where-weight``, armpilot_train.where): its labels
are the demonstrator's later commands (or, ``--where-objects``, where the objects stood),
only training episodes carry it, it teaches the encoder, and a run checkpoints and resumes
its head.

The run tests need the Rust recorder (ARMPILOT_BIN, as test_train.py)."""

import json
import os
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_train import data  # noqa: E402
from armpilot_train.train import main  # noqa: E402
from armpilot_train.where import OBJECT_SLOTS, OBJECT_UNIT_MM, UNIT, Where, labels, object_labels  # noqa: E402

BIN = os.environ.get("ARMPILOT_BIN")


def fake_split(n_eps=3, steps=10, train=(0, 2), scale=1.0):
    eps = []
    for e in range(n_eps):
        t = np.arange(steps) * 0.5  # a step every half second
        y = scale * np.stack([np.arange(steps) + 100 * e, -np.arange(steps, dtype=float)], axis=1)
        y = y.astype(np.float32)
        eps.append(SimpleNamespace(t_s=t, y=y))
    seq = [[data.Sequence(e, 0, np.arange(2), np.zeros((2, 2)), np.zeros((2, 2)), np.ones(2, bool))]
           for e in train]
    return data.Split(eps, seq, [])


def test_labels_are_the_commands_seconds_later_and_the_last_past_the_end():
    table, train = labels(fake_split(), (1.0, 3.0))
    assert train.tolist() == [True, False, True]
    assert table[0].shape == (10, 4)
    # less the training steps' mean: zero over episodes 0 and 2, the same for episode 1
    assert np.abs(np.concatenate([table[0], table[2]]).mean(0)).max() < 1e-4
    centre = table[0][2] - np.float32([4.0, -4.0, 8.0, -8.0])
    # step 2 (t 1.0 s): 1 s later is step 4, 3 s later step 8
    # step 7 (t 3.5 s): 1 s later step 9, 3 s later past the end: the last command, step 9
    assert (table[2][7] - centre).tolist() == pytest.approx([209.0, -9.0, 209.0, -9.0])
    assert (table[1][2] - centre).tolist() == pytest.approx([104.0, -4.0, 108.0, -8.0])


def test_only_training_episodes_carry_the_loss_in_units_of_40_us():
    w = Where(fake_split(), latent=4, joints=2, seconds=(1.0,), weight=2.0, dev="cpu")
    with torch.no_grad():
        w.head.lin.weight.zero_()
        w.head.lin.bias.zero_()
    z = torch.randn(3, 4)
    # episode 1 is a validation episode: only the other two pictures count
    loss, us = w.loss(z, [(0, 0), (1, 0), (2, 0)])
    want = np.abs(np.concatenate([w.table[0][0], w.table[2][0]])).mean() / UNIT
    assert loss.item() == pytest.approx(2.0 * want, rel=1e-5)
    assert us == pytest.approx(2000.0 * UNIT * want, rel=1e-5)
    none, us = w.loss(z[:1], [(1, 3)])
    assert none.item() == 0.0 and np.isnan(us)


def test_a_latent_scaled_up_buys_the_head_nothing():
    w = Where(fake_split(), latent=4, joints=2, seconds=(1.0,), weight=1.0, dev="cpu")
    z = torch.randn(3, 4)
    pairs = [(0, 1), (2, 5), (0, 7)]
    assert w.loss(z, pairs)[0].item() == pytest.approx(w.loss(50.0 * z, pairs)[0].item(), rel=1e-5)


def object_split():
    """Four episodes of two tasks (T1: wrap, plate; T4: pliers) and one that says nothing,
    two steps a second; episodes 0, 1, 3 and 4 train."""
    def ep(task, objects):
        return SimpleNamespace(t_s=np.arange(8) * 0.5, meta={"task": task},
                               objects=[{"kind": k, "at_mm": at, "yaw_deg": 0.0} for k, at in objects])
    eps = [ep(1, [("wrap", [200.0, -100.0]), ("plate", [210.0, 120.0])]),
           ep(1, [("wrap", [240.0, -60.0]), ("plate", [190.0, 80.0])]),
           ep(1, [("wrap", [999.0, 999.0]), ("plate", [999.0, 999.0])]),  # validation: not in the mean
           ep(4, [("pliers", [180.0, 150.0])]),
           ep(4, [])]
    seq = [[data.Sequence(e, 0, np.arange(2), np.zeros((2, 2)), np.zeros((2, 2)), np.ones(2, bool))]
           for e in (0, 1, 3, 4)]
    return data.Split(eps, seq, [])


def test_object_labels_are_the_places_less_the_tasks_mean_in_the_first_seconds():
    table, train = object_labels(object_split(), 1.5)
    assert train.tolist() == [True, True, False, True, True]
    assert all(t.shape == (8, 2 * OBJECT_SLOTS) for t in table)
    u = OBJECT_UNIT_MM
    # T1's mean of its two training episodes: wrap (220, -80), plate (200, 100)
    assert np.allclose(table[0][0, :4], np.array([-20, -20, 10, 20]) / u)
    assert np.allclose(table[2][0, :4], np.array([779, 1079, 799, 899]) / u)
    assert np.isnan(table[0][:, 4:]).all(), "T1 has two places: the other slots masked"
    # only the first 1.5 s (steps at 0, 0.5, 1.0 s) are labelled
    assert not np.isnan(table[1][:3, :4]).any() and np.isnan(table[1][3:]).all()
    assert np.allclose(table[3][0, :2], 0.0), "T4's one training place is its own mean"
    assert np.isnan(table[4]).all(), "an episode that does not say is never labelled"


def test_the_objects_head_reports_mm_and_skips_what_is_not_labelled():
    w = Where(object_split(), latent=4, joints=6, seconds=(2.0,), weight=1.0, dev="cpu", objects_s=1.5)
    z = torch.zeros(3, 4)
    # episode 0 at step 0 (labelled), step 5 (too late), episode 4 (says nothing): one row
    loss, mm = w.loss(z, [(0, 0), (0, 5), (4, 1)])
    want = np.abs(w.head(z[:1]).detach().numpy()[0, :4] - np.array([-2.0, -2.0, 1.0, 2.0])).mean()
    assert abs(loss.item() - want) < 1e-5 and abs(mm - OBJECT_UNIT_MM * want) < 1e-3
    loss, mm = w.loss(z, [(0, 5), (2, 0)])  # too late, and a validation episode
    assert loss.item() == 0.0 and np.isnan(mm)


def test_the_head_and_the_encoder_learn_where_the_arm_goes():
    # a latent of 4 from a linear "encoder" of 8 inputs: both trained by the loss alone
    torch.manual_seed(0)
    enc = torch.nn.Linear(8, 4)
    # labels within a few units of 40 us (the steps 0.2 ms apart, the episodes 20 ms)
    w = Where(fake_split(scale=2e-4), latent=4, joints=2, seconds=(1.0,), weight=1.0, lr=2e-2, dev="cpu")
    opt = torch.optim.Adam(enc.parameters(), 2e-2)
    pairs = [(e, i) for e in (0, 2) for i in range(10)]
    x = 0.1 * torch.randn(len(pairs), 8)  # the "picture": the episode and the step, and noise
    x[:, 0] = torch.tensor([e / 2.0 for e, _ in pairs])
    x[:, 1] = torch.tensor([i / 10.0 for _, i in pairs])
    first = None
    for _ in range(300):
        loss, _ = w.loss(enc(x), pairs)
        first = loss.item() if first is None else first
        opt.zero_grad()
        w.opt.zero_grad()
        loss.backward()
        opt.step()
        w.opt.step()
    assert loss.item() < 0.2 * first
    assert enc.weight.grad.abs().sum() > 0


def test_a_vaegan_stage_with_the_where_loss_checkpoints_its_head_and_resumes_it(tmp_path):
    if not BIN:
        pytest.skip("ARMPILOT_BIN not set")
    d = str(tmp_path / "demos")
    subprocess.run([BIN, "record", "--sim", "--task", "1", "--episodes", "2", "--seed", "9", "--out", d],
                   check=True, capture_output=True)
    out = str(tmp_path / "run")
    args = ["--data", d, "--out", out, "--preset", "tiny", "--threads", "1", "--val", "0.5",
            "--where-weight", "0.05", "--where-seconds", "1,2", "--stop-after", "vaegan"]
    with pytest.raises(SystemExit) as e:
        main(args + ["--vaegan-images", "64"])
    assert e.value.code == 0
    s = torch.load(os.path.join(out, "state.pt"), weights_only=False)
    assert s["run"]["where"] == {"weight": 0.05, "seconds": [1.0, 2.0], "objects": 0.0}
    errs = [h["where_us"] for h in s["run"]["history"] if h["stage"] == "vaegan"]
    assert errs and all(np.isnan(x) or x > 0 for x in errs) and any(x > 0 for x in errs)
    assert s["where"]["head"]["lin.weight"].shape == (2 * 6, 256)
    steps = [v["step"].item() for v in s["where"]["opt"]["state"].values()]
    assert steps and all(k > 0 for k in steps)  # it was optimised
    s["run"]["stage"] = "vaegan"  # as if stopped part way: resume takes the head back
    torch.save(s, os.path.join(out, "state.pt"))
    with pytest.raises(SystemExit) as e:  # not with another weight (or none)
        main([x if x != "0.05" else "0.1" for x in args] + ["--vaegan-images", "96", "--resume"])
    assert "--where-weight 0.05 --where-objects 0.0, not --where-weight 0.1 --where-objects 0.0" in str(e.value)
    with pytest.raises(SystemExit) as e:  # nor with the places as the head's target instead
        main(args + ["--where-objects", "2", "--vaegan-images", "96", "--resume"])
    assert "not --where-weight 0.05 --where-objects 2.0" in str(e.value)
    with pytest.raises(SystemExit) as e:
        main(args + ["--vaegan-images", "96", "--resume"])
    assert e.value.code == 0
    r = torch.load(os.path.join(out, "state.pt"), weights_only=False)
    assert r["run"]["images"] >= 96
    again = [v["step"].item() for v in r["where"]["opt"]["state"].values()]
    assert all(b > a for a, b in zip(steps, again))  # the same Adam went on


def test_where_objects_on_a_dataset_that_does_not_say_is_refused(tmp_path):
    # a dataset recorded before the field: episode.json without objects
    if not BIN:
        pytest.skip("ARMPILOT_BIN not set")
    d = tmp_path / "old"
    subprocess.run([BIN, "record", "--sim", "--task", "2", "--episodes", "3", "--seed", "5", "--out", str(d)],
                   check=True, capture_output=True)
    for f in d.glob("episodes/*/episode.json"):
        meta = json.loads(f.read_text())
        del meta["objects"]
        f.write_text(json.dumps(meta))
    with pytest.raises(SystemExit) as e:
        main(["--data", str(d), "--out", str(tmp_path / "run"), "--preset", "tiny", "--threads", "1",
              "--where-weight", "0.1", "--where-objects", "2"])
    assert "says where its objects stood" in str(e.value), e.value
