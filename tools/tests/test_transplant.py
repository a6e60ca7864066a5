"""A bundle's controller moved onto another encoder (``--init-bundle DIR --encoder-from
STATE``, armpilot_train.transplant): the map's fit, and a run that starts from it.

The run tests need the Rust recorder (ARMPILOT_BIN, as test_train.py)."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_train.train import main  # noqa: E402
from armpilot_train.transplant import fit  # noqa: E402

BIN = os.environ.get("ARMPILOT_BIN")
MODEL = ["--preset", "tiny", "--threads", "1", "--pose-input", "--pose-residual", "--mu-scale-us", "40",
         "--pose-gain", "10", "--motion-input", "--val", "0.5", "--armpilot", BIN or "armpilot"]


def test_the_map_is_the_linear_part_the_new_latent_shares():
    rng = np.random.default_rng(0)
    z_new = rng.normal(size=(600, 16))
    m_true = rng.normal(size=(16, 16))
    m, r2 = fit(z_new, z_new @ m_true + 0.01 * rng.normal(size=(600, 16)))
    assert np.abs(m - m_true).max() < 0.05 and r2 > 0.99
    _, r2 = fit(z_new, rng.normal(size=(600, 16)))  # nothing in common
    assert r2 < 0.1


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two tiny runs (their bundles and checkpoints) on a tiny dataset, with other seeds."""
    if not BIN:
        pytest.skip("ARMPILOT_BIN not set")
    root = tmp_path_factory.mktemp("tp")
    data = str(root / "demos")
    subprocess.run([BIN, "record", "--sim", "--task", "1", "--episodes", "2", "--seed", "9", "--out", data],
                   check=True, capture_output=True)
    for seed in ("0", "1"):
        main(["--data", data, "--out", str(root / f"run{seed}"), "--seed", seed] + MODEL)
    return data, root


def controller_out(bundle, latent):
    import onnxruntime as ort
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    ctx = ort.InferenceSession(os.path.join(bundle, "context.onnx"), opts)
    inp = ctx.get_inputs()[0]  # the features; the graph reads their latent block
    x = np.zeros((1, inp.shape[1]), np.float32)
    x[0, :latent.shape[1]] = latent
    return ctx.run(None, {inp.name: x})[0]


def test_a_controller_moved_onto_its_own_encoder_is_unchanged_and_onto_another_starts_near(runs, tmp_path):
    data, root = runs
    src = str(root / "run0" / "bundle")
    same = str(tmp_path / "same")
    main(["--data", data, "--out", same, "--init-bundle", src, "--encoder-from",
          str(root / "run0" / "state.pt"), "--ctl-epochs", "0"] + MODEL)
    st = torch.load(os.path.join(same, "state.pt"), weights_only=False)["run"]
    assert st["transplant"]["r2"] > 0.999, st["transplant"]
    r = subprocess.run([BIN, "check", os.path.join(same, "bundle")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    # on the latents the pictures give (the map is fitted there, not on every vector)
    lat = torch.load(os.path.join(same, "latents.pt"), weights_only=False)["latents"][0]
    for i in (0, len(lat) // 2, len(lat) - 1):
        z = lat[i:i + 1].numpy().astype(np.float32)
        a, b = controller_out(src, z), controller_out(os.path.join(same, "bundle"), z)
        assert np.abs(a - b).max() < 1e-2 * np.abs(a).max()  # the identity, up to the ridge
    # onto the other run's encoder: its latents are not the bundle's, the map explains part
    other = str(tmp_path / "other")
    main(["--data", data, "--out", other, "--init-bundle", src, "--encoder-from",
          str(root / "run1" / "state.pt"), "--ctl-epochs", "0"] + MODEL)
    t = torch.load(os.path.join(other, "state.pt"), weights_only=False)["run"]["transplant"]
    assert t["r2"] < st["transplant"]["r2"] and t["encoder_from"].endswith("run1/state.pt")
    # the moved controller on the new latents computes nearer what the bundle's did on its
    # own than the bundle's does on the new latents unmapped
    old = torch.load(os.path.join(same, "latents.pt"), weights_only=False)["latents"][0]
    new = torch.load(os.path.join(other, "latents.pt"), weights_only=False)["latents"][0]
    err_mapped, err_raw = 0.0, 0.0
    for i in range(0, len(old), max(1, len(old) // 8)):
        zo, zn = (v[i:i + 1].numpy().astype(np.float32) for v in (old, new))
        want = controller_out(src, zo)
        err_mapped += np.abs(controller_out(os.path.join(other, "bundle"), zn) - want).mean()
        err_raw += np.abs(controller_out(src, zn) - want).mean()
    assert err_mapped < 0.5 * err_raw, (err_mapped, err_raw)
    import onnxruntime as ort
    img = np.random.default_rng(1).uniform(-1, 1, (1, 3, 128, 128)).astype(np.float32)
    enc = [ort.InferenceSession(os.path.join(d, "encoder.onnx")).run(None, {"image": img})[0]
           for d in (str(root / "run1" / "bundle"), os.path.join(other, "bundle"))]
    assert np.abs(enc[0] - enc[1]).max() < 1e-4  # the bundle now has run1's encoder


def test_bad_transplants_are_refused_naming_what(runs, tmp_path):
    data, root = runs
    src = str(root / "run0" / "bundle")
    with pytest.raises(SystemExit) as e:
        main(["--data", data, "--out", str(tmp_path / "a"), "--encoder-from",
              str(root / "run1" / "state.pt")] + MODEL)
    assert "--encoder-from" in str(e.value) and "--init-bundle" in str(e.value)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(SystemExit) as e:
        main(["--data", data, "--out", str(tmp_path / "b"), "--init-bundle", src, "--encoder-from",
              str(junk)] + MODEL)
    assert "junk.pt: not a training checkpoint" in str(e.value)


CROP = "0.0625,0.275,0.7625,0.8417"


def test_onto_an_encoder_of_cropped_pictures_through_a_twin_recording(runs, tmp_path):
    """The bundle reads the whole frame, the new encoder a crop: the ridge pairs each
    cropped picture with the same frame of the uncropped twin (the same recording), and the
    moved bundle says the crop and passes `check`."""
    data, root = runs
    src = str(root / "run0" / "bundle")
    cropped = str(tmp_path / "demos-c")
    subprocess.run([BIN, "record", "--sim", "--task", "1", "--episodes", "2", "--seed", "9", "--out", cropped,
                    "--crop", CROP], check=True, capture_output=True)
    main(["--data", cropped, "--out", str(tmp_path / "runc"), "--seed", "0"] + MODEL)
    enc = str(tmp_path / "runc" / "state.pt")
    with pytest.raises(SystemExit) as e:  # the bundle's encoder would read pictures it never saw
        main(["--data", cropped, "--out", str(tmp_path / "x"), "--init-bundle", src, "--encoder-from", enc,
              "--ctl-epochs", "0"] + MODEL)
    assert "--twin-data" in str(e.value) and "cropped to" in str(e.value)
    with pytest.raises(SystemExit) as e:  # nor can it start on them without a new encoder
        main(["--data", cropped, "--out", str(tmp_path / "y"), "--init-bundle", src, "--ctl-epochs", "0"] + MODEL)
    assert "cropped to" in str(e.value) and "--encoder-from" in str(e.value)
    moved = str(tmp_path / "moved")
    main(["--data", cropped, "--out", moved, "--init-bundle", src, "--encoder-from", enc,
          "--twin-data", data, "--ctl-epochs", "0"] + MODEL)
    t = torch.load(os.path.join(moved, "state.pt"), weights_only=False)["run"]["transplant"]
    assert t["twin"] and np.isfinite(t["r2"]), t
    import tomllib
    with open(os.path.join(moved, "bundle", "manifest.toml"), "rb") as f:
        assert tomllib.load(f)["image"]["crop"] == [float(v) for v in CROP.split(",")]
    r = subprocess.run([BIN, "check", os.path.join(moved, "bundle")], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    # distilled, the teacher is the bundle as it was, on its own latents of the twin's frames
    taught = str(tmp_path / "taught")
    main(["--data", cropped, "--out", taught, "--init-bundle", src, "--encoder-from", enc,
          "--twin-data", data, "--ctl-epochs", "1", "--distill-weight", "1"] + MODEL)
    st = torch.load(os.path.join(taught, "state.pt"), weights_only=False)
    assert st["run"]["twin_teacher"] and st["run"]["epoch"] == 1
    teacher = torch.load(os.path.join(taught, "teacher.pt"), weights_only=True)
    first = torch.load(str(root / "run0" / "state.pt"), weights_only=False)["model"]
    w = "cells.0.linear.weight"
    assert torch.allclose(teacher[w], first["controller." + w], atol=1e-5)  # not the moved one
    assert not torch.allclose(teacher[w], st["model"]["controller." + w], atol=1e-3)
    tl = torch.load(os.path.join(taught, "twin_latents.pt"), weights_only=False)["latents"]
    mine = torch.load(os.path.join(root / "run0", "latents.pt"), weights_only=False)["latents"]
    assert len(tl) == len(mine) and all(torch.allclose(a, b, atol=1e-4) for a, b in zip(tl, mine))
    with pytest.raises(SystemExit) as e:
        main(["--data", cropped, "--out", str(tmp_path / "t"), "--twin-latents-from", "x.pt"] + MODEL)
    assert "--twin-latents-from" in str(e.value) and "--twin-data" in str(e.value)
    # a twin that is another recording (other seeds), or itself cropped, is refused
    other = str(tmp_path / "demos-8")
    subprocess.run([BIN, "record", "--sim", "--task", "1", "--episodes", "2", "--seed", "8", "--out", other],
                   check=True, capture_output=True)
    with pytest.raises(SystemExit) as e:
        main(["--data", cropped, "--out", str(tmp_path / "z"), "--init-bundle", src, "--encoder-from", enc,
              "--twin-data", other, "--ctl-epochs", "0"] + MODEL)
    assert "--twin-data" in str(e.value) and "expected the same recordings" in str(e.value)
    with pytest.raises(SystemExit) as e:
        main(["--data", cropped, "--out", str(tmp_path / "w"), "--init-bundle", src, "--encoder-from", enc,
              "--twin-data", cropped, "--ctl-epochs", "0"] + MODEL)
    assert "--twin-data" in str(e.value) and "record the twin with the bundle's crop" in str(e.value)
    with pytest.raises(SystemExit) as e:  # and an uncropped run's encoder cannot go with cropped data
        main(["--data", cropped, "--out", str(tmp_path / "v"), "--init-bundle", src, "--encoder-from",
              str(root / "run1" / "state.pt"), "--twin-data", data, "--ctl-epochs", "0"] + MODEL)
    assert "its encoder learnt pictures cropped to [0.0, 0.0, 1.0, 1.0]" in str(e.value)
    with pytest.raises(SystemExit) as e:  # nor start from its VAE-GAN
        main(["--data", cropped, "--out", str(tmp_path / "u"), "--init-from", str(root / "run1" / "state.pt"),
              "--ctl-epochs", "0"] + MODEL)
    assert "its VAE-GAN learnt pictures cropped to [0.0, 0.0, 1.0, 1.0]" in str(e.value)


def test_onto_an_encoder_with_coordinates_and_keypoints_whose_options_come_with_it(runs, tmp_path):
    """A VAE-GAN of ``--coord-conv --keypoints 4``; the bundle's controller moved onto it
    without those flags (its state.pt carries them), stopped after the latents and resumed:
    the moved run saves and exports that encoder, which `armpilot check` accepts."""
    data, root = runs
    src = str(root / "run0" / "bundle")
    with pytest.raises(SystemExit) as e:  # the flags shape a new encoder; a bundle has its own
        main(["--data", data, "--out", str(tmp_path / "x"), "--init-bundle", src, "--keypoints", "4"] + MODEL)
    assert "--keypoints" in str(e.value) and "--encoder-from" in str(e.value)
    with pytest.raises(SystemExit) as e:
        main(["--data", data, "--out", str(tmp_path / "y"), "--keypoints", "65"] + MODEL)
    assert "--keypoints 65: expected 0..=64" in str(e.value)
    vg = str(tmp_path / "vg")
    with pytest.raises(SystemExit) as e:
        main(["--data", data, "--out", vg, "--seed", "2", "--coord-conv", "--keypoints", "4",
              "--stop-after", "vaegan"] + MODEL)
    assert e.value.code == 0
    cfg = torch.load(os.path.join(vg, "state.pt"), weights_only=False)["config"]
    assert cfg["coord_conv"] and cfg["keypoints"] == 4
    moved = str(tmp_path / "moved")
    args = ["--data", data, "--out", moved, "--init-bundle", src, "--encoder-from",
            os.path.join(vg, "state.pt"), "--ctl-epochs", "1"] + MODEL
    with pytest.raises(SystemExit) as e:
        main(args + ["--stop-after", "latents"])
    assert e.value.code == 0
    main(["--data", data, "--out", moved, "--resume", "--ctl-epochs", "1"] + MODEL)
    s = torch.load(os.path.join(moved, "state.pt"), weights_only=False)
    assert s["config"]["coord_conv"] and s["config"]["keypoints"] == 4 and s["run"]["epoch"] == 1
    assert s["model"]["encoder.kp.weight"].shape[0] == 4
    vg_w = torch.load(os.path.join(vg, "state.pt"), weights_only=False)["model"]["encoder.kp.weight"]
    assert torch.equal(s["model"]["encoder.kp.weight"], vg_w)  # the controller trained, not the encoder
    import onnx
    g = onnx.load(os.path.join(moved, "bundle", "encoder.onnx"))
    assert "Softmax" in {n.op_type for n in g.graph.node}
    r = subprocess.run([BIN, "check", os.path.join(moved, "bundle")], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
