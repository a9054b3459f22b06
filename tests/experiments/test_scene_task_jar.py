"""Closing a jar (issue 6, item 2, rotation primitive): the jointed jar model, its readings
against PyBullet's own joint states, the closed-loop stop and the task scene over its
documented range."""

from __future__ import annotations

import math

import pybullet as p
import pytest
import torch

from experiments.motion import axis_angle_to_matrix
from experiments.scenes.runner import StepState
from experiments.scenes.task_jar import JarScene, LidStop, jar_task, lid_turn_from_poses
from hand_models.objects import Cylinder, Sphere
from hand_models.pybullet_io import pose_to_matrix

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def outcome(dexmart):
    return jar_task(dexmart)


def _far_lid() -> Cylinder:
    """A lid far below the open hand (nothing touches it)."""
    T = torch.eye(4, dtype=torch.float64)
    T[:3, 3] = torch.tensor([0.0, 0.0, -0.15], dtype=torch.float64)
    return Cylinder(0.022, 0.025, pose=T)


def _open(hand):
    return hand.joints_from_actuators(hand.clamp_actuators(
        torch.zeros(hand.n_actuators, dtype=torch.float64)))


def _quat_z(angle: float) -> list[float]:
    """(x, y, z, w) of a rotation by ``angle`` about z."""
    return [0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2)]


def _succeeded(o) -> None:
    """The issue's criteria, asserted on the measured numbers."""
    c = o.criteria
    assert c["held"]
    assert 0.5 <= c["turn_ratio"] <= 1.5
    assert c["final_gap"] <= 1e-3
    assert o.success


def test_lid_turn_from_poses_closed_form_and_unwrap():
    jar = torch.eye(4, dtype=torch.float64)
    jar[:3, 3] = torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64)
    angles = torch.linspace(0.0, 5.0, 26, dtype=torch.float64)  # past pi: unwrapped
    lids = torch.eye(4, dtype=torch.float64).repeat(26, 1, 1)
    # a closing turn: the lid rotates by -angle about the upward axis
    lids[:, :3, :3] = axis_angle_to_matrix(-angles[:, None] * torch.tensor(
        [0.0, 0.0, 1.0], dtype=torch.float64))
    torch.testing.assert_close(lid_turn_from_poses(lids, jar), angles)
    torch.testing.assert_close(lid_turn_from_poses(lids[3], jar), angles[3])


def test_lid_stop_reads_the_turn_and_holds_the_measured_grip():
    """The controller: the closing turn from quaternions (closed form, unwrapped past pi),
    nothing before the turn starts, the squeeze stored at the start, then the measured
    joints plus that squeeze from the first step at or past the angle on."""
    jar = _quat_z(0.3)
    stop = LidStop(0.5, 1.0, jar)
    for ang in (0.0, 1.0, 2.0, 3.0, 4.0, 5.0):  # the lid at -ang relative to the jar
        assert stop.turn(_quat_z(0.3 - ang)) == pytest.approx(ang, abs=1e-9)
    stop = LidStop(0.5, 1.0, jar)

    def state(step, time, q, targets, lid_turn):
        return StepState(step, time, list(q), list(targets), (0.0, 0.0, 0.0),
                         tuple(_quat_z(0.3 - lid_turn)), None)

    assert stop(state(0, 0.5, [0.0, 0.0], [1.0, 1.0], 0.9)) is None  # before t_start
    assert stop(state(1, 1.0, [0.1, 0.2], [0.3, 0.3], 0.1)) is None  # squeeze (0.2, 0.1)
    assert stop(state(2, 1.1, [0.2, 0.2], [0.6, 0.6], 0.49)) is None and stop.stop_step is None
    held = stop(state(3, 1.2, [0.4, 0.3], [0.9, 0.9], 0.51))
    assert held == pytest.approx([0.6, 0.4])
    assert (stop.stop_step, stop.stop_time) == (3, 1.2)
    assert stop.turn_at_stop == pytest.approx(0.51)
    assert stop(state(4, 1.3, [0.0, 0.0], [2.0, 2.0], 0.0)) == pytest.approx([0.6, 0.4])


def test_jar_joints_match_pybullet_and_poses(dexmart):
    """The reported (gap, turn) are PyBullet's joint states, and the lid pose relative to
    the jar agrees with them (sign: the closing turn is clockwise seen from above)."""
    with JarScene(dexmart, _far_lid(), gap=0.004) as scene:
        assert scene.object_joints == (0, 1)
        gap0, ang0 = scene.lid_joints()
        assert gap0 == pytest.approx(0.004, abs=1e-12) and ang0 == pytest.approx(0.0, abs=1e-12)
        # the jar's weld keeps the jar at the pose read from the link state
        st = p.getLinkState(scene.object_id, 1, computeForwardKinematics=True,
                            physicsClientId=scene.client)
        torch.testing.assert_close(scene.jar_pose_world(), pose_to_matrix(st[4], st[5]))
        # set the thread and the gap; read them back from PyBullet and from the poses
        scene._reset_joints(0.002, 0.7)
        gap, ang = scene.lid_joints()
        js = p.getJointState(scene.object_id, 1, physicsClientId=scene.client)
        assert ang == js[0] == pytest.approx(0.7)
        assert gap == pytest.approx(0.002)
        lid = scene.object_pose_world()
        st = p.getLinkState(scene.object_id, 1, computeForwardKinematics=True,
                            physicsClientId=scene.client)
        jar = pose_to_matrix(st[4], st[5])
        assert float(lid_turn_from_poses(lid, jar)) == pytest.approx(0.7, abs=1e-6)
        # the jar sits seat_offset + gap below the lid along the lid's -z
        rel = torch.linalg.inv(lid) @ jar
        assert float(-rel[2, 3]) == pytest.approx(scene.seat_offset + 0.002, abs=1e-6)
        # the runner restores the build-time joints (gap, no turn)
        scene.reset_bodies()
        assert scene.lid_joints() == pytest.approx((0.004, 0.0), abs=1e-12)


def test_jar_bodies_carry_the_contact_parameters(dexmart):
    """Lid and jar carry the scene's Coulomb coefficient and soft-finger spinning friction
    (the hand's links carry 1 and 0: Bullet combines them into exactly these)."""
    with JarScene(dexmart, _far_lid(), friction=1.2, spinning_friction=0.003) as scene:
        for link in (-1, 1):
            info = p.getDynamicsInfo(scene.object_id, link, physicsClientId=scene.client)
            assert info[1] == pytest.approx(1.2) and info[7] == pytest.approx(0.003)


def test_untouched_lid_seats_under_gravity_and_jar_stays(dexmart):
    """Free of the hand, the lid slides down its frictionless prismatic joint onto the seat
    (gap 0 within the limit's softness) without turning; the welded jar does not move; the
    runner records both joints every step."""
    q = _open(dexmart)
    t = torch.tensor([0.0, 0.5], dtype=torch.float64)
    with JarScene(dexmart, _far_lid(), gap=0.006) as scene:
        jar0 = scene.jar_pose_world()
        z0 = float(scene.object_pose_world()[2, 3])
        r = scene.run(t, q.expand(2, -1))
        gap, ang = scene.lid_joints()
        st = p.getLinkState(scene.object_id, 1, computeForwardKinematics=True,
                            physicsClientId=scene.client)
        jar1 = pose_to_matrix(st[4], st[5])
    assert abs(gap) < 5e-4 and abs(ang) < 1e-3
    assert float(r.object_pose_world[-1, 2, 3]) == pytest.approx(z0 - 0.006, abs=5e-4)
    assert float((jar1[:3, 3] - jar0[:3, 3]).norm()) < 5e-4
    assert r.contact_counts().sum() == 0
    assert r.object_joints.shape == (r.n_steps, 2)
    assert tuple(r.object_joints[-1].tolist()) == pytest.approx((gap, ang), abs=1e-12)
    fall = z0 - r.object_pose_world[:, 2, 3]  # the gap closes as the lid falls
    torch.testing.assert_close(r.object_joints[:, 0], 0.006 - fall, atol=2e-4, rtol=0.0)


def test_jar_task_criteria_are_measured(outcome):
    c, r = outcome.criteria, outcome.result
    # the turn read from PyBullet's revolute joint equals the one from the recorded poses,
    # at the end and at every recorded step
    assert c["turn"] == pytest.approx(c["turn_from_poses"], abs=1e-3)
    torch.testing.assert_close(r.object_joints[:, 1], r.info["turn_history"], atol=2e-3,
                               rtol=0.0)
    assert c["final_gap"] == pytest.approx(float(r.object_joints[-1, 0]), abs=1e-12)
    assert c["turn_ratio"] == pytest.approx(c["turn"] / c["commanded_angle"])
    assert c["turn_error"] == pytest.approx(abs(c["turn_ratio"] - 1.0))
    assert c["peak_turn"] == pytest.approx(float(r.info["turn_history"].max()))
    assert c["turn_in_phase"] == pytest.approx(c["turn_from_poses"] - c["turn_before"])
    assert r.info["gap_final"] == c["final_gap"]
    assert set(r.phases) >= {"close", "release", "hold", "place", "turn", "final"}
    assert r.info["turn_history"].shape == (r.n_steps,)
    # the turn phase ends where the controller stopped
    assert c["stopped"] and r.phases["turn"][1] == c["stop_time"] == r.phases["final"][0]
    # the verdict is the conjunction of the thresholds
    ok = c["turn_error"] <= 0.5 and c["final_gap"] <= 1e-3 and c["held"]
    assert outcome.success == ok
    assert outcome.thresholds == {"turn_error": ("<=", 0.5), "final_gap": ("<=", 1e-3),
                                  "held": ("==", True)}


def test_jar_task_default_outcome(outcome):
    """What the physics achieves with the defaults (Dexmart, 0.3 rad commanded): the lid
    turned within half the commanded angle, seated, still in the hand."""
    c = outcome.criteria
    _succeeded(outcome)
    assert c["fingers_in_contact"] == 3  # thumb, index and middle still on the lid
    assert c["peak_turn"] < 1.5 * 0.3
    # the planner skipped the grasps whose contacts touch the lid's lower rim
    plan = outcome.result.info["plan"]
    P = plan.grasp.object.pose
    z = ((plan.grasp.points - P[:3, 3]) @ P[:3, :3])[:, 2]
    assert float(z.min()) + 0.0125 >= 0.002
    assert any("lower edge" in why for _, why in plan.attempts)
    # the recalibrated turn keeps every finger on the lid through the turn and the hold
    r = outcome.result
    hand = r.hand
    first = r.step_at(r.phases["turn"][0])
    fingers = [hand.finger_of_link(r.link_names[int(k)]) for k in r.contact_link]
    for f in plan.grasp.fingers:
        steps = {int(i) for i, g in zip(r.contact_step, fingers) if g == f and i >= first}
        assert len(steps) >= 0.95 * (r.n_steps - first), f


def test_closed_loop_stop_fires_on_the_measured_turn(outcome):
    """The controller fired at the first step of the turn whose preceding lid pose had
    turned by the commanded angle, and from then on held one posture."""
    r, c = outcome.result, outcome.criteria
    stop, hist = r.info["stop"], r.info["turn_history"]
    k = stop.stop_step
    i1 = r.step_at(r.phases["turn"][0])
    assert float(hist[k - 1]) == pytest.approx(stop.turn_at_stop, abs=1e-9)
    assert stop.turn_at_stop >= 0.3 > float(hist[i1:k - 1].max())
    assert c["stop_time"] == pytest.approx(k * r.time_step)
    # the actuated joints' targets after the stop: one posture, kept to the end (the
    # coupled distal joints follow their masters' measured angles)
    hand = r.hand
    masters = [hand.joint_names.index(n) for n in hand.actuator_names]
    tg = r.q_target[k:, masters]
    torch.testing.assert_close(tg, tg[:1].expand_as(tg), atol=1e-12, rtol=0.0)
    assert not torch.allclose(r.q_target[k - 1, masters], tg[0])  # it did change there


def test_arm_press_is_force_limited(outcome):
    """The arm's target goes gap + press = 10 mm down, but the seated lid stops the hand
    before it: the arm presses with its force bound instead of forcing the position."""
    r = outcome.result
    drop = float(r.base_poses[0, 2, 3] - r.base_poses[-1, 2, 3])
    assert 0.004 < drop < 0.009
    assert outcome.criteria["final_gap"] <= 1e-3


@pytest.mark.parametrize("kw", [{"angle": 0.8}, {"angle": 0.2, "thread_friction": 0.01}])
def test_jar_task_succeeds_across_the_documented_range(dexmart, outcome, kw):
    """Two other points of the documented sweep, same grasp: the largest angle, and the
    smallest angle on the stiffest thread."""
    o = jar_task(dexmart, plan=outcome.result.info["plan"], **kw)
    _succeeded(o)
    assert o.criteria["stopped"]


def test_jar_task_same_seed_same_outcome(dexmart, outcome):
    again = jar_task(dexmart, seed=0)
    assert again.criteria == outcome.criteria
    torch.testing.assert_close(again.result.object_pose_world, outcome.result.object_pose_world)


@pytest.mark.parametrize("kw, match", [
    ({"angle": 0.0}, "`angle`"), ({"angle": float("nan")}, "`angle`"),
    ({"gap": -0.001}, "`gap`"), ({"press": -0.001}, "`press`"),
    ({"arm_force": 0.0}, "arm_force"), ({"overdrive": 0.9}, "overdrive"),
    ({"rim_margin": -0.001}, "rim_margin"),
    ({"t_turn": 0.0}, "t_turn"), ({"turn_tolerance": 0.0}, "turn_tolerance"),
    ({"seat_tolerance": 0.0}, "seat_tolerance"), ({"n_move": 1}, "n_move")])
def test_jar_task_bad_input(dexmart, kw, match):
    with pytest.raises(ValueError, match=match):
        jar_task(dexmart, **kw)


def test_jar_task_no_grasp_clear_of_the_rim(dexmart):
    """Planning seed 4 gives a grasp whose middle fingertip sits on the lid's lower edge:
    alone it is refused, with the reason."""
    with pytest.raises(ValueError, match="lower edge"):
        jar_task(dexmart, seeds=[4])


def test_jar_scene_bad_input(dexmart):
    with pytest.raises(ValueError, match="`gap`"):
        JarScene(dexmart, _far_lid(), gap=0.03, gap_max=0.03)
    with pytest.raises(ValueError, match="thread_friction"):
        JarScene(dexmart, _far_lid(), thread_friction=-1.0)
    with pytest.raises(ValueError, match="thread_damping"):
        JarScene(dexmart, _far_lid(), thread_damping=-1.0)
    with pytest.raises(ValueError, match="jar_radius"):
        JarScene(dexmart, _far_lid(), jar_radius=0.0)
    with pytest.raises(TypeError, match="Cylinder"):
        JarScene(dexmart, Sphere(0.02, center=(0.0, 0.0, -0.15)))
    with JarScene(dexmart, _far_lid()) as scene:  # a wrong trajectory: the runner's error
        with pytest.raises(ValueError, match="samples"):
            scene.run(torch.tensor([0.0, 1.0], dtype=torch.float64),
                      _open(dexmart).expand(3, -1))
