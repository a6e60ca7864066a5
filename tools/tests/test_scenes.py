"""``--scenes``: short unmarked episodes (``armpilot record --sim --scene-seconds``) add
pictures and places to the VAE-GAN stage alone. They never reach the controller's split,
the where head labels every picture of theirs, a run remembers them for ``--resume``, and
what cannot be scenes is refused naming the flag.

The run tests need the Rust recorder (ARMPILOT_BIN, as test_train.py)."""

import copy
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
from armpilot_train.where import OBJECT_UNIT_MM, object_labels  # noqa: E402

BIN = os.environ.get("ARMPILOT_BIN")


def test_a_scene_is_a_training_episode_labelled_on_every_step():
    def ep(at, steps):
        return SimpleNamespace(t_s=np.arange(steps) / 30.0, meta={"task": 1},
                               objects=[{"kind": "wrap", "at_mm": at, "yaw_deg": 0.0}])
    eps = [ep([200.0, 0.0], 90), ep([999.0, 0.0], 90), ep([220.0, 0.0], 15), ep([240.0, 0.0], 15)]
    seq = [[data.Sequence(0, 0, np.arange(2), np.zeros((2, 2)), np.zeros((2, 2)), np.ones(2, bool))]]
    table, train = object_labels(data.Split(eps, seq, [], scenes=2), 1.0)
    assert train.tolist() == [True, False, True, True], "the scenes train; the validation episode not"
    # the task's mean over the training episode and the two scenes: x 220
    assert np.allclose(table[2][:, 0], 0.0) and np.allclose(table[3][:, 0], 20.0 / OBJECT_UNIT_MM)
    assert not np.isnan(table[3][:, :2]).any(), "a 0.5 s scene: every step within the first second"
    assert np.isnan(table[0][30:]).all(), "the demonstration's later steps are not"


def record(out, task, n, seed, *extra):
    subprocess.run([BIN, "record", "--sim", "--task", str(task), "--episodes", str(n), "--seed", str(seed),
                    "--threads", "1", "--out", str(out), *extra], check=True, capture_output=True)
    return str(out)


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    """Two T1 demonstrations that do not say where their objects stood, and four T1 scenes
    of 0.3 s that do."""
    if not BIN:
        pytest.skip("ARMPILOT_BIN not set")
    root = tmp_path_factory.mktemp("scenes")
    demos = record(root / "demos", 1, 2, 9)
    for f in (root / "demos").glob("episodes/*/episode.json"):
        meta = json.loads(f.read_text())
        del meta["objects"]
        f.write_text(json.dumps(meta))
    return demos, record(root / "scenes", 1, 4, 10, "--scene-seconds", "0.3")


def test_with_scenes_appends_pictures_and_leaves_the_controllers_split(sets):
    demos, scenes = sets
    split = data.load(demos, 4.0, 8, 0.5, 0)
    v = data.with_scenes(split, [scenes], demos)
    assert (v.scenes, len(v.episodes)) == (4, len(split.episodes) + 4)
    assert v.train is split.train and v.val is split.val
    assert all(e.meta["outcome"] == "unmarked" and len(e) <= 10 for e in v.episodes[-4:])
    with pytest.raises(SystemExit) as e:
        data.with_scenes(split, [scenes], demos, only_task=2)
    assert f"--scenes {scenes}: no episodes of task 3" in str(e.value)


def test_the_scenes_alone_teach_the_where_head_and_a_resume_needs_them(sets, tmp_path, capsys):
    demos, scenes = sets
    out = str(tmp_path / "run")
    args = ["--data", demos, "--out", out, "--preset", "tiny", "--threads", "1", "--val", "0.5",
            "--where-weight", "0.1", "--where-objects", "2", "--stop-after", "vaegan"]
    with pytest.raises(SystemExit) as e:  # the demonstrations say nothing: no labels without scenes
        main(args + ["--vaegan-images", "64"])
    assert "says where its objects stood" in str(e.value)
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(args + ["--vaegan-images", "64", "--scenes", scenes])
    assert e.value.code == 0
    pictures = sum(len(ep) for ep in data.with_scenes(data.load(demos, 4.0, 8, 0.5, 0), [scenes], demos)
                   .episodes[-4:])
    assert f"the VAE-GAN also on 4 scenes ({pictures} pictures)" in capsys.readouterr().out
    s = torch.load(os.path.join(out, "state.pt"), weights_only=False)
    assert s["run"]["scenes"] == [os.path.realpath(scenes)]
    mm = [h["where_us"] for h in s["run"]["history"] if h["stage"] == "vaegan"]
    assert any(np.isfinite(x) and x > 0 for x in mm), "the scenes' pictures carried the head's loss"
    s["run"]["stage"] = "vaegan"  # as if stopped part way
    torch.save(s, os.path.join(out, "state.pt"))
    with pytest.raises(SystemExit) as e:
        main(args + ["--vaegan-images", "96", "--resume"])
    assert f"trained its VAE-GAN with --scenes {os.path.realpath(scenes)}: name them again" in str(e.value)
    with pytest.raises(SystemExit) as e:
        main(args + ["--vaegan-images", "96", "--resume", "--scenes", demos + "/../scenes", scenes])
    assert f"trained its VAE-GAN with --scenes {os.path.realpath(scenes)}, not {demos}/../scenes {scenes}" \
        in str(e.value), e.value
    with pytest.raises(SystemExit) as e:
        main(args + ["--vaegan-images", "96", "--resume", "--scenes", scenes])
    assert e.value.code == 0


def test_what_cannot_be_scenes_is_refused_naming_the_flag(sets, tmp_path):
    demos, scenes = sets
    base = ["--data", demos, "--out", str(tmp_path / "run"), "--preset", "tiny", "--threads", "1"]
    for extra, want in ((["--scenes", scenes, "--no-vaegan"], "--scenes trains the VAE-GAN stage"),
                        (["--scenes", demos], f"--scenes {demos}: also one of --data"),
                        (["--scenes", str(tmp_path / "nothing")], f"--scenes {tmp_path / 'nothing'}: not a readable"),
                        (["--places-from", scenes], "--places-from writes the places into a bundle's own latent"),
                        (["--places-gain", "2"], "--places-gain scales the readings of --places-from"),
                        (["--places-gain", "0"], "--places-gain 0.0: expected 0.1..=100"),
                        (["--places-tasks", "1"], "--places-tasks picks the places of --places-from"),
                        (["--places-tasks", "6"], "--places-tasks 6: expected task numbers 1..=5")):
        with pytest.raises(SystemExit) as e:
            main(base + extra)
        assert want in str(e.value), e.value
    other = tmp_path / "other"
    subprocess.run(["cp", "-r", scenes, str(other)], check=True)
    meta = json.loads((other / "dataset.json").read_text())
    meta["fps"] = 15
    (other / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(SystemExit) as e:
        main(base + ["--scenes", str(other)])
    assert f"--scenes {other}: dataset.json 'fps' differs" in str(e.value), e.value


def test_places_fold_the_scenes_ridge_into_the_least_read_latent_dimensions(sets, tmp_path):
    # --places-from (places.py): the chosen dimensions of the new latent are the ridge's
    # reading of the old one, the rest unchanged, the controller's columns for them zeroed.
    from armpilot_export.model import ArmPilotNet, init_seeded
    from armpilot_train import places
    from armpilot_train.args import parse
    _, scenes = sets
    a = parse(["--data", scenes, "--out", str(tmp_path / "run"), "--preset", "tiny"])
    net = init_seeded(ArmPilotNet(a.cfg), 0)
    lat = a.cfg.latent_size
    with torch.no_grad():  # four dimensions the controller does not read: the ones to take
        for c in net.controller.cells:
            c.linear.weight[:, [5, 6, 7, 8]] = 0.0
    old = copy.deepcopy(net.encoder).eval()
    Z, T, S, Y = places.read_scenes(old, [scenes], "cpu")
    assert len(set(S)) == 4 and set(T.tolist()) == {1} and "wrap@0" in Y[0] and "plate@1" in Y[0]
    twice, old_net = copy.deepcopy(net), copy.deepcopy(net)
    info = places.fold(net, [scenes], 0, "cpu")
    dims = info["dims"]
    assert places.fold(twice, [scenes], 0, "cpu", gain=3.0)["dims"] == dims
    with pytest.raises(SystemExit) as e:  # --places-tasks 2: the T1 scenes have none of its places
        places.fold(copy.deepcopy(old_net), [scenes], 0, "cpu", tasks={1, 2})
    assert "--places-tasks 2: the scenes of --places-from hold no episode of task 2" in str(e.value), e.value
    assert dims == [5, 6, 7, 8], "T1: the wrap's and the plate's x, y, where the controller reads least"
    assert [p["place"] for p in info["places"]] == ["plate@1", "wrap@0"]
    ep = data.Dataset(scenes).episodes()[0]
    x = torch.from_numpy(data.normalise(np.stack([ep.image(0)])))
    with torch.no_grad():
        z_old = old(x)[0][0].numpy().astype(np.float64)
        z_new = net.encoder.eval()(x)[0][0].numpy().astype(np.float64)
    rest = [d for d in range(a.cfg.latent_size) if d not in dims]
    assert np.allclose(z_new[rest], z_old[rest], atol=1e-5), "the other dimensions as they were"
    # the reading: the same ridge, fitted again, applied to the old latent
    k = 0
    for p in info["places"]:
        name = p["place"]
        Yn = np.array([y[name] for y in Y])
        W, b, _, _, _, _ = places.fit_one(Z, Yn, places.held_mask(S, 0))
        assert np.allclose(z_new[dims[k:k + 2]], info["scale"] * (W @ z_old + b), atol=1e-3)
        k += 2
    with torch.no_grad():
        z_3 = twice.encoder.eval()(x)[0][0].numpy().astype(np.float64)
    assert np.allclose(z_3[dims], 3.0 * z_new[dims], atol=1e-4) and np.allclose(z_3[rest], z_new[rest])
    for c in net.controller.cells:
        assert c.linear.weight[:, :lat][:, dims].abs().max() == 0.0
        assert c.linear.weight[:, :lat][:, rest].abs().max() > 0.0


def test_a_run_from_a_bundle_with_places_exports_them_in_its_encoder(sets, tmp_path):
    import onnxruntime as ort
    demos, scenes = sets
    model = ["--preset", "tiny", "--threads", "1", "--val", "0.5", "--armpilot", BIN]
    main(["--data", demos, "--out", str(tmp_path / "first")] + model)
    src = str(tmp_path / "first" / "bundle")
    out = str(tmp_path / "placed")
    main(["--data", demos, "--out", out, "--init-bundle", src, "--places-from", scenes, "--ctl-epochs", "1"]
         + model)
    st = torch.load(os.path.join(out, "state.pt"), weights_only=False)["run"]
    dims = st["places"]["dims"]
    assert len(dims) == 4 and st["places"]["scenes"] == 4
    r = subprocess.run([BIN, "check", os.path.join(out, "bundle")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    manifest = open(os.path.join(out, "bundle", "manifest.toml")).read()
    assert "the objects' places read into 4 of its latent's dimensions from 4 scenes" in manifest
    # the runtime holds them from the task's first tick (format 4), as the latents were
    assert "format_version = 4" in manifest and f"latched = [{', '.join(map(str, dims))}]" in manifest
    lat = torch.load(os.path.join(out, "latents.pt"), weights_only=False)["latents"]
    from armpilot_train.util import latch
    for z, h in zip(lat, latch(lat, dims)):
        assert torch.equal(h[:, dims], z[:1, dims].expand(len(z), -1)) and torch.equal(h[:, :dims[0]], z[:, :dims[0]])
        assert len(z) > 1 and not torch.equal(z[:, dims], h[:, dims]), "the pictures' own readings vary"
    # a resumed run keeps them latched (the saved config) and exports them again
    main(["--data", demos, "--out", out, "--resume", "--ctl-epochs", "2"] + model)
    again_manifest = open(os.path.join(out, "bundle", "manifest.toml")).read()
    assert f"latched = [{', '.join(map(str, dims))}]" in again_manifest
    img = data.normalise(data.Dataset(scenes).episodes()[2].image(0)[None])
    a, b = (ort.InferenceSession(os.path.join(d, "encoder.onnx")).run(None, {"image": img})[0][0]
            for d in (src, os.path.join(out, "bundle")))
    rest = [d for d in range(len(a)) if d not in dims]
    assert np.abs(a[rest] - b[rest]).max() < 1e-4 and np.abs(a[dims] - b[dims]).max() > 1e-3
    # its latents serve another run of the same fold, at another gain: the places' dimensions
    # scaled, the rest as they were, none encoded again but the one checked
    again = str(tmp_path / "again")
    placed = ["--data", demos, "--init-bundle", src, "--places-from", scenes, "--ctl-epochs", "1"] + model
    main(placed + ["--out", again, "--latents-from", os.path.join(out, "latents.pt"), "--places-gain", "2"])
    z1, z2 = (torch.load(os.path.join(d, "latents.pt"), weights_only=False) for d in (out, again))
    assert z1["places"] == {"dims": dims, "gain": 1.0} and z2["places"] == {"dims": dims, "gain": 2.0}
    for x, y in zip(z1["latents"], z2["latents"]):
        assert torch.allclose(y[:, dims], 2.0 * x[:, dims]) and torch.equal(y[:, rest], x[:, rest])
    st2 = torch.load(os.path.join(again, "state.pt"), weights_only=False)["run"]
    assert st2["latents_reused"] == len(z1["latents"]) and st2["places"]["gain"] == 2.0
    # a file without the places, or another encoder's, is refused naming it
    first = os.path.join(tmp_path, "first", "latents.pt")
    with pytest.raises(SystemExit) as e:
        main(placed + ["--out", str(tmp_path / "x"), "--latents-from", first])
    assert f"--latents-from {first}: its latents hold no places" in str(e.value), e.value
    bad = str(tmp_path / "bad.pt")
    z1["latents"] = [z + 0.01 for z in z1["latents"]]
    torch.save(z1, bad)
    with pytest.raises(SystemExit) as e:
        main(placed + ["--out", str(tmp_path / "y"), "--latents-from", bad])
    assert f"--latents-from {bad}: episode" in str(e.value) and "another encoder's" in str(e.value), e.value


def test_places_refuse_scenes_of_another_crop_and_probes_refuse_latents_files(sets, tmp_path):
    from armpilot_export.model import ArmPilotNet, init_seeded
    from armpilot_train import places, probe_where
    from armpilot_train.args import parse
    demos, scenes = sets
    other = tmp_path / "cropped"
    subprocess.run(["cp", "-r", scenes, str(other)], check=True)
    meta = json.loads((other / "dataset.json").read_text())
    meta["image"]["crop"] = [0.0, 0.25, 0.75, 0.875]
    (other / "dataset.json").write_text(json.dumps(meta))
    a = parse(["--data", scenes, "--out", str(tmp_path / "run"), "--preset", "tiny"])
    net = init_seeded(ArmPilotNet(a.cfg), 0)
    with pytest.raises(SystemExit) as e:
        places.fold(net, [str(other)], 0, "cpu")
    assert f"--places-from {other}: its pictures are cropped to [0.0, 0.25, 0.75, 0.875]" in str(e.value)
    with pytest.raises(SystemExit) as e:
        places.fold(net, [str(tmp_path / "nothing")], 0, "cpu")
    assert "not a readable armpilot dataset" in str(e.value)
    lat = tmp_path / "latents.pt"
    torch.save({"latents": []}, lat)
    with pytest.raises(SystemExit) as e:
        probe_where.main([str(lat), demos, "--scenes", scenes])
    assert "a run's latents.pt holds no scene's latent" in str(e.value)
