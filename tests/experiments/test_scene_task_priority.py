"""The priority task (issue 6, item 2): ring + little hold a rod while thumb, index and middle
turn a sphere; the rod's pose change stays under the tolerance."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from experiments.scenes.task_priority import (FIRST_GROUP, SECOND_GROUP, default_rod,
                                              priority_task, priority_trajectory)
from hand_models.hand import load_hand


@pytest.fixture(scope="module")
def dexmart():
    return load_hand("dexmart")


@pytest.fixture(scope="module")
def outcome(dexmart, tmp_path_factory):
    return priority_task(dexmart, seed=0, snapshots=tmp_path_factory.mktemp("priority"))


def _hand_frame(result) -> np.ndarray:
    """(T, 4, 4) object poses in the hand frame, recomputed with numpy from the world poses."""
    B = result.base_pose.numpy()
    return np.linalg.inv(B)[None] @ result.object_pose_world.numpy()


def test_criteria_match_an_independent_measurement(outcome):
    """The rod's largest translation / rotation and the sphere's rotation about the commanded
    axis, recomputed from the recorded world poses with numpy and scipy's Rotation."""
    r, first = outcome.result, outcome.result.info["first"]
    traj = r.info["trajectory"]
    i0 = r.step_at(traj["phases"]["rotate"][0])
    P = _hand_frame(first)[i0:]
    d = np.linalg.norm(P[:, :3, 3] - P[0, :3, 3], axis=-1).max()
    ang = Rotation.from_matrix(P[:, :3, :3] @ P[0, :3, :3].T).magnitude().max()
    assert outcome.criteria["first_translation"] == pytest.approx(d, abs=1e-9)
    assert outcome.criteria["first_rotation"] == pytest.approx(ang, abs=1e-7)
    S = _hand_frame(r)
    rv = Rotation.from_matrix(S[-1, :3, :3] @ S[i0, :3, :3].T).as_rotvec()
    ax = traj["rotation"].numpy() / np.linalg.norm(traj["rotation"].numpy())
    assert outcome.criteria["second_rotation"] == pytest.approx(float(rv @ ax), abs=1e-7)
    cos = float(rv @ ax) / np.linalg.norm(rv)
    assert outcome.criteria["second_direction_error"] == pytest.approx(math.acos(cos), abs=1e-6)
    assert outcome.criteria["second_rotation_ratio"] == pytest.approx(float(rv @ ax) / 0.4)


def test_the_first_object_stays_put_while_the_second_turns(outcome):
    c, th = outcome.criteria, outcome.thresholds
    assert th["first_translation"] == ("<=", 0.005)
    assert th["first_rotation"] == ("<=", pytest.approx(math.radians(5.0)))
    assert th["second_rotation_ratio"] == (">=", 0.5)
    assert th["groups_separate"] == ("==", True)
    # measured: the rod moves < 1 mm and turns < 5 deg; the sphere turns > 0.2 rad
    assert c["held"]
    assert c["first_translation"] < 0.002
    assert c["first_rotation"] < math.radians(5.0)
    assert c["second_rotation"] > 0.2
    assert outcome.success == all([c["first_translation"] <= 0.005,
                                   c["first_rotation"] <= math.radians(5.0),
                                   c["second_rotation_ratio"] >= 0.5, c["held"],
                                   c["groups_separate"]])


def test_the_first_object_stays_put_even_when_the_second_is_lost(dexmart):
    """Priorities: whatever happens to the sphere, the ring / little group keeps the rod.
    At friction 0.8 and 0.5 rad the sphere slips out of the tripod (module docstring's
    sweep), yet the rod moves under a millimetre and turns under 3 degrees."""
    out = priority_task(dexmart, seed=0, angle=0.5, friction=0.8)
    c = out.criteria
    assert c["first_translation"] < 0.001
    assert c["first_rotation"] < math.radians(3.0)
    assert not c["held"] and not out.success   # the second object's part fails here


@pytest.mark.xfail(strict=True, reason="known defect (module docstring): while the tripod turns "
                   "the sphere it rolls onto the ring finger, so the groups do not stay separate")
def test_each_group_holds_its_own_object(outcome, dexmart):
    """During the rotation the rod touches only ring, little and the palm, the sphere only
    thumb, index and middle, and the two objects never touch each other."""
    r, first = outcome.result, outcome.result.info["first"]
    i0 = r.step_at(r.info["trajectory"]["phases"]["rotate"][0])

    def fingers(res):
        sel = res.contact_step >= i0
        links = {res.link_names[int(k)] for k in res.contact_link[sel]}
        return {dexmart.finger_of_link(n) or n for n in links}

    f1, f2 = fingers(first), fingers(r)
    assert f1 <= set(FIRST_GROUP) | {"palm"} and f1 & set(FIRST_GROUP)
    assert f2 <= set(SECOND_GROUP) and len(f2) == 3
    assert r.info["steps_objects_touching"] == 0
    # the rod is pressed: its contact forces are not zero throughout the rotation
    n1 = first.total_normal_force()[i0:]
    assert float(n1.min()) > 0.0
    # the rod is released: from the sphere's closing on no support holds it, yet it stays
    assert first.release_end < r.info["trajectory"]["phases"]["close_second"][0]


def test_phases_in_order_and_snapshots_written(outcome):
    ph = outcome.result.phases
    order = ["close_first", "release_first", "close_second", "release_second", "hold",
             "rotate", "final"]
    starts = [ph[k][0] for k in order]
    assert starts == sorted(starts)
    snaps = outcome.result.snapshots
    assert len(snaps) == len(order) + 1
    for path in snaps.values():
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_same_seed_same_outcome(outcome, dexmart):
    again = priority_task(dexmart, seed=0)
    for k, v in outcome.criteria.items():
        assert again.criteria[k] == v, k
    torch.testing.assert_close(again.result.object_pose_world,
                               outcome.result.object_pose_world, rtol=0, atol=0)


def test_bad_inputs_raise(outcome, dexmart):
    plan = outcome.result.info["plan"]
    with pytest.raises(ValueError, match="tolerance_translation"):
        priority_task(dexmart, plan=plan, tolerance_translation=-1.0)
    with pytest.raises(ValueError, match="angle"):
        priority_task(dexmart, plan=plan, angle=0.0)
    with pytest.raises(ValueError, match="min_rotation_ratio"):
        priority_task(dexmart, plan=plan, min_rotation_ratio=1.5)
    with pytest.raises(ValueError, match="body .rod. spawned in collision"):  # inside the palm
        priority_task(dexmart, plan=plan, rod=default_rod(center=(0.019, 0.075, 0.0)))
    with pytest.raises(ValueError, match=r"`first_close` expected shape \(3,\)"):
        priority_trajectory(dexmart, plan, first_close=(1.0, 1.0))
    with pytest.raises(ValueError, match="axis"):
        priority_trajectory(dexmart, plan, axis=torch.zeros(3, dtype=torch.float64))
    with pytest.raises(ValueError, match="lacks fingers"):
        priority_task(load_hand("barrett"), plan=plan)


def test_trajectory_groups_follow_their_own_commands(outcome, dexmart):
    """Ring and little reach ``first_close`` by the end of their closing and keep it through
    the rotation; the tripod reaches the calibrated grasp, then only the tripod moves."""
    plan = outcome.result.info["plan"]
    tr = priority_trajectory(dexmart, plan, first_close=(0.1, 1.4, 1.5))
    t, a, ph = tr["t"], tr["a"], tr["phases"]
    first = [k for k, n in enumerate(dexmart.actuator_names) if n.split("_")[0] in FIRST_GROUP]
    second = [k for k, n in enumerate(dexmart.actuator_names) if n.split("_")[0] in SECOND_GROUP]
    closed = torch.tensor([0.1, 1.4, 1.5] * 2, dtype=torch.float64)
    i1 = int(torch.nonzero(t >= ph["close_first"][1] - 1e-12)[0])
    torch.testing.assert_close(a[i1:, first], closed.expand(a.shape[0] - i1, -1))
    torch.testing.assert_close(a[0, first], torch.zeros(6, dtype=torch.float64))
    ih = int(torch.nonzero(t >= ph["close_second"][1] - 1e-12)[0])
    torch.testing.assert_close(a[ih, second], plan.a_grasp[second])
    # before the sphere's closing, the tripod sits at its collision-free pre-shape
    torch.testing.assert_close(a[:i1 + 1, second], plan.pre_shape[second].expand(i1 + 1, -1))
    torch.testing.assert_close(tr["rotation"].norm(), torch.tensor(0.4, dtype=torch.float64))
    assert float((a[-1, second] - plan.a_grasp[second]).abs().max()) > 0.05  # the tripod moved


def test_another_tripod_still_keeps_the_rod(dexmart):
    """With the planner's next tripod (seed 6 -> its first passing seed, 11) the rod again
    stays within tolerance; the verdict is the conjunction of the thresholds, whatever the
    sphere does (measured: that tripod turns the sphere the wrong way, see the module
    docstring)."""
    out = priority_task(dexmart, seed=6)
    c = out.criteria
    assert out.result.info["plan"].seed >= 6
    assert c["held"]
    assert c["first_translation"] <= 0.005 and c["first_rotation"] <= math.radians(5.0)
    assert np.isfinite(c["second_rotation"]) and np.isfinite(c["second_direction_error"])
    assert out.success == (c["second_rotation_ratio"] >= 0.5 and c["groups_separate"])
