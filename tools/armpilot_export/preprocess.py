"""The runtime's camera preprocessing (``src/model/image.rs``), step for step, in numpy.

The golden raw frame (``golden_raw.png``) goes through the manifest's crop and the
runtime's area averaging before the encoder; ``armpilot check`` redoes it with the Rust
code and compares the encoder's output. So the expected values here follow the Rust
arithmetic exactly, fixed point included:

- taps per axis over source pixels ``[x0·W, x1·W)`` (the crop's fractions as ``f32``,
  widened to ``f64``), each output pixel's weights the pixels' coverage in units of 4096,
  rounded, the rounding residue given to the largest weight;
- each source row averaged horizontally to 1/256 of a code value (``(sum + 8) >> 4``),
  then the rows weighted vertically;
- ``value = acc · (1 / (255 · 256 · 4096 · std)) + (−mean / std)`` in ``f32``.

With the whole frame and a source exactly twice the output (the old golden frame) the
taps are exact 2×2 boxes: the result is the plain box average.
"""

from __future__ import annotations

import math

import numpy as np

ONE = 4096
H_SHIFT = 4
ACC_PER_CODE = 256 * ONE


def taps(lo: float, hi: float, n: int, length: int) -> list[list[tuple[int, int]]]:
    """``n`` outputs covering source pixels ``[lo, hi)`` of an axis ``length`` long:
    each a list of (source index, weight), weights summing to 4096."""
    step = (hi - lo) / n
    out = []
    for i in range(n):
        a, b = lo + i * step, lo + (i + 1) * step
        j0 = min(int(math.floor(a)), length - 1)
        j1 = min(max(int(math.ceil(b)), j0 + 1), length)
        ws = []
        for j in range(j0, j1):
            cover = max(min(b, j + 1.0) - max(a, float(j)), 0.0)
            w = int(round_half_away(cover / step * ONE))
            if w > 0:
                ws.append([j, w])
        if not ws:
            ws.append([j0, 0])
        total = sum(w for _, w in ws)
        big = max(range(len(ws)), key=lambda k: (ws[k][1], k))  # Rust's max_by_key: the last
        ws[big][1] = max(ws[big][1] + ONE - total, 0)
        out.append([(j, w) for j, w in ws])
    return out


def round_half_away(x: float) -> float:
    """Rust's ``f64::round`` (halves away from zero; Python's ``round`` goes to even)."""
    return math.floor(x + 0.5) if x >= 0 else -math.floor(-x + 0.5)


def accumulate(raw: np.ndarray, crop, n: int) -> np.ndarray:
    """[H, W, 3] uint8 → [n, n, 3] int64 accumulators (``ACC_PER_CODE`` per code value)."""
    h, w = raw.shape[:2]
    c = [float(np.float32(v)) for v in crop]
    xt = taps(c[0] * w, c[2] * w, n, w)
    yt = taps(c[1] * h, c[3] * h, n, h)
    px = raw.astype(np.int64)
    rows = {}

    def row(sy: int) -> np.ndarray:
        if sy not in rows:
            line = px[sy]
            r = np.zeros((n, 3), np.int64)
            for ox, ts in enumerate(xt):
                s = sum(wt * line[x] for x, wt in ts)
                r[ox] = (s + (1 << (H_SHIFT - 1))) >> H_SHIFT
            rows[sy] = r
        return rows[sy]

    acc = np.zeros((n, n, 3), np.int64)
    for oy, ts in enumerate(yt):
        for sy, wy in ts:
            acc[oy] += wy * row(sy)
    return acc


def network_input(raw: np.ndarray, crop, n: int, mean, std) -> np.ndarray:
    """The encoder's input for ``raw`` ([1, 3, n, n] float32, RGB order), as the runtime
    computes it."""
    acc = accumulate(raw, crop, n).astype(np.float32)
    scale = np.float32(1.0) / (np.float32(255.0 * ACC_PER_CODE) * np.asarray(std, np.float32))
    offset = -np.asarray(mean, np.float32) / np.asarray(std, np.float32)
    x = acc * scale + offset
    return np.ascontiguousarray(x.transpose(2, 0, 1)[None], dtype=np.float32)
