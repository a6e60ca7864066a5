"""Where the grasps went (armpilot_train.grasp_gain): the fingertips' place read back from
eval's JSON, and the gains that say whether the policy follows the object."""

import json
import math
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from armpilot_train.grasp_gain import gains, grasps, line_of_sight, main, tries  # noqa: E402


def outcome(obj, tip, success):
    """An eval outcome whose grasp closed at `tip` with the object at `obj` (mm), its offset
    as the judge writes it: along the reach and across it, away from straight ahead."""
    x, y = obj
    r = math.hypot(x, y)
    side = -1.0 if y < 0 else 1.0
    u, v = (x / r, y / r), (-side * y / r, side * x / r)
    off = (tip[0] - x, tip[1] - y)
    return {"seed": 0, "success": success, "closed_object_mm": [x, y],
            "closed_offset_mm": [off[0] * u[0] + off[1] * u[1], off[0] * v[0] + off[1] * v[1]]}


def polar(az_deg, r):
    return (r * math.cos(math.radians(az_deg)), r * math.sin(math.radians(az_deg)))


def doc(gain):
    """T1 outcomes on both sides whose fingertips go `gain` of the way from the side's
    average place (±30°, 230 mm) to the object's, in azimuth and reach."""
    out = []
    for side in (-1, 1):
        for az in (15, 25, 35, 45):
            for r in (200, 230, 260):
                t_az = side * (30 + gain * (az - 30))
                t_r = 230 + gain * (r - 230)
                out.append(outcome(polar(side * az, r), polar(t_az, t_r), az == 35))
    never = {"seed": 1, "success": False, "closed_object_mm": None, "closed_offset_mm": None}
    other = {"task": 2, "outcomes": [outcome(polar(30, 230), polar(0, 100), False)]}
    return {"tasks": [{"task": 1, "outcomes": out + [never]}, other]}


@pytest.mark.parametrize("gain", [1.0, 0.5, 0.0])
def test_the_gains_are_how_far_the_grasps_follow_the_object(gain):
    rows = grasps([doc(gain)], 1)
    assert rows.shape == (24, 5)  # the grasp never tried and task 2's are left out
    g = gains(rows)
    for side in ("left", "right"):
        assert g[side]["n"] == 12
        assert g[side]["success"] == pytest.approx(3 / 12)
        assert g[side]["azimuth_gain"] == pytest.approx(gain, abs=1e-6)
        assert g[side]["reach_gain"] == pytest.approx(gain, abs=1e-6)
    if gain == 1.0:
        assert np.allclose(rows[:, 1:3], rows[:, 3:5], atol=1e-6)  # on the object


def test_the_line_of_sight_error_is_measured_from_the_camera():
    cam = (600.0, -300.0)
    out = []
    for obj in (polar(-40, 220), polar(-20, 250), polar(20, 200), polar(45, 240)):
        d = np.array([obj[0] - cam[0], obj[1] - cam[1]])
        d /= np.linalg.norm(d)
        tip = (obj[0] + 15 * d[0] - 4 * d[1], obj[1] + 15 * d[1] + 4 * d[0])  # 15 away, 4 across
        out.append(outcome(obj, tip, False))
    rows = grasps([{"tasks": [{"task": 1, "outcomes": out}]}], 1)
    (away, away_sd), (across, across_sd) = line_of_sight(rows, cam)
    assert away == pytest.approx(15, abs=1e-6) and away_sd == pytest.approx(0, abs=1e-6)
    assert across == pytest.approx(4, abs=1e-6) and across_sd == pytest.approx(0, abs=1e-6)
    # from a camera on the other side, the same grasps are not all away from it
    (away2, sd2), _ = line_of_sight(rows, (600.0, 300.0))
    assert sd2 > 1


def test_bad_files_are_named(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{ not json")
    with pytest.raises(SystemExit) as e:
        main([str(bad)])
    assert "bad.json" in str(e.value) and "not an armpilot eval --json file" in str(e.value)
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"tasks": [{"task": 1, "outcomes": [{"success": True}]}]}))
    with pytest.raises(SystemExit) as e:
        main([str(old)])
    assert "no grasps of task 1" in str(e.value)
    good = tmp_path / "good.json"
    good.write_text(json.dumps(doc(0.5)))
    main([str(good)])
    printed = capsys.readouterr().out
    assert "24 grasps tried, 6 successes" in printed and "line of sight" in printed
    with pytest.raises(SystemExit) as e:
        main([str(good), "--camera", "590"])
    assert "--camera 590: expected X,Y" in str(e.value)


def test_the_grasps_tried_are_counted_per_outcome(tmp_path, capsys):
    d = doc(1.0)
    t1 = d["tasks"][0]["outcomes"]
    for k, o in enumerate(t1):
        o["grasps"] = k % 4  # 0, 1, 2, 3, 0, ...
    t1[-1].pop("grasps")  # an older file's trial: not counted
    t = tries([d], 1)
    assert len(t["success"]) + len(t["failure"]) == len(t1) - 1
    assert sorted(t["success"] + t["failure"]) == sorted(k % 4 for k in range(len(t1) - 1))
    assert tries([d], 2) == {"success": [], "failure": []}
    f = tmp_path / "t.json"
    f.write_text(json.dumps(d))
    main([str(f)])
    out = capsys.readouterr().out
    # the successes are k = 6, 7, 8, 18, 19, 20 (az 35): 2, 3, 0, 2, 3, 0 grasps
    assert "successes: 6 trials, 0 / 1 / 2 / 3+ grasps: 2 / 0 / 2 / 2" in out
    assert "failures: 18 trials, 0 / 1 / 2 / 3+ grasps: 4 / 6 / 4 / 4" in out
