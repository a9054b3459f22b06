"""Scene hooks: extra bodies (add_body, body_releases, BodyRecord, as_seen_from),
articulated objects (build_object, object_joints), replay, and their bad inputs."""

from __future__ import annotations

import pybullet as p
import pytest
import torch

from experiments.scenes.runner import Scene
from experiments.scenes.tasks import grasp_trajectory, plan_executable_grasp
from hand_models.objects import Cube, Sphere

MASS, MU, FORCE = 0.05, 1.0, 0.3


def _scene(hand, obj, **kw):
    return Scene(hand, obj, object_mass=MASS, friction=MU, max_force=FORCE, **kw)


@pytest.fixture(scope="module")
def plan(dexmart):
    return plan_executable_grasp(dexmart, Sphere(0.025), "tripodal",
                                 lambda o: _scene(dexmart, o), seeds=range(4, 8))


def _pose(x, y, z):
    T = torch.eye(4, dtype=torch.float64)
    T[:3, 3] = torch.tensor([x, y, z], dtype=torch.float64)
    return T


def test_an_extra_body_falls_freely_or_stays_on_its_support(dexmart):
    """Recorded like the object: an unsupported ball falls as z0 - g t^2 / 2 (PyBullet's
    semi-implicit Euler: -g dt^2 n(n+1)/2 after n steps), a supported one stays put until
    its support fades."""
    far = Cube(0.01).with_pose(_pose(0.3, 0.0, 0.0))   # the object, far from everything
    with _scene(dexmart, far, split_fingers=True) as scene:
        free = scene.add_body(Sphere(0.01).with_pose(_pose(-0.3, 0.0, 0.0)), name="free",
                              mass=0.02)
        # PyBullet damps every body's velocity by default (0.04): off for the closed form
        p.changeDynamics(free, -1, linearDamping=0.0, physicsClientId=scene.client)
        scene.add_body(Sphere(0.01).with_pose(_pose(-0.3, 0.2, 0.0)), name="held", mass=0.02)
        t = torch.tensor([0.0, 0.5], dtype=torch.float64)
        a = torch.zeros(2, dexmart.n_actuators, dtype=torch.float64)
        r = scene.run(t, a=a, release_time=10.0, body_releases={"held": (0.25, 0.0)})
    dt, n = r.time_step, torch.arange(1, r.n_steps + 1, dtype=torch.float64)
    fall = r.bodies["free"].pose_world[:, 2, 3] - r.bodies["free"].pose_world[0, 2, 3]
    expect = -9.81 * dt * dt * (n * (n + 1) / 2 - 1)
    torch.testing.assert_close(fall, expect, atol=1e-6, rtol=0)
    held = r.bodies["held"]
    i = r.step_at(0.25)
    assert float((held.pose_world[:i, :3, 3] - held.pose_world[0, :3, 3]).abs().max()) < 1e-6
    assert float(held.pose_world[-1, 2, 3] - held.pose_world[i, 2, 3]) < -0.01
    assert held.release_time == 0.25 and held.release_end == 0.25
    assert r.bodies["free"].release_time is None
    # the object is supported (release at 10 s): it does not move
    assert float((r.object_pose_world[-1] - r.object_pose_world[0]).abs().max()) < 1e-6
    # hand-frame poses are the world poses seen from the base
    torch.testing.assert_close(held.pose, torch.linalg.inv(r.base_pose) @ held.pose_world)
    assert held.joints is None and held.contact_table.shape == (0, 16)
    assert not bool(held.touching_object.any())


def test_a_body_grasped_as_an_extra_body_is_analysed_as_the_object(dexmart, plan):
    """The planned tripod grasp of the sphere executed twice: once with the sphere as the
    scene's object, once as an extra body (the object a cube far away). The two runs see
    the same physics, so `as_seen_from` gives the same grasp analysis."""
    traj = grasp_trajectory(dexmart, plan.grasp, t_hold=0.5, pre_shape=plan.pre_shape,
                            a_grasp=plan.a_grasp)
    kw = dict(phases=traj.phases)
    with _scene(dexmart, plan.grasp.object) as scene:
        ref = scene.run(traj.t, a=traj.a, release_time=traj.release_time,
                        release_duration=traj.release_duration, **kw)
    far = Cube(0.01).with_pose(_pose(0.3, 0.0, 0.0))
    with _scene(dexmart, far) as scene:
        scene.add_body(plan.grasp.object, name="ball", mass=MASS)
        run = scene.run(traj.t, a=traj.a, release_time=100.0,
                        body_releases={"ball": (traj.release_time, traj.release_duration)},
                        **kw)
    seen = run.as_seen_from("ball")
    s_ref, s = ref.summary(), seen.summary()
    assert s["grasp_type"] == s_ref["grasp_type"] == "tripodal"
    assert not s["drop_dropped"] and not s_ref["drop_dropped"]
    assert seen.object_mass == MASS and seen.release_time == traj.release_time
    # the same contacts while the support holds it (before the fade the runs are identical
    # up to the solver's row order)
    i = ref.step_at(traj.release_time)
    torch.testing.assert_close(seen.contact_counts()[:i], ref.contact_counts()[:i])
    torch.testing.assert_close(seen.object_pose_world[:i], ref.object_pose_world[:i],
                               atol=1e-6, rtol=0)
    final = (seen.object_pose_world[-1, :3, 3] - ref.object_pose_world[-1, :3, 3]).norm()
    assert float(final) < 3e-3
    # the view moves the object into `bodies`
    assert set(seen.bodies) == {"object"}
    torch.testing.assert_close(seen.bodies["object"].pose_world, run.object_pose_world)
    with pytest.raises(ValueError, match="no extra body 'nope'"):
        run.as_seen_from("nope")


class _Hinged(Scene):
    """An articulated object: a plate (the base) with a flap on a revolute joint."""

    def build_object(self, object_world):
        cid = self.client
        plate = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.01, 0.01, 0.002],
                                       physicsClientId=cid)
        flap = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.01, 0.01, 0.001],
                                      physicsClientId=cid)
        T = object_world.pose
        body = p.createMultiBody(
            baseMass=self.object_mass, baseCollisionShapeIndex=plate,
            basePosition=T[:3, 3].tolist(), linkMasses=[0.01],
            linkCollisionShapeIndices=[flap], linkVisualShapeIndices=[-1],
            linkPositions=[[0.02, 0.0, 0.0]], linkOrientations=[[0, 0, 0, 1]],
            linkInertialFramePositions=[[0.01, 0.0, 0.0]],
            linkInertialFrameOrientations=[[0, 0, 0, 1]], linkParentIndices=[0],
            linkJointTypes=[p.JOINT_REVOLUTE], linkJointAxis=[[0.0, 1.0, 0.0]],
            physicsClientId=cid)
        p.setJointMotorControl2(body, 0, p.VELOCITY_CONTROL, force=0.0, physicsClientId=cid)
        p.resetJointState(body, 0, 0.3, physicsClientId=cid)
        self.object_joints = (0,)
        return body


def test_articulated_object_joints_are_recorded_reset_and_replayed(dexmart):
    obj = Cube(0.01).with_pose(_pose(0.3, 0.0, 0.0))
    with _Hinged(dexmart, obj, object_mass=MASS) as scene:
        t = torch.tensor([0.0, 0.4], dtype=torch.float64)
        a = torch.zeros(2, dexmart.n_actuators, dtype=torch.float64)
        r1 = scene.run(t, a=a, release_time=100.0)
        r2 = scene.run(t, a=a, release_time=100.0)   # starts again from 0.3 rad
        assert r1.object_joints.shape == (r1.n_steps, 1)
        # the flap swings down under gravity from its initial 0.3 rad
        assert abs(float(r1.object_joints[-1, 0] - r1.object_joints[0, 0])) > 0.1
        # recorded after the first step: a 10 g flap 1 cm from its hinge gains ~g/r dt^2
        assert float(r1.object_joints[0, 0]) == pytest.approx(0.3, abs=0.02)
        torch.testing.assert_close(r2.object_joints, r1.object_joints, atol=0, rtol=0)
        # replay puts the recorded joint value back
        k = r1.n_steps // 2
        scene.replay(r1, k)
        v = p.getJointState(scene.object_id, 0, physicsClientId=scene.client)[0]
        assert v == pytest.approx(float(r1.object_joints[k, 0]), abs=1e-12)
        pos = p.getBasePositionAndOrientation(scene.object_id, physicsClientId=scene.client)[0]
        torch.testing.assert_close(torch.tensor(pos, dtype=torch.float64),
                                   r1.object_pose_world[k, :3, 3], atol=1e-9, rtol=0)
        with pytest.raises(ValueError, match="outside the recorded run"):
            scene.replay(r1, r1.n_steps)


def test_bad_bodies_raise(dexmart, plan):
    far = Cube(0.01).with_pose(_pose(0.3, 0.0, 0.0))
    with _scene(dexmart, far) as scene:
        scene.add_body(Sphere(0.01).with_pose(_pose(-0.3, 0.0, 0.0)), name="b")
        for bad in ("", "object", "b", 3):
            with pytest.raises(ValueError, match="`name`"):
                scene.add_body(Sphere(0.01).with_pose(_pose(-0.3, 0.1, 0.0)), name=bad)
        with pytest.raises(ValueError, match="not an extra body"):
            scene.add_body(scene.object_id, name="again")
        with pytest.raises(ValueError, match="not an extra body"):
            scene.add_body(999, name="ghost")
        with pytest.raises(TypeError, match="Primitive or a PyBullet body id"):
            scene.add_body("sphere", name="str")
        with pytest.raises(ValueError, match="`joints`"):
            scene.add_body(Sphere(0.01).with_pose(_pose(-0.3, 0.2, 0.0)), name="j",
                           joints=(0,))
        with pytest.raises(ValueError, match="mass"):
            scene.add_body(Sphere(0.01).with_pose(_pose(-0.3, 0.2, 0.0)), name="m", mass=-1)
        t = torch.tensor([0.0, 0.1], dtype=torch.float64)
        a = torch.zeros(2, dexmart.n_actuators, dtype=torch.float64)
        with pytest.raises(ValueError, match="`body_releases` names 'x'"):
            scene.run(t, a=a, body_releases={"x": (0.0, 0.1)})
        with pytest.raises(ValueError, match=r"\(release_time, duration\)"):
            scene.run(t, a=a, body_releases={"b": (0.0,)})
        with pytest.raises(ValueError, match="no extra body 'zz'"):
            scene.set_state(torch.zeros(dexmart.n_joints, dtype=torch.float64),
                            scene.object_world.pose, bodies={"zz": (torch.eye(4), None)})
    # a body inside the hand at the first posture
    with _scene(dexmart, far) as scene:
        scene.add_body(plan.grasp.object.with_pose(plan.grasp.object.pose), name="ball")
        q_closed = dexmart.joints_from_actuators(plan.a_grasp) + 0.3
        t = torch.tensor([0.0, 0.1], dtype=torch.float64)
        with pytest.raises(ValueError, match="body 'ball' spawned in collision"):
            scene.run(t, q=q_closed.expand(2, -1))


def test_a_controller_sees_the_last_step_and_replaces_the_targets(dexmart):
    """The feedback hook: it is called once per step with the state after the previous
    step, and the targets it returns are the ones executed and recorded."""
    far = Cube(0.01).with_pose(_pose(0.3, 0.0, 0.0))
    lo, hi = dexmart.actuator_lower, dexmart.actuator_upper
    a = torch.stack([lo + 0.2 * (hi - lo), lo + 0.8 * (hi - lo)])
    t = torch.tensor([0.0, 0.5], dtype=torch.float64)
    hold = dexmart.joints_from_actuators(a[0]).tolist()
    seen = []

    def controller(state):
        seen.append((state.step, state.time, list(state.q), state.object_position))
        return hold

    with _scene(dexmart, far) as scene:
        r = scene.run(t, a=a, controller=controller)   # no support: the cube falls
        free = scene.run(t, a=a)
        with pytest.raises(ValueError, match="the controller returned 3 joint targets"):
            scene.run(t, a=a, controller=lambda s: [0.0, 0.0, 0.0])
    assert [s[0] for s in seen] == list(range(r.n_steps))
    assert seen[5][1] == pytest.approx(5 * r.time_step)
    for i in (1, 10, r.n_steps - 1):   # the state is the record of the step before
        torch.testing.assert_close(torch.tensor(seen[i][2], dtype=torch.float64), r.q[i - 1])
        torch.testing.assert_close(torch.tensor(seen[i][3], dtype=torch.float64),
                                   r.object_pose_world[i - 1, :3, 3])
    # the hand held its start posture (coupled joints following their masters)
    master = [j for j in range(dexmart.n_joints) if j not in {f[0] for f in scene._followers}]
    torch.testing.assert_close(r.q_target[:, master],
                               torch.tensor(hold, dtype=torch.float64)[master].expand(
                                   r.n_steps, -1))
    assert float((r.q[-1] - torch.tensor(hold, dtype=torch.float64)).abs().max()) < 0.02
    assert float((free.q[-1] - r.q[-1]).abs().max()) > 0.2   # without it the hand closes
