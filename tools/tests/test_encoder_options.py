"""The encoder's options for where small objects are (``--coord-conv``, ``--keypoints K``):
the keypoints' soft-argmax, the coordinate channels, and a bundle of such an encoder
through the exporter, onnxruntime and (with ARMPILOT_BIN) `armpilot check`."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch

TOOLS = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(TOOLS))
from armpilot_export.export import export_bundle  # noqa: E402
from armpilot_export.model import ArmPilotNet, Config, Encoder, init_seeded  # noqa: E402

SMALL = dict(latent_size=16, lstm_cells=16, components=3, conv_channels=(4, 8, 8, 16))


def test_a_sharp_keypoint_reads_where_its_map_peaks():
    enc = Encoder(Config(**SMALL, keypoints=2))
    side = 128 // 2 ** Config.KEYPOINT_STAGE
    with torch.no_grad():
        enc.kp.weight.zero_()
        enc.kp.bias.zero_()
        enc.kp.weight[0, 0] = 1.0  # keypoint 0 reads map 0, keypoint 1 map 3
        enc.kp.weight[1, 3] = 1.0
        enc.kp_log_temp.fill_(math.log(40.0))
    maps = torch.zeros(1, 8, side, side)
    maps[0, 0, 5, 20] = 1.0   # row 5, column 20
    maps[0, 3, 30, 2] = 1.0   # row 30, column 2
    xy = enc.expected_xy(maps)[0].detach().numpy()

    def at(i):
        return (i + 0.5) / side * 2.0 - 1.0
    # a softmax of one lit pixel among side² at sharpness 40: its weight e^40/(e^40+1023)
    assert np.allclose(xy, [at(20), at(5), at(2), at(30)], atol=1e-3), xy
    # flat maps: the keypoint sits in the middle of the picture
    assert np.allclose(enc.expected_xy(torch.zeros(1, 8, side, side))[0].detach().numpy(), 0.0, atol=1e-6)


def test_the_latents_last_values_are_the_keypoints_places():
    cfg = Config(**SMALL, keypoints=3)
    enc = Encoder(cfg).eval()
    assert enc.mean.out_features == cfg.latent_size - 6 and enc.logvar.out_features == cfg.latent_size
    maps = []
    relus = [m for m in enc.conv if isinstance(m, torch.nn.LeakyReLU)]
    relus[Config.KEYPOINT_STAGE - 1].register_forward_hook(lambda m, i, o: maps.append(o))
    x = torch.rand(2, 3, 128, 128) * 2 - 1
    with torch.no_grad():
        mean, logvar = enc(x)
        xy = enc.expected_xy(maps[0])
    assert mean.shape == (2, cfg.latent_size) and logvar.shape == (2, cfg.latent_size)
    assert torch.equal(mean[:, -6:], xy)
    assert xy.abs().max() <= 1.0 and (xy[0] - xy[1]).abs().max() > 1e-3  # sharp from the start


def test_the_coordinate_channels_are_each_pixels_x_and_y():
    enc = Encoder(Config(**SMALL, coord_conv=True))
    c = enc.coords[0]
    assert c.shape == (2, 128, 128) and enc.conv[0].in_channels == 5
    half = 1.0 / 128
    assert torch.allclose(c[0, 7, :3], torch.tensor([-1 + half, -1 + 3 * half, -1 + 5 * half]))  # x along a row
    assert torch.allclose(c[1, :3, 7], torch.tensor([-1 + half, -1 + 3 * half, -1 + 5 * half]))  # y down a column
    assert torch.allclose(c[0, :, 0], c[0, 0, 0].expand(128))  # x the same down a column
    # not in the state: a checkpoint of this encoder holds only weights
    assert "coords" not in enc.state_dict()


def test_a_bundle_of_such_an_encoder_takes_the_picture_alone_and_replays(tmp_path):
    cfg = Config(**SMALL, coord_conv=True, keypoints=4, pose_input=True)
    net = init_seeded(ArmPilotNet(cfg), 3)
    ckpt = tmp_path / "kp.pt"
    torch.save({"model": net.state_dict(), "config": asdict(cfg)}, ckpt)
    out = tmp_path / "bundle"
    export_bundle(str(out), seed=3, checkpoint=str(ckpt), name="kp", verbose=False)
    g = onnx.load(str(out / "encoder.onnx"))
    ops = {n.op_type for n in g.graph.node}
    assert "Softmax" in ops and "Concat" in ops, ops
    assert [d.dim_value for d in g.graph.input[0].type.tensor_type.shape.dim] == [1, 3, 128, 128]
    # onnxruntime computes what torch does, on a picture with a bright patch moved about
    sess = ort.InferenceSession(str(out / "encoder.onnx"))
    net.eval()
    outs = []
    for col in (10, 90):
        x = -np.ones((1, 3, 128, 128), np.float32)
        x[:, :, 60:70, col:col + 10] = 1.0
        got = sess.run(["mean"], {"image": x})[0]
        with torch.no_grad():
            want = net.encoder(torch.from_numpy(x))[0].numpy()
        assert np.abs(got - want).max() < 1e-4 * max(1.0, np.abs(want).max())
        outs.append(got)
    assert np.abs(outs[0] - outs[1]).max() > 1e-3  # the latent sees where the patch is
    binary = os.environ.get("ARMPILOT_BIN")
    if binary:  # tract runs the Softmax, the constant channels and the golden vectors
        r = subprocess.run([binary, "check", str(out)], capture_output=True, text=True)
        assert r.returncode == 0, r.stdout + r.stderr
