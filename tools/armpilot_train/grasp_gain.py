"""Where the grasps went: does the policy follow the object's place, or the average place?

    python -m armpilot_train.grasp_gain EVAL.json [EVAL.json ...] [--task 1] [--camera X,Y]

Reads `armpilot eval --json` files (their per-episode `closed_object_mm`, where the object
was at the closest grasp tried, and `closed_offset_mm`, the fingertips' offset from it
along the reach and across it) and puts the fingertips back in the arm's frame. Then, for
each side of the table (the objects are never straight ahead), a least-squares line from
the object's place to the fingertips' in polar terms: the azimuth (degrees, from straight
ahead) and the reach (mm from the base). A gain of 1 follows the object; a gain of 0 goes
to the same place whatever the picture shows (the policy's mean); between them, the
policy reads the object's place from the picture only in part. Last, the grasps' mean
error along the camera's line of sight (from the camera's place over the table, `--camera`,
to the object; positive: away from the camera) and across it: the one direction a single
camera sees worst (docs/results.md, twenty-third session). Where the files have eval's
per-trial `grasps` (closes near the object; since the thirty-first session), how many
grasps the successes and the failures tried: a policy that tries again after a miss shows
failures with two or more.
"""
import argparse
import json
import math
import sys

import numpy as np

# The simulated webcam's place over the table, mm (x, y of WEBCAM_EYE, src/sim/render.rs).
CAMERA_XY = (590.0, -330.0)


def grasps(docs, task):
    """Rows (success, object x, y, fingertips x, y), mm, of every episode of task `task`
    whose gripper closed low near the object, from parsed eval JSON documents."""
    rows = []
    for d in docs:
        for t in d["tasks"]:
            if t["task"] != task:
                continue
            for o in t["outcomes"]:
                if o.get("closed_object_mm") is None or o.get("closed_offset_mm") is None:
                    continue
                x, y = o["closed_object_mm"]
                along, across = o["closed_offset_mm"]
                # the judge's frame (src/sim/task/judge.rs): u along the reach, v across
                # it, away from straight ahead
                r = max(math.hypot(x, y), 1.0)
                side = -1.0 if y < 0 else 1.0
                u = (x / r, y / r)
                v = (-side * y / r, side * x / r)
                rows.append((float(o["success"]), x, y,
                             x + along * u[0] + across * v[0], y + along * u[1] + across * v[1]))
    return np.array(rows, dtype=np.float64).reshape(-1, 5)


def tries(docs, task):
    """{"success": [grasps per trial], "failure": [...]} of task `task`'s trials whose
    outcome says how many grasps it tried (eval's `grasps`; older files lack it)."""
    out = {"success": [], "failure": []}
    for d in docs:
        for t in d["tasks"]:
            if t["task"] != task:
                continue
            for o in t["outcomes"]:
                if o.get("grasps") is not None:
                    out["success" if o["success"] else "failure"].append(int(o["grasps"]))
    return out


def tries_line(counts):
    """"n trials: k with 0, 1, 2, 3+ grasps" for a list of grasp counts."""
    n = [sum(1 for c in counts if c == k) for k in (0, 1, 2)] + [sum(1 for c in counts if c >= 3)]
    return f"{len(counts)} trials, 0 / 1 / 2 / 3+ grasps: {n[0]} / {n[1]} / {n[2]} / {n[3]}"


def fit(a, b):
    """(gain, offset) of the least-squares line b = gain·a + offset."""
    if len(a) < 2 or np.ptp(a) == 0:
        return float("nan"), float("nan")
    k, c = np.polyfit(a, b, 1)
    return float(k), float(c)


def gains(rows):
    """Per side of the table: n, success rate, azimuth gain, reach gain, and the spread of
    the objects (sd of azimuth in degrees, of reach in mm)."""
    s, x, y, tx, ty = rows.T
    az, taz = np.degrees(np.arctan2(y, x)), np.degrees(np.arctan2(ty, tx))
    r, tr = np.hypot(x, y), np.hypot(tx, ty)
    out = {}
    for name, m in (("right", y < 0), ("left", y >= 0)):
        if not m.any():
            continue
        out[name] = {
            "n": int(m.sum()),
            "success": float(s[m].mean()),
            "azimuth_gain": fit(az[m], taz[m])[0],
            "reach_gain": fit(r[m], tr[m])[0],
            "azimuth_sd_deg": float(az[m].std()),
            "reach_sd_mm": float(r[m].std()),
            "azimuth_error_deg": float(np.mean(np.abs(taz[m] - az[m]))),
            "reach_error_mm": float(np.mean(np.abs(tr[m] - r[m]))),
        }
    return out


def line_of_sight(rows, camera=CAMERA_XY):
    """The grasps' errors (fingertips − object, mm) along the horizontal line from the
    camera to each object (positive: away from the camera) and across it: (mean, sd) each."""
    s, x, y, tx, ty = rows.T
    d = np.stack([x - camera[0], y - camera[1]], 1)
    d /= np.linalg.norm(d, axis=1)[:, None]
    e = np.stack([tx - x, ty - y], 1)
    away = (e * d).sum(1)
    across = e[:, 1] * d[:, 0] - e[:, 0] * d[:, 1]
    return (float(away.mean()), float(away.std())), (float(across.mean()), float(across.std()))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("json", nargs="+", help="armpilot eval --json files")
    p.add_argument("--task", type=int, default=1, help="task number (default 1: the wrap)")
    p.add_argument("--camera", default=",".join(str(c) for c in CAMERA_XY), metavar="X,Y",
                   help="the camera's place over the table, mm (default: the simulated webcam's)")
    a = p.parse_args(argv)
    try:
        camera = tuple(float(c) for c in a.camera.split(","))
        assert len(camera) == 2
    except (ValueError, AssertionError):
        sys.exit(f"--camera {a.camera}: expected X,Y in mm (e.g. 590,-330)")
    docs = []
    for f in a.json:
        try:
            with open(f) as h:
                docs.append(json.load(h))
        except (OSError, json.JSONDecodeError) as e:
            sys.exit(f"{f}: not an armpilot eval --json file ({e})")
    rows = grasps(docs, a.task)
    if len(rows) == 0:
        sys.exit(f"no grasps of task {a.task} with closed_object_mm in {', '.join(a.json)} "
                 "(written by armpilot eval since the twenty-third session)")
    print(f"T{a.task}: {len(rows)} grasps tried, {int(rows[:, 0].sum())} successes")
    for side, g in gains(rows).items():
        print(f"  {side:5} n {g['n']:3}  success {g['success']:.2f}  "
              f"azimuth gain {g['azimuth_gain']:.2f} (objects' sd {g['azimuth_sd_deg']:.1f} deg, "
              f"mean miss {g['azimuth_error_deg']:.1f})  reach gain {g['reach_gain']:.2f} "
              f"(sd {g['reach_sd_mm']:.1f} mm, mean miss {g['reach_error_mm']:.1f})")
    (am, asd), (cm, csd) = line_of_sight(rows, camera)
    print(f"  along the camera's line of sight: {am:+.1f} mm away from it (sd {asd:.1f}), "
          f"{cm:+.1f} mm across it (sd {csd:.1f})")
    t = tries(docs, a.task)
    for k in ("success", "failure"):
        if t[k]:
            print(f"  {k + 'es' if k == 'success' else k + 's'}: {tries_line(t[k])}")


if __name__ == "__main__":
    main()
