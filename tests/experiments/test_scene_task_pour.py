"""Pouring task (issue 6: "a cup turned by at least 30 deg and back without a drop")."""

from __future__ import annotations

import math

import pytest
import torch

from experiments.motion import axis_angle_to_matrix
from experiments.scenes.task_pour import axis_deviation, pour_base_poses, pouring_task
from hand_models.objects import Sphere

DEG = math.pi / 180.0


@pytest.fixture(scope="module")
def poured(dexmart):
    """The task with its defaults (planning seeds 0..7)."""
    return pouring_task(dexmart)


def _rot(v) -> torch.Tensor:
    return axis_angle_to_matrix(torch.as_tensor(v, dtype=torch.float64))


def test_axis_deviation_closed_form():
    angles = torch.tensor([0.0, 1e-6, 0.3, 1.2, math.pi - 1e-3], dtype=torch.float64)
    poses = torch.eye(4, dtype=torch.float64).repeat(5, 1, 1)
    R0 = _rot([0.2, -0.4, 0.1])
    # turn about an axis perpendicular to the local z axis, after a spin about z (ignored)
    for k, a in enumerate(angles):
        poses[k, :3, :3] = R0 @ _rot([float(a), 0.0, 0.0]) @ _rot([0.0, 0.0, 0.7 * k])
    torch.testing.assert_close(axis_deviation(poses), angles, atol=1e-9, rtol=0)
    torch.testing.assert_close(axis_deviation(poses, 2), (angles[2:] - angles[2]).abs(),
                               atol=1e-9, rtol=0)
    with pytest.raises(ValueError, match=r"`poses` expected shape \(T, 4, 4\)"):
        axis_deviation(poses[:, :3])
    with pytest.raises(ValueError, match="`start` must lie in"):
        axis_deviation(poses, 5)


def test_pour_base_poses_turn_about_the_cup_centre():
    B0 = torch.eye(4, dtype=torch.float64)
    B0[:3, :3] = _rot([0.0, 0.0, 0.3])
    B0[:3, 3] = torch.tensor([0.0, 0.0, 0.3], dtype=torch.float64)
    c = torch.tensor([-0.01, 0.1, 0.25], dtype=torch.float64)
    rot = torch.tensor([0.7, 0.0, 0.0], dtype=torch.float64)
    P = pour_base_poses(B0, c, rot, torch.tensor([0.0, 0.25, 0.5, 1.0], dtype=torch.float64))
    torch.testing.assert_close(P[0], B0)
    torch.testing.assert_close(P[3], B0)
    torch.testing.assert_close(P[2, :3, :3], _rot(rot) @ B0[:3, :3])
    # the cup centre, fixed in the hand frame, stays where it is in the world
    c_hand = torch.linalg.solve(B0, torch.cat([c, torch.ones(1, dtype=torch.float64)]))
    for k in range(4):
        torch.testing.assert_close((P[k] @ c_hand)[:3], c)
    # a quarter of the way: minimum jerk at 0.5 is half the turn
    ang = torch.acos(((P[1, :3, :3] @ B0[:3, :3].mT).trace() - 1.0) / 2.0)
    assert float(ang) == pytest.approx(0.35, abs=1e-9)


def test_pouring_defaults_meet_the_criteria(poured):
    c, th = poured.criteria, poured.thresholds
    assert th == {"peak_tilt": (">=", 30 * DEG), "final_tilt": ("<=", 5 * DEG),
                  "held": ("==", True)}
    assert c["peak_tilt"] >= 30 * DEG
    assert c["final_tilt"] <= 5 * DEG
    assert c["held"] is True
    assert poured.success
    # measured: peak 39.9 deg for 40 commanded, back to 0.5 deg, the cup turned at most
    # 0.5 deg and moved 0.3 mm inside the hand
    assert c["commanded_angle"] == pytest.approx(0.7)
    assert c["max_pivot"] <= 2 * DEG
    assert c["max_shift"] <= 2e-3
    # with the wrist back upright the world tilt is the pivot inside the hand, and the
    # peak tilt is the wrist's turn give or take the pivot (the arm tracks within 1 deg)
    assert abs(c["final_tilt"] - c["final_pivot"]) <= 1 * DEG
    assert abs(c["peak_tilt"] - c["commanded_angle"]) <= c["max_pivot"] + 1 * DEG
    r = poured.result
    assert set(r.phases) >= {"close", "release", "hold", "pour", "final"}
    assert len(poured.result.info["plan"].grasp.fingers) == 4
    assert r.info["tilt"].shape == r.info["pivot"].shape
    assert float(r.info["tilt"].max()) == c["peak_tilt"]


def test_pouring_is_deterministic(dexmart, poured):
    again = pouring_task(dexmart, plan=poured.result.info["plan"])
    assert again.criteria == poured.criteria


def test_without_friction_anchors_the_cup_creeps_in_the_hand(dexmart, poured):
    """The lever that mattered: the same grasp without PyBullet's friction anchors turns
    up to 19.1 deg inside the hand and comes back 14.7 deg tilted (measured)."""
    loose = pouring_task(dexmart, plan=poured.result.info["plan"], friction_anchor=False)
    assert loose.criteria["final_pivot"] > 5 * DEG > poured.criteria["final_pivot"]
    assert not loose.success


@pytest.mark.parametrize("kw, match", [
    ({"angle": 0.0}, r"`angle` must lie in \(0, pi\)"),
    ({"angle": -0.5}, r"`angle` must lie in \(0, pi\)"),
    ({"angle": float("nan")}, r"`angle` must lie in \(0, pi\)"),
    ({"cup": Sphere(0.02)}, "the cup must be a hand_models.objects.Cylinder"),
    ({"axis": (0.0, 0.0, 0.0)}, "`axis` must be a finite non-zero"),
    ({"t_move": 0.0}, "`t_move` must be > 0"),
    ({"n_move": 2}, "`n_move` must be an int >= 3"),
    ({"back_tolerance": 0.0}, "`back_tolerance` must be > 0"),
])
def test_pouring_bad_inputs(kw, match):
    with pytest.raises(ValueError, match=match):
        pouring_task("dexmart", **kw)


def test_pouring_a_larger_turn_with_the_same_grasp(dexmart, poured):
    """A point of the documented sweep: 60 deg (measured 59.5 deg peak, back to 0.2 deg)."""
    out = pouring_task(dexmart, plan=poured.result.info["plan"], angle=60 * DEG)
    c = out.criteria
    assert c["peak_tilt"] >= 55 * DEG  # the threshold is 30 deg
    assert c["final_tilt"] <= 5 * DEG
    assert c["held"] is True
    assert out.success
