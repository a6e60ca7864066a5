"""``--init-from STATE`` (armpilot_train.init_from): a run goes on from another run's VAE-GAN
and controller — its controller widened by a zero pose block when ``--pose-input`` is new —
and refuses a controller it cannot take.

Needs the Rust recorder (ARMPILOT_BIN, as test_train.py)."""

import os
import subprocess
import sys

import pytest
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_train.train import main  # noqa: E402

BIN = os.environ.get("ARMPILOT_BIN")


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    """A tiny dataset and a tiny run on it without the pose block, to the controller's end."""
    if not BIN:
        pytest.skip("ARMPILOT_BIN not set")
    root = tmp_path_factory.mktemp("if")
    d = str(root / "demos")
    subprocess.run([BIN, "record", "--sim", "--task", "4", "--episodes", "3", "--seed", "5", "--out", d],
                   check=True, capture_output=True)
    out = str(root / "first")
    with pytest.raises(SystemExit) as e:
        main(["--data", d, "--out", out, "--preset", "tiny", "--threads", "1", "--val", "0.34",
              "--stop-after", "controller"])
    assert e.value.code == 0
    return d, os.path.join(out, "state.pt")


def test_a_run_goes_on_from_another_runs_weights_its_controller_widened_for_the_pose(first, tmp_path):
    d, state = first
    out = str(tmp_path / "next")
    with pytest.raises(SystemExit) as e:
        main(["--data", d, "--out", out, "--preset", "tiny", "--threads", "1", "--val", "0.34",
              "--pose-input", "--init-from", state, "--ctl-epochs", "0", "--stop-after", "controller"])
    assert e.value.code == 0
    old = torch.load(state, weights_only=False)
    new = torch.load(os.path.join(out, "state.pt"), weights_only=False)
    assert new["run"]["init_from"] == os.path.abspath(state)
    assert new["run"]["images"] == old["run"]["images"]  # the VAE-GAN's, not trained again
    for k, v in old["model"].items():
        w = new["model"][k]
        if k.startswith("encoder.") or k.startswith("generator.") or w.shape == v.shape:
            assert torch.equal(w, v), k
        else:  # a widened input: the old columns kept, the pose block's all zero
            kept = w[:, w.abs().sum(0) > 0]
            assert w.shape[1] > v.shape[1] and torch.equal(kept, v), k
    for k in ("opt_e", "opt_g", "opt_d"):
        assert new[k]["state"].keys() == old[k]["state"].keys()


def test_a_controller_with_a_pose_block_is_not_taken_without_one(first, tmp_path):
    d, state = first
    posed = str(tmp_path / "posed")
    with pytest.raises(SystemExit):
        main(["--data", d, "--out", posed, "--preset", "tiny", "--threads", "1", "--val", "0.34",
              "--pose-input", "--init-from", state, "--ctl-epochs", "0", "--stop-after", "controller"])
    with pytest.raises(SystemExit) as e:
        main(["--data", d, "--out", str(tmp_path / "bare"), "--preset", "tiny", "--threads", "1",
              "--init-from", os.path.join(posed, "state.pt"), "--ctl-epochs", "0"])
    assert "its controller takes a pose block; add --pose-input" in str(e.value)
