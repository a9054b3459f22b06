"""The priority task (issue 6, item 2): ring + little hold a rod while thumb, index and middle
turn a sphere; the rod's pose change stays under the tolerance and the sphere's rotation
follows its command."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from experiments.motion import axis_angle_to_matrix
from experiments.scenes.task_priority import (FIRST_GROUP, SECOND_GROUP, PoseFeedback,
                                              default_rod, priority_task, priority_trajectory,
                                              tripod_grip)
from grasp_analysis.contacts import grasp_matrix, hand_jacobian
from grasp_analysis.force_closure import optimal_internal_forces
from grasp_analysis.quasistatic import null_space
from hand_models.hand import load_hand


@pytest.fixture(scope="module")
def outcome(dexmart, tmp_path_factory):
    return priority_task(dexmart, seed=0, snapshots=tmp_path_factory.mktemp("priority"))


def _hand_frame(result) -> np.ndarray:
    """(T, 4, 4) object poses in the hand frame, recomputed with numpy from the world poses."""
    B = result.base_pose.numpy()
    return np.linalg.inv(B)[None] @ result.object_pose_world.numpy()


def _actuators(hand, fingers):
    return [k for k, n in enumerate(hand.actuator_names) if n.split("_")[0] in fingers]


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
    assert outcome.criteria["second_rotation_overshoot"] == pytest.approx(float(rv @ ax) / 0.4 - 1)


def test_the_sphere_follows_its_command_while_the_rod_stays_put(outcome):
    th = outcome.thresholds
    c = outcome.criteria
    assert th["first_translation"] == ("<=", 0.005)
    assert th["first_rotation"] == ("<=", pytest.approx(math.radians(5.0)))
    assert th["second_rotation_ratio"] == (">=", 0.5)
    assert th["second_rotation_overshoot"] == ("<=", 0.5)   # ratio <= 1.5
    assert th["second_direction_error"] == ("<=", 0.35)
    assert th["groups_separate"] == ("==", True)
    # measured (module docstring): ratio 0.96, direction error 0.07 rad, rod 0 mm / 0 deg
    assert c["held"] and c["groups_separate"]
    assert 0.8 <= c["second_rotation_ratio"] <= 1.2
    assert c["second_direction_error"] < 0.2
    assert c["second_translation"] < 0.002
    assert c["first_translation"] < 0.001 and c["first_rotation"] < math.radians(1.0)
    assert outcome.success
    assert outcome.success == all(
        (c[k] >= b) if op == ">=" else (c[k] <= b) if op == "<=" else (c[k] == b)
        for k, (op, b) in th.items())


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
    assert f2 == set(SECOND_GROUP)
    assert r.info["steps_objects_touching"] == 0
    # the rod is pressed: its contact forces are not zero throughout the rotation
    n1 = first.total_normal_force()[i0:]
    assert float(n1.min()) > 0.0
    # the rod is released: from the sphere's closing on no support holds it, yet it stays
    assert first.release_end < r.info["trajectory"]["phases"]["close_second"][0]


def test_the_grip_comes_from_the_grasp_analysis(outcome, dexmart):
    """Each squeezing joint's bound is the torque J^T lam* of the optimal internal forces on
    PyBullet's contacts (recomputed here with grasp_analysis), the other tripod joints hold
    with 0.6 N m, ring and little keep 0.3 N m; every bound is at most 1 N m."""
    grip, cal = outcome.result.info["grip"], outcome.result.info["calibration"]
    ev = grip.evaluation
    G = grasp_matrix(ev.points, ev.center)
    torch.testing.assert_close(G, ev.G)
    J = hand_jacobian(dexmart, cal.q[-1], ev.links, ev.points)
    w = torch.tensor([0.0, 0.0, -0.05 * 9.81, 0.0, 0.0, 0.0], dtype=torch.float64)
    opt = optimal_internal_forces(G, null_space(G), ev.normals, w, mu=1.0, f_min=1.0, f_max=10.0)
    torch.testing.assert_close(G @ opt.forces, -w, atol=1e-9, rtol=0)  # balances the weight
    tau = J.mT @ opt.forces
    names = dexmart.joint_names
    assert len(grip.squeeze_joints) == 3
    assert {n.split("_")[0] for n in grip.squeeze_joints} == set(SECOND_GROUP)
    for n in grip.squeeze_joints:
        j = names.index(n)
        assert grip.bounds[j] == pytest.approx(max(abs(float(tau[j])), 0.02), rel=1e-6)
        assert grip.offsets[j] == pytest.approx(0.1 * math.copysign(1.0, float(tau[j])))
    for j, n in enumerate(names):
        if n.split("_")[0] in SECOND_GROUP and n not in grip.squeeze_joints:
            assert grip.bounds[j] == 0.6 and grip.offsets.get(j, 0.0) == 0.0
        elif n.split("_")[0] not in SECOND_GROUP:
            assert grip.bounds[j] == 0.3
    assert max(grip.bounds) <= 1.0


def test_tripod_grip_bad_inputs(outcome, dexmart):
    cal = outcome.result.info["calibration"]
    with pytest.raises(ValueError, match="hold_force"):
        tripod_grip(dexmart, cal, cal.n_steps - 1, SECOND_GROUP, 0.3, hold_force=1.5)
    with pytest.raises(ValueError, match="does not touch"):
        tripod_grip(dexmart, cal, cal.n_steps - 1, ("ring",), 0.3)
    with pytest.raises(ValueError, match="finger 'index' does not touch"):
        tripod_grip(dexmart, cal, 0, SECOND_GROUP, 0.3)   # at the start only the thumb does


def test_feedforward_moves_the_contacts_rigidly(outcome, dexmart):
    """The resolved-rate feedforward carries the contact points, fixed on their links, to
    the rigidly rotated points R (p - c) + c (closed form) within 0.05 mm; before ``t_on``
    the controller leaves the trajectory alone."""
    ctrl = outcome.result.info["controller"]
    ev = outcome.result.info["grip"].evaluation
    q0 = outcome.result.info["calibration"].q[-1]
    rv = outcome.result.info["trajectory"]["rotation"]
    fk0, fk1 = dexmart.forward_kinematics(q0), dexmart.forward_kinematics(
        q0 + torch.as_tensor(ctrl._dq[-1]))
    moved = []
    for link, pt in zip(ev.links, ev.points):
        local = fk0[link][:3, :3].mT @ (pt - fk0[link][:3, 3])
        moved.append(fk1[link][:3, :3] @ local + fk1[link][:3, 3])
    want = (ev.points - ev.center) @ axis_angle_to_matrix(rv).mT + ev.center
    err = (torch.stack(moved) - want).norm(dim=-1)
    single = [i for i, f in enumerate(ev.fingers) if ev.fingers.count(f) == 1]
    assert len(single) >= 2
    # a finger touching with one link (3 actuators, 3 constraints) follows exactly; one
    # touching with two links cannot keep both points rigid: the least-squares compromise
    # (measured 2.3 and 3.9 mm over the 0.4 rad turn)
    assert float(err[single].max()) < 5e-5
    assert float(err.max()) < 5e-3
    assert ctrl.log[0][0] >= ctrl.t_on
    # the controller drives the tripod only: ring and little follow their own commands
    r = outcome.result
    i0 = r.step_at(r.info["trajectory"]["phases"]["rotate"][0])
    idx = [j for j, n in enumerate(dexmart.joint_names) if n.split("_")[0] == "ring"]
    q_cmd = r.a_command @ dexmart.coupling.mT + dexmart.coupling_offset
    torch.testing.assert_close(r.q_target[i0:, idx[:3]], q_cmd[i0:, idx[:3]])


def test_pose_feedback_corrects_along_the_rigid_grasp_map(outcome, dexmart):
    """A rotation error e about the commanded axis (fresh controller, first step after the
    window opens) moves the controlled joints by kp J^+ G^T [0; e]: the contact points then
    move by about e x (p - c), the rigid rotation that removes the error."""
    ev = outcome.result.info["grip"].evaluation
    q0 = outcome.result.info["calibration"].q[-1]
    second = _actuators(dexmart, SECOND_GROUP)
    rv = torch.tensor([0.3, 0.0, 0.0], dtype=torch.float64)
    base = torch.eye(4, dtype=torch.float64)
    ctrl = PoseFeedback(dexmart, base, ev.links, ev.points, q0, second, ev.center, rv,
                        (1.0, 2.0), 0.5, grip={}, ki=0.0, translation_gains=(0.0, 0.0))

    class State:
        def __init__(self, t, orientation):
            self.time, self.q, self.targets = t, q0.tolist(), q0.tolist()
            self.object_position = tuple(ev.center.tolist())
            self.object_orientation = orientation

    assert ctrl(State(0.2, (0.0, 0.0, 0.0, 1.0))) is None      # before t_on
    out0 = torch.tensor(ctrl(State(0.6, (0.0, 0.0, 0.0, 1.0))), dtype=torch.float64)
    torch.testing.assert_close(out0, q0.clamp(dexmart.lower, dexmart.upper))  # no correction
    ctrl(State(1.0, (0.0, 0.0, 0.0, 1.0)))                         # the window opens: anchor
    # the object turned by -0.02 rad about x at t = 1: the error is +0.02 rad (kp = 1)
    h = -0.01
    out = torch.tensor(ctrl(State(1.0, (math.sin(h), 0.0, 0.0, math.cos(h)))), dtype=torch.float64)
    fk0, fk1 = dexmart.forward_kinematics(q0), dexmart.forward_kinematics(out)
    e = torch.tensor([0.02, 0.0, 0.0], dtype=torch.float64)
    moved, want = [], []
    for link, pt in zip(ev.links, ev.points):
        local = fk0[link][:3, :3].mT @ (pt - fk0[link][:3, 3])
        moved.append(fk1[link][:3, :3] @ local + fk1[link][:3, 3] - pt)
        want.append(torch.linalg.cross(e, pt - ev.center))
    moved, want = torch.stack(moved), torch.stack(want)
    for i, f in enumerate(ev.fingers):
        if ev.fingers.count(f) == 1:   # exact up to the linearisation (a 0.02 rad step)
            assert float((moved[i] - want[i]).norm()) < 0.03 * float(want[i].norm()) + 1e-6
    cos = float((moved * want).sum() / (moved.norm() * want.norm()))
    assert cos > 0.95   # all contacts together, the two-link finger's compromise included
    with pytest.raises(ValueError, match="window"):
        PoseFeedback(dexmart, base, ev.links, ev.points, q0, second, ev.center, rv, (2.0, 1.0), 0.5)
    with pytest.raises(ValueError, match="points"):
        PoseFeedback(dexmart, base, ev.links, ev.points[:2], q0, second, ev.center, rv,
                     (1.0, 2.0), 0.5)


def test_the_first_object_stays_put_even_when_the_second_fails(dexmart):
    """Priorities: whatever happens to the sphere, the ring / little group keeps the rod. A
    ten times heavier sphere (0.5 kg) defeats the tripod's rotation (measured: it turns the
    wrong way), yet the rod moves under a millimetre and turns under 3 degrees."""
    out = priority_task(dexmart, seed=0, object_mass=0.5)
    c = out.criteria
    assert c["first_translation"] < 0.001
    assert c["first_rotation"] < math.radians(3.0)
    assert c["second_rotation_ratio"] < 0.5 and not out.success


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
    with pytest.raises(ValueError, match="max_rotation_ratio"):
        priority_task(dexmart, plan=plan, max_rotation_ratio=0.9)
    with pytest.raises(ValueError, match="hold_force"):
        priority_task(dexmart, plan=plan, hold_force=2.0)
    with pytest.raises(ValueError, match="spinning_friction"):
        priority_task(dexmart, plan=plan, spinning_friction=-0.001)
    with pytest.raises(ValueError, match="body .rod. spawned in collision"):  # inside the palm
        priority_task(dexmart, plan=plan, rod=default_rod(center=(0.019, 0.075, 0.0)))
    with pytest.raises(ValueError, match=r"`first_close` expected shape \(3,\) or \(6,\)"):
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
    first = _actuators(dexmart, FIRST_GROUP)
    second = _actuators(dexmart, SECOND_GROUP)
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
    # six values: ring and little each their own
    six = (-0.3, 1.5, 1.6, 0.0, 1.4, 1.5)
    a6 = priority_trajectory(dexmart, plan, first_close=six)["a"]
    torch.testing.assert_close(a6[-1, first], torch.tensor(six, dtype=torch.float64))


def test_open_loop_rotation_fails_where_the_feedback_succeeds(outcome, dexmart):
    """The same tripod under the open-loop fingertip-IK trajectory with every motor at
    0.3 N m (the previous controller): the sphere slips toward the ring finger as soon as its
    support fades and does not follow the command (measured: ratio 0.77, direction error
    0.87 rad, the ring finger touching it)."""
    out = priority_task(dexmart, plan=outcome.result.info["plan"], closed_loop=False)
    c = out.criteria
    assert not out.success
    assert c["second_direction_error"] > 0.35 or not c["groups_separate"]


def test_another_tripod_also_follows_its_command(dexmart):
    """The planner's tripod from seed 6 (its first passing seed, 11): the rotation follows
    too (measured: ratio 0.99, direction error 0.05 rad) and the rod stays."""
    out = priority_task(dexmart, seed=6)
    c = out.criteria
    assert out.result.info["plan"].seed == 11
    assert c["held"] and c["groups_separate"]
    assert c["first_translation"] <= 0.005 and c["first_rotation"] <= math.radians(5.0)
    assert 0.8 <= c["second_rotation_ratio"] <= 1.2 and c["second_direction_error"] < 0.2
    assert out.success
