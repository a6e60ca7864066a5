"""An ensemble bundle computes what its members compute, side by side."""

from __future__ import annotations

import os
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch

TOOLS = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(TOOLS))

from armpilot_export.export import export_bundle  # noqa: E402
from armpilot_export.hoist import open_controller  # noqa: E402
from armpilot_export.model import ArmPilotNet, Config, init_seeded  # noqa: E402
from armpilot_train import ensemble, from_bundle  # noqa: E402

BIN = os.environ.get("ARMPILOT_BIN")
CONV = (4, 8, 8, 16)
CFG = Config(conv_channels=CONV, pose_input=True, pose_residual=True, pose_center=0.75, pose_gain=10.0,
             motion_input=True, dropout=0.1)
STATE = ["h0", "c0", "h1", "c1", "h2", "c2"]


def member(tmp: Path, name: str, ctl_seed: int, enc_seed: int = 1) -> Path:
    """A bundle whose encoder is seed ``enc_seed``'s and controller seed ``ctl_seed``'s."""
    net = init_seeded(ArmPilotNet(CFG), ctl_seed)
    net.encoder.load_state_dict(init_seeded(ArmPilotNet(CFG), enc_seed).encoder.state_dict())
    export_bundle(tmp / name, seed=0, verbose=False, bias=3.0, net=net)
    return tmp / name


def run(ctl, feats, state):
    names = ["mu", "sigma_raw", "alpha_logits"] + [s + "_out" for s in STATE] + ["motion_out"]
    feeds = {"features": feats, **dict(zip(STATE + ["motion"], state))}
    return dict(zip(names, ctl.run(names, feeds)))


def test_an_ensemble_is_its_members_side_by_side(tmp_path):
    a, b = member(tmp_path, "a", 2), member(tmp_path, "b", 3)
    out = tmp_path / "ens"
    ensemble.main([str(out), str(a), str(b), "--conv", ",".join(map(str, CONV))]
                  + (["--armpilot", BIN] if BIN else []))
    m = tomllib.loads((out / "manifest.toml").read_text())
    assert m["mdn"]["members"] == 2 and m["mdn"]["components"] == 100
    assert [s["size"] for s in m["controller"]["state"]] == [200] * 6 + [13]
    assert not (tmp_path / "ens.partial").exists()
    ens, ca, cb = (open_controller(d) for d in (out, a, b))
    rng = np.random.default_rng(4)
    n = CFG.feature_size
    sa = [np.zeros((1, 100), np.float32) for _ in STATE] + [np.zeros((1, 13), np.float32)]
    sb = [s.copy() for s in sa]
    se = [np.zeros((1, 200), np.float32) for _ in STATE] + [np.zeros((1, 13), np.float32)]
    for step in range(12):  # two ticks of six joints, every member's state carried
        feats = (rng.standard_normal((1, n)) * 0.5).astype(np.float32)
        feats[0, n - 6:] = 0.0
        feats[0, n - 6 + step % 6] = 1.0
        oa, ob, oe = run(ca, feats, sa), run(cb, feats, sb), run(ens, feats, se)
        for k in ("mu", "sigma_raw", "alpha_logits"):
            assert np.abs(oe[k] - np.concatenate([oa[k], ob[k]], axis=1)).max() < 1e-5, (step, k)
        for s in STATE:
            assert np.abs(oe[s + "_out"] - np.concatenate([oa[s + "_out"], ob[s + "_out"]], axis=1)).max() < 1e-5
        assert np.abs(oe["motion_out"] - oa["motion_out"]).max() < 1e-6
        sa = [oa[s + "_out"] for s in STATE] + [oa["motion_out"]]
        sb = [ob[s + "_out"] for s in STATE] + [ob["motion_out"]]
        se = [oe[s + "_out"] for s in STATE] + [oe["motion_out"]]
    assert np.abs(sa[0] - sb[0]).max() > 1e-3  # the members do differ
    # an ensemble is not a starting point for training: the error says what to use
    with pytest.raises(SystemExit) as e:
        from_bundle.load(init_seeded(ArmPilotNet(CFG), 0), str(out), 1.0)
    assert "ensemble of 2" in str(e.value) and "members" in str(e.value)


def test_members_must_share_the_encoder(tmp_path):
    a, c = member(tmp_path, "a", 2), member(tmp_path, "c", 3, enc_seed=5)
    out = tmp_path / "ens"
    with pytest.raises(SystemExit) as e:
        ensemble.main([str(out), str(a), str(c), "--conv", ",".join(map(str, CONV))])
    assert str(c) in str(e.value) and "encoder differs" in str(e.value)
    assert not out.exists()
    with pytest.raises(SystemExit) as e:
        ensemble.main([str(out), str(a)])
    assert "two or more" in str(e.value)


def test_members_of_other_networks_are_refused(tmp_path):
    net = ArmPilotNet(CFG)
    with pytest.raises(ValueError):
        ensemble.EnsembleController([net.controller])
    other = ArmPilotNet(Config(conv_channels=CONV, pose_input=True, motion_input=True))
    with pytest.raises(ValueError) as e:
        ensemble.EnsembleController([net.controller, other.controller])
    assert "member 1" in str(e.value)
    with torch.no_grad():
        assert ensemble.EnsembleController([net.controller, net.controller]).cfg.lstm_cells == 200
