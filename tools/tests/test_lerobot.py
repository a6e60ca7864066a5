"""The LeRobotDataset v3.0 converter: what it writes reads back with pyarrow, pandas and
PyAV as the armpilot dataset's values (needs tools/requirements-lerobot.txt and
ARMPILOT_DATASET, a dataset written by `armpilot record`; skipped otherwise)."""

import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
av = pytest.importorskip("av")
pd = pytest.importorskip("pandas")

from armpilot_dataset import Dataset  # noqa: E402
from armpilot_lerobot import convert  # noqa: E402

DATASET = os.environ.get("ARMPILOT_DATASET")


def test_a_converted_dataset_reads_back_as_recorded(tmp_path):
    if not DATASET:
        pytest.skip("ARMPILOT_DATASET not set")
    out = str(tmp_path / "lerobot")
    info = convert(DATASET, out, codec="libx264")
    ds = Dataset(DATASET)
    eps = ds.episodes()
    total = sum(len(e) for e in eps)
    assert info["codebase_version"] == "v3.0"
    assert (info["total_episodes"], info["total_frames"]) == (len(eps), total)
    on_disk = json.load(open(os.path.join(out, "meta/info.json")))
    assert on_disk["features"]["observation.state"]["names"] == ds.joint_names
    assert on_disk["data_path"].format(chunk_index=0, file_index=0) == "data/chunk-000/file-000.parquet"

    data = pq.read_table(os.path.join(out, "data/chunk-000/file-000.parquet")).to_pydict()
    assert len(data["index"]) == total and data["index"] == list(range(total))
    episodes = pq.read_table(os.path.join(out, "meta/episodes/chunk-000/file-000.parquet")).to_pylist()
    tasks = pd.read_parquet(os.path.join(out, "meta/tasks.parquet"))
    start = 0
    for row, ep in zip(episodes, eps):
        n = len(ep)
        assert (row["dataset_from_index"], row["dataset_to_index"], row["length"]) == (start, start + n, n)
        assert row["tasks"] == [ds.meta["tasks"][ep.meta["task"] - 1]]
        assert int(tasks.loc[row["tasks"][0], "task_index"]) == ep.meta["task"] - 1
        state = np.asarray(data["observation.state"][start:start + n], np.float32)
        np.testing.assert_array_equal(state, ep.y.astype(np.float32))
        action = np.asarray(data["action"][start:start + n - 1], np.float32)
        np.testing.assert_array_equal(action, ep.y[1:].astype(np.float32))
        assert data["frame_index"][start:start + n] == list(range(n))
        assert set(data["episode_index"][start:start + n]) == {row["episode_index"]}
        start += n

    # The video holds every picture, in order (lossy: compared loosely).
    with av.open(os.path.join(out, "videos/observation.images.top/chunk-000/file-000.mp4")) as c:
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    assert len(frames) == total
    first = eps[0].image(0).astype(np.float64)
    assert np.abs(frames[0].astype(np.float64) - first).mean() < 12.0
    last = eps[-1].image(len(eps[-1]) - 1).astype(np.float64)
    assert np.abs(frames[-1].astype(np.float64) - last).mean() < 12.0


def test_pushed_commands_are_marked_so_a_lerobot_trainer_can_leave_them_out(tmp_path):
    if not DATASET:
        pytest.skip("ARMPILOT_DATASET not set")
    import shutil
    src = tmp_path / "pushed"
    shutil.copytree(DATASET, src)
    ds = Dataset(str(src))
    ep = ds.episodes()[0]
    csv = os.path.join(ep.path, "steps.csv")
    lines = open(csv).read().splitlines()
    for k in (3, 4, 5):  # steps 3..=5 pushed (flags column 3, bit 8)
        f = lines[1 + k].split(",")
        f[3] = str(int(f[3]) | 8)
        lines[1 + k] = ",".join(f)
    open(csv, "w").write("\n".join(lines) + "\n")
    out = str(tmp_path / "lerobot")
    info = convert(str(src), out, codec="libx264")
    assert info["features"]["armpilot.action_pushed"]["dtype"] == "int64"
    data = pq.read_table(os.path.join(out, "data/chunk-000/file-000.parquet")).to_pydict()
    n = len(ep)
    # row i's action is step i+1's command: pushed for rows 2..=4
    assert data["armpilot.action_pushed"][:n] == [1 if k in (2, 3, 4) else 0 for k in range(n)]
    assert sum(data["armpilot.action_pushed"]) == 3
