"""Convert an armpilot dataset to LeRobotDataset v3.0 (parquet + mp4 + meta/), so LeRobot's
viewer and trainers can read demonstrations recorded with armpilot.

    python -m armpilot_lerobot DATASET OUT [--codec libsvtav1|libx264|mpeg4] [--successes-only]

Needs pyarrow and av (`pip install -r tools/requirements-lerobot.txt`); the trainer does
not. Layout written (one chunk, one data file, one video file — armpilot datasets are far
below LeRobot's 100 MB / 200 MB file sizes per shard at 128x128):

- ``data/chunk-000/file-000.parquet``: one row per step — ``observation.state`` (the
  commanded joints as model values y, manifest order), ``action`` (the next step's
  command; the last step repeats its own), ``timestamp`` (s from the episode's start),
  ``frame_index``, ``episode_index``, ``index`` (global), ``task_index``, and
  ``armpilot.action_pushed`` (1 where that next command was deliberately pushed off the
  demonstrator's — ``record --sim --perturb-us``, DART — so the action is not a teacher's:
  a trainer should use the row as an input only).
- ``videos/observation.images.top/chunk-000/file-000.mp4``: every episode's 128x128
  pictures (the network's view) concatenated at the dataset's fps.
- ``meta/info.json`` (codebase_version ``v3.0``, features, paths, totals),
  ``meta/tasks.parquet`` (task string index -> task_index),
  ``meta/episodes/chunk-000/file-000.parquet`` (per episode: tasks, length,
  dataset_from/to_index, data and video file indices, video from/to timestamps),
  ``meta/stats.json`` (min/max/mean/std/count of the numeric features and the images).

The output directory is written under a temporary name and renamed into place at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from fractions import Fraction

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_dataset import Dataset  # noqa: E402

VIDEO_KEY = "observation.images.top"
PERTURBED = 8  # the dataset's flags bit for a pushed command (src/dataset/mod.rs)
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"


def _stats(a: np.ndarray) -> dict:
    a = np.asarray(a, dtype=np.float64)
    return {"min": a.min(0).tolist(), "max": a.max(0).tolist(), "mean": a.mean(0).tolist(),
            "std": a.std(0).tolist(), "count": [int(a.shape[0])]}


def _open_video(path: str, codec: str, fps: float, w: int, h: int):
    import av

    out = av.open(path, "w")
    s = out.add_stream(codec, rate=Fraction(fps).limit_denominator(1000))
    s.width, s.height, s.pix_fmt = w, h, "yuv420p"
    if codec == "libsvtav1":
        s.options = {"preset": "10", "g": "2"}
    elif codec == "libx264":
        s.options = {"preset": "veryfast", "g": "2"}
    return out, s


def convert(src: str, dst: str, codec: str = "libsvtav1", successes_only: bool = False,
            robot_type: str = "lynxmotion_al5d") -> dict:
    import av
    import pyarrow as pa
    import pyarrow.parquet as pq

    ds = Dataset(src)
    fps = float(ds.meta["fps"])
    w, h = ds.meta["image"]["width"], ds.meta["image"]["height"]
    tasks = list(ds.meta["tasks"])
    names = list(ds.joint_names)
    eps = [e for e in ds.episodes()
           if not successes_only or e.meta.get("outcome") == "success"]
    if not eps:
        raise SystemExit(f"{src}: no episodes to convert")
    tmp = dst.rstrip("/") + ".converting"
    if os.path.exists(tmp):
        shutil.rmtree(tmp)
    for d in ("data/chunk-000", f"videos/{VIDEO_KEY}/chunk-000", "meta/episodes/chunk-000"):
        os.makedirs(os.path.join(tmp, d))
    vpath = os.path.join(tmp, VIDEO_PATH.format(video_key=VIDEO_KEY, chunk_index=0, file_index=0))
    video, stream = _open_video(vpath, codec, fps, w, h)

    cols = {k: [] for k in ("observation.state", "action", "timestamp", "frame_index",
                            "episode_index", "index", "task_index", "armpilot.action_pushed")}
    ep_rows = []
    pixel_sum = np.zeros(3)
    pixel_sq = np.zeros(3)
    pixel_min = np.full(3, 255.0)
    pixel_max = np.zeros(3)
    n_pix = 0
    index = 0
    for e_i, ep in enumerate(eps):
        n = len(ep)
        y = ep.y.astype(np.float32)
        action = np.concatenate([y[1:], y[-1:]])
        flags = np.asarray(ep.flags)
        pushed = (np.concatenate([flags[1:], flags[-1:]]) & PERTURBED) != 0
        t = (ep.t_s - ep.t_s[0]).astype(np.float32)
        task = int(ep.meta["task"]) - 1
        start = index
        for i in range(n):
            img = ep.image(i)
            frame = av.VideoFrame.from_ndarray(img, format="rgb24")
            for pkt in stream.encode(frame):
                video.mux(pkt)
            f = img.reshape(-1, 3).astype(np.float64) / 255.0
            pixel_sum += f.sum(0)
            pixel_sq += (f * f).sum(0)
            pixel_min = np.minimum(pixel_min, f.min(0))
            pixel_max = np.maximum(pixel_max, f.max(0))
            n_pix += f.shape[0]
        cols["observation.state"] += [r for r in y]
        cols["action"] += [r for r in action]
        cols["timestamp"] += t.tolist()
        cols["frame_index"] += list(range(n))
        cols["episode_index"] += [e_i] * n
        cols["index"] += list(range(index, index + n))
        cols["task_index"] += [task] * n
        cols["armpilot.action_pushed"] += pushed.astype(int).tolist()
        index += n
        ep_rows.append({
            "episode_index": e_i, "tasks": [tasks[task]], "length": n,
            "data/chunk_index": 0, "data/file_index": 0,
            "dataset_from_index": start, "dataset_to_index": index,
            f"videos/{VIDEO_KEY}/chunk_index": 0, f"videos/{VIDEO_KEY}/file_index": 0,
            f"videos/{VIDEO_KEY}/from_timestamp": start / fps,
            f"videos/{VIDEO_KEY}/to_timestamp": index / fps,
            "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
            "armpilot/episode": os.path.basename(ep.path),
            "armpilot/outcome": ep.meta.get("outcome", ""),
            "armpilot/seed": int(ep.meta.get("seed") or 0),
        })
    for pkt in stream.encode():
        video.mux(pkt)
    video.close()

    vec = pa.list_(pa.float32(), len(names))
    table = pa.table({
        "observation.state": pa.array([r.tolist() for r in cols["observation.state"]], type=vec),
        "action": pa.array([r.tolist() for r in cols["action"]], type=vec),
        "timestamp": pa.array(cols["timestamp"], type=pa.float32()),
        "frame_index": pa.array(cols["frame_index"], type=pa.int64()),
        "episode_index": pa.array(cols["episode_index"], type=pa.int64()),
        "index": pa.array(cols["index"], type=pa.int64()),
        "task_index": pa.array(cols["task_index"], type=pa.int64()),
        "armpilot.action_pushed": pa.array(cols["armpilot.action_pushed"], type=pa.int64()),
    })
    pq.write_table(table, os.path.join(tmp, DATA_PATH.format(chunk_index=0, file_index=0)))
    pq.write_table(pa.Table.from_pylist(ep_rows), os.path.join(tmp, "meta/episodes/chunk-000/file-000.parquet"))
    used = sorted({r["tasks"][0] for r in ep_rows}, key=tasks.index)
    import pandas as pd  # LeRobot reads tasks.parquet with pandas: the task string is the index

    pd.DataFrame({"task_index": [tasks.index(t) for t in used]},
                 index=pd.Index(used, name="task")).to_parquet(os.path.join(tmp, "meta/tasks.parquet"))

    mean = pixel_sum / n_pix
    std = np.sqrt(np.maximum(pixel_sq / n_pix - mean * mean, 0.0))
    img_stat = {k: [[[float(v)]] for v in vals] for k, vals in
                (("min", pixel_min), ("max", pixel_max), ("mean", mean), ("std", std))}
    img_stat["count"] = [len(cols["index"])]
    stats = {"observation.state": _stats(np.stack(cols["observation.state"])),
             "action": _stats(np.stack(cols["action"])),
             "timestamp": _stats(np.asarray(cols["timestamp"])[:, None]),
             VIDEO_KEY: img_stat}
    vec_feature = {"dtype": "float32", "shape": [len(names)], "names": names}
    info = {
        "codebase_version": "v3.0",
        "robot_type": robot_type,
        "total_episodes": len(ep_rows),
        "total_frames": index,
        "total_tasks": len(used),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": int(round(fps)) if abs(fps - round(fps)) < 1e-9 else fps,
        "splits": {"train": f"0:{len(ep_rows)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": {
            VIDEO_KEY: {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
                        "info": {"video.height": h, "video.width": w, "video.codec": stream.codec_context.name,
                                 "video.pix_fmt": "yuv420p", "video.is_depth_map": False,
                                 "video.fps": fps, "video.channels": 3, "has_audio": False}},
            "observation.state": vec_feature,
            "action": vec_feature,
            "timestamp": {"dtype": "float32", "shape": [1], "names": None},
            "frame_index": {"dtype": "int64", "shape": [1], "names": None},
            "episode_index": {"dtype": "int64", "shape": [1], "names": None},
            "index": {"dtype": "int64", "shape": [1], "names": None},
            "task_index": {"dtype": "int64", "shape": [1], "names": None},
            "armpilot.action_pushed": {"dtype": "int64", "shape": [1], "names": None},
        },
        "armpilot": {"source": os.path.abspath(src), "joints": ds.meta["joints"],
                     "note": "observation.state = commanded joints as model values y (pulse = offset + scale*y)"},
    }
    with open(os.path.join(tmp, "meta/info.json"), "w") as f:
        json.dump(info, f, indent=2)
    with open(os.path.join(tmp, "meta/stats.json"), "w") as f:
        json.dump(stats, f, indent=2)
    if os.path.exists(dst):
        shutil.rmtree(dst)
    os.replace(tmp, dst)
    return info


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m armpilot_lerobot", description=__doc__.split("\n")[0])
    p.add_argument("dataset", help="armpilot dataset directory")
    p.add_argument("out", help="LeRobotDataset v3.0 directory to write (replaced if it exists)")
    p.add_argument("--codec", default="libsvtav1", help="video codec (LeRobot's default libsvtav1; libx264, mpeg4)")
    p.add_argument("--successes-only", action="store_true", help="leave out episodes not marked success")
    a = p.parse_args(argv)
    info = convert(a.dataset, a.out, a.codec, a.successes_only)
    print(f"{a.out}: {info['total_episodes']} episodes, {info['total_frames']} frames, "
          f"{info['total_tasks']} tasks, LeRobotDataset {info['codebase_version']}")
