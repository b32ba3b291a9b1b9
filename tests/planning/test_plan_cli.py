"""`nbs-edge plan fk|ik` through the root app (CliRunner): JSON only on stdout, typed usage errors."""

from __future__ import annotations

import json
import math

import numpy as np
from typer.testing import CliRunner

from nbs_edge.cli.app import app
from nbs_edge.geometry import quat_to_matrix

runner = CliRunner()


def _run(*args: str):
    return runner.invoke(app, ["plan", *args])


def test_fk_home_prints_pose_json():
    q = [str(math.radians(a)) for a in (0, 15, 180, 230, 0, 55, 90)]
    res = _run("fk", *q)
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    np.testing.assert_allclose(out["xyz"], [0.456665, 0.001350, 0.433724], atol=5e-7)
    np.testing.assert_allclose(quat_to_matrix(out["quat_xyzw"]), [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-9)


def test_fk_accepts_negative_angles():
    res = _run("fk", "0", "-0.5", "0", "-1.0", "0", "-0.3", "0")
    assert res.exit_code == 0, res.output
    assert set(json.loads(res.stdout)) == {"xyz", "quat_xyzw"}


def test_ik_round_trip_through_the_cli():
    q = ["0.3", "0.5", "-0.2", "1.4", "0.1", "0.8", "-0.4"]
    pose = json.loads(_run("fk", *q).stdout)
    res = _run("ik", *map(str, pose["xyz"] + pose["quat_xyzw"]))
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["feasible"] is True and len(out["q"]) == 7
    assert out["err_pos_m"] < 1e-3 and out["err_rot_rad"] < math.radians(0.5)
    back = json.loads(_run("fk", *map(str, out["q"])).stdout)
    np.testing.assert_allclose(back["xyz"], pose["xyz"], atol=1e-3)


def test_ik_unreachable_is_infeasible_with_null_q():
    res = _run("ik", "2.0", "0", "0.3", "0", "0", "0", "1")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["feasible"] is False and out["q"] is None and out["err_pos_m"] > 1.0


def test_wrong_arity_and_bad_numbers_are_usage_errors():
    assert _run("fk", "1", "2", "3").exit_code == 2
    assert _run("fk", *["x"] * 7).exit_code == 2
    assert _run("ik", "0", "0", "0", "0", "0", "0", "0").exit_code == 2  # zero quaternion
