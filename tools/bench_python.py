"""The Python pipeline a user would write instead of armpilot, timed the same way as
`armpilot bench`'s `full tick`: a 640x480 YUYV frame -> RGB -> crop -> resize to the
network input -> normalise -> the encoder (onnxruntime) -> one controller step and one
biased MDN sample per joint -> pulses -> the SSC-32U group-move string.

    cd tools && .venv/bin/python bench_python.py ../models/default --iterations 200
    taskset -c 1 .venv/bin/python bench_python.py ../models/default   # one core, as armpilot

Single-threaded onnxruntime by default (`--threads`). `--resize box` (the whole frame to
RGB, then Pillow's box filter: area averaging, armpilot's quality) or `nearest` (the lean
version: pick the 128x128 sampled pixels out of the YUYV frame first and convert only
those; aliased, but the fastest a user would reasonably write). A benchmark, not a test.
"""

from __future__ import annotations

import argparse
import json
import time
import tomllib
from pathlib import Path

import numpy as np
import onnxruntime as ort
from PIL import Image


def yuyv_frame(w: int, h: int) -> np.ndarray:
    """The same synthetic frame as armpilot's bench (gradients in Y, slow chroma)."""
    y = np.arange(h)[:, None]
    x = np.arange(0, w, 2)[None, :]
    luma = lambda xx: (16 + (xx * 219 // w + y * 37 // h) % 220).astype(np.uint8)  # noqa: E731
    f = np.empty((h, w // 2, 4), np.uint8)
    f[..., 0] = luma(x)
    f[..., 1] = (128 + y % 64).astype(np.uint8)
    f[..., 2] = luma(x + 1)
    f[..., 3] = (100 + x % 64).astype(np.uint8)
    return f.reshape(h, w * 2)


def nearest_rgb(frame: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Nearest-neighbour sampling in the YUYV frame, then BT.601 on the samples only."""
    sub = frame[rows]                                  # (h, 2W) bytes of the sampled rows
    y = sub[:, 2 * cols].astype(np.float32)
    pair = (cols & ~1) * 2
    u = sub[:, pair + 1].astype(np.float32) - 128.0
    v = sub[:, pair + 3].astype(np.float32) - 128.0
    c = (y - 16.0) * 1.164
    rgb = np.stack([c + 1.596 * v, c - 0.392 * u - 0.813 * v, c + 2.017 * u], axis=-1)
    return np.clip(rgb, 0, 255).astype(np.uint8)


def yuyv_to_rgb(frame: np.ndarray, w: int, h: int) -> np.ndarray:
    """BT.601 limited range, as a user would write it with numpy."""
    p = frame.reshape(h, w // 2, 4).astype(np.float32)
    y = np.empty((h, w), np.float32)
    y[:, 0::2], y[:, 1::2] = p[..., 0], p[..., 2]
    u = np.repeat(p[..., 1], 2, axis=1) - 128.0
    v = np.repeat(p[..., 3], 2, axis=1) - 128.0
    c = (y - 16.0) * 1.164
    rgb = np.stack([c + 1.596 * v, c - 0.392 * u - 0.813 * v, c + 2.017 * u], axis=-1)
    return np.clip(rgb, 0, 255).astype(np.uint8)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("bundle", type=Path)
    p.add_argument("--iterations", type=int, default=200)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--resize", choices=["box", "nearest"], default="box")
    p.add_argument("--json", type=Path, help="also write the figures here")
    a = p.parse_args()

    m = tomllib.loads((a.bundle / "manifest.toml").read_text())
    im = m["image"]
    so = ort.SessionOptions()
    so.intra_op_num_threads = a.threads
    so.inter_op_num_threads = 1
    enc = ort.InferenceSession(str(a.bundle / m["encoder"]["file"]), so, providers=["CPUExecutionProvider"])
    ctl = ort.InferenceSession(str(a.bundle / m["controller"]["file"]), so, providers=["CPUExecutionProvider"])
    c = m["controller"]
    # format 3: the tick's share of the steps (the latent's part of the LSTM's input
    # products) is a graph of its own, run once a tick on the features with the per-step
    # blocks zeroed; each step takes its output
    cx = c.get("context")
    ctx_sess = cx and ort.InferenceSession(str(a.bundle / cx["file"]), so, providers=["CPUExecutionProvider"])
    states = c["state"]
    tasks, joints = len(m["tasks"]), len(m["joints"])
    bias = m["mdn"]["default_bias"]
    mean = np.asarray(im["mean"], np.float32)
    std = np.asarray(im["std"], np.float32)
    x0, y0, x1, y1 = im.get("crop", [0.0, 0.0, 1.0, 1.0])
    W, H = a.width, a.height
    box = (round(x0 * W), round(y0 * H), round(x1 * W), round(y1 * H))
    rng = np.random.default_rng(0)
    frame = yuyv_frame(W, H)
    out_names = [c["mu"], c["sigma"], c["alpha"]] + [s["output"] for s in states]
    # nearest: the sampled source pixels of the crop, fixed once
    rows = box[1] + np.arange(im["height"]) * (box[3] - box[1]) // im["height"]
    cols = box[0] + np.arange(im["width"]) * (box[2] - box[0]) // im["width"]

    # features_input: one name (the blocks concatenated) or one name per block
    per_block = isinstance(c["features_input"], list)
    ctx_inputs = {i.name for i in ctx_sess.get_inputs()} if cx else set()

    def feeds(blocks):
        if per_block:
            return {n: blocks[b] for n, b in zip(c["features_input"], c["features"])}
        return {c["features_input"]: np.concatenate([blocks[b] for b in c["features"]], axis=1)}

    def tick():
        t = [time.perf_counter()]
        if a.resize == "box":
            rgb = yuyv_to_rgb(frame, W, H)[box[1]:box[3], box[0]:box[2]]
            small = np.asarray(Image.fromarray(rgb).resize((im["width"], im["height"]), Image.Resampling.BOX))
        else:
            small = nearest_rgb(frame, rows, cols)
        if im["channel_order"] == "bgr":
            small = small[..., ::-1]
        x = ((small.astype(np.float32) / 255.0 - mean) / std).transpose(2, 0, 1)[None]
        x = np.ascontiguousarray(x, np.float32)
        t.append(time.perf_counter())
        (lat,) = enc.run([m["encoder"]["output"]], {m["encoder"]["input"]: x})
        t.append(time.perf_counter())
        state = {s["input"]: np.zeros((1, s["size"]), np.float32) for s in states}
        prev, ys_ = 0.0, []
        pose = np.float32([[0.75] * joints])  # the arm's last command, model units (a "pose" block)
        blocks = {"latent": lat, "task": np.eye(tasks, dtype=np.float32)[:1], "pose": pose,
                  "prev_joint": np.zeros((1, 1), np.float32), "joint_index": np.zeros((1, joints), np.float32)}
        if cx:
            feed = feeds(blocks)
            if per_block:  # the context graph takes the tick-constant blocks only
                feed = {n: v for n, v in feed.items() if n in ctx_inputs}
            state[cx["output"]] = ctx_sess.run([cx["output"]], feed)[0]
        for j in range(joints):
            blocks["prev_joint"] = np.float32([[prev]])
            blocks["joint_index"] = np.eye(joints, dtype=np.float32)[j:j + 1]
            outs = ctl.run(out_names, {**feeds(blocks), **state})
            mu, sr, al = outs[0][0], outs[1][0], outs[2][0]
            state.update({s["input"]: o for s, o in zip(states, outs[3:])})
            # the paper's bias b: sharper mixing weights, narrower components
            w = np.exp((al - al.max()) * (1 + bias))
            w /= w.sum()
            k = rng.choice(len(w), p=w)
            sigma = np.exp(sr[k]) * np.exp(-bias)
            prev = float(mu[k] + sigma * rng.standard_normal())
            ys_.append(prev)
        t.append(time.perf_counter())
        pulses = [jt["pulse_offset"] + jt["pulse_scale"] * y for jt, y in zip(m["joints"], ys_)]
        pulses = [min(2500, max(500, round(pv))) for pv in pulses]
        cmd = ("".join(f"#{i}P{pv}" for i, pv in enumerate(pulses)) + "T250\r").encode()
        t.append(time.perf_counter())
        return np.diff(t), len(cmd)

    for _ in range(5):
        tick()
    rows = np.array([tick()[0] for _ in range(a.iterations)]) * 1e3
    names = ["preprocess", "encoder", "controller (6 steps + sampling)", "pulses + command"]
    full = rows.sum(axis=1)
    fig = lambda v: {"median": float(np.median(v)), "p99": float(np.percentile(v, 99))}  # noqa: E731
    res = {"full_tick_ms": fig(full), **{n: fig(rows[:, i]) for i, n in enumerate(names)},
           "iterations": a.iterations, "threads": a.threads, "resize": a.resize,
           "onnxruntime": ort.__version__, "frame": f"{W}x{H} yuyv"}
    print(f"python + onnxruntime {ort.__version__} + numpy, {a.threads} thread(s), resize {a.resize}")
    print(f"full tick ({W}x{H} YUYV -> SSC-32U bytes) median {res['full_tick_ms']['median']:.3f} ms"
          f"   p99 {res['full_tick_ms']['p99']:.3f} ms")
    for n in names:
        print(f"  {n:<32} median {res[n]['median']:.3f} ms   p99 {res[n]['p99']:.3f} ms")
    if a.json:
        a.json.write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
