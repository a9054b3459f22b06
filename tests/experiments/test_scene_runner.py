"""Scene runner: physics outcomes of executed grasps, contact conventions against PyBullet's
own kinematics, determinism, images and bad input (issue 6, item 1)."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest
import torch

from experiments.motion import axis_angle_to_matrix
from experiments.scenes.analysis import (
    contacts_in_hand_frame, detect_drop, evaluate_grasp, evaluate_step, grasp_type,
    merge_contacts, motion_tracking, rotation_vector)
from experiments.scenes.runner import Scene, interpolate_trajectory
from experiments.scenes.tasks import (
    default_rotation_axis, grasp_trajectory, object_motion_trajectory, plan_executable_grasp)
from grasp_analysis.contacts import grasp_matrix, hand_jacobian
from hand_models.hand import load_hand
from hand_models.objects import Cube, Sphere

MASS, MU, FORCE = 0.05, 1.0, 0.3


def _load(name: str, tmp_path_factory):
    """A built-in hand; the Dexmart URDF is built on the fly if it is not committed yet."""
    try:
        return load_hand(name)
    except (ValueError, FileNotFoundError):
        from hand_models.hands import dexmart, barrett

        build = {"dexmart": dexmart.build_dexmart_urdf, "barrett": barrett.build_barrett_urdf}
        path = tmp_path_factory.mktemp("urdf") / f"{name}.urdf"
        path.write_text(build[name](), encoding="utf-8")
        return load_hand(path)


@pytest.fixture(scope="module")
def dexmart(tmp_path_factory):
    return _load("dexmart", tmp_path_factory)


def _scene(hand, obj, **kw):
    return Scene(hand, obj, object_mass=MASS, friction=MU, max_force=FORCE, **kw)


@pytest.fixture(scope="module")
def plan(dexmart):
    """An executable tripodal grasp of a 25 mm sphere (planned, calibrated, 1 s trial)."""
    return plan_executable_grasp(dexmart, Sphere(0.025), "tripodal",
                                 lambda o: _scene(dexmart, o), seeds=range(4, 8))


@pytest.fixture(scope="module")
def tripod(plan):
    return plan.grasp


@pytest.fixture(scope="module")
def held(dexmart, plan, tmp_path_factory):
    """The tripod grasp executed with the palm facing down: close, release, hold 2 s. The
    scene stays open for the tests that query PyBullet."""
    tripod = plan.grasp
    out = tmp_path_factory.mktemp("media")
    scene = _scene(dexmart, tripod.object)
    traj = grasp_trajectory(dexmart, tripod, t_hold=2.0, pre_shape=plan.pre_shape,
                            a_grasp=plan.a_grasp)
    result = scene.run(traj.t, a=traj.a, phases=traj.phases, release_time=traj.release_time,
                       release_duration=traj.release_duration, snapshots=out / "snap",
                       gif=out / "run.gif", gif_fps=4.0)
    yield scene, result, traj
    scene.close()


# ----------------------------------------------------------------------------- physics
def test_tripod_grasp_holds_sphere_against_gravity(held, dexmart):
    scene, result, traj = held
    start = result.step_at(traj.phases["hold"][0])
    assert float(result.times[-1] - result.times[start]) >= 2.0 - 1e-9
    disp = (result.object_pose[start:, :3, 3] - result.object_pose[start, :3, 3]).norm(dim=-1)
    assert float(disp.max()) < 5e-3
    assert not detect_drop(result, start)["dropped"]
    gt = grasp_type(result.contacts_at(-1).links, dexmart)
    # three fingers, no palm (the fingers' middle links may touch too: "intermediate")
    assert gt["name"] == "tripodal" and gt["kind"] in ("precision", "intermediate")
    assert gt["fingers"] == ["thumb", "index", "middle"]
    # the hand holds it: the object hangs below the palm, away from any support
    assert result.release_end is not None and float(result.times[start]) > result.release_end
    s = result.summary()
    assert s["grasp_type"] == "tripodal" and not s["drop_dropped"]
    assert s["displacement_max"] == pytest.approx(float(disp.max()))


def test_contact_forces_balance_the_weight(held, dexmart):
    """PyBullet's normal and friction forces, as the runner converts them, hold the object:
    over the static hold their mean sum is -m g (per step the solver's forces jitter by a few
    tenths of a newton around it), and the opposite friction sign would not balance."""
    _, result, traj = held
    start = result.step_at(traj.phases["hold"][0])
    weight = torch.tensor([0.0, 0.0, -9.81 * MASS], dtype=torch.float64)
    mean = result.total_contact_force()[start:].mean(0)
    torch.testing.assert_close(mean, -weight, atol=0.02 * 9.81 * MASS, rtol=0)
    wrong = torch.zeros(3, dtype=torch.float64)
    for i in range(start, result.n_steps, 10):
        c = result.contacts_at(i)
        wrong += (c.normal_forces[:, None] * c.normals - (
            c.friction_forces[:, :, None] * c.friction_directions).sum(-2)).sum(0)
    wrong /= len(range(start, result.n_steps, 10))
    assert float((wrong + weight).norm()) > 0.5 * 9.81 * MASS
    # the per-step table and StepContacts agree
    c = result.contacts_at(-1)
    torch.testing.assert_close(c.forces.sum(0), result.total_contact_force()[-1])
    # friction within the cone (PyBullet's cone, up to solver tolerance)
    assert bool((c.friction_forces.norm(dim=-1) <= MU * c.normal_forces * 1.01 + 1e-6).all())
    ev = evaluate_step(result, result.n_steps - 1)
    assert ev.equilibrium_residual.shape == (6,)


def test_grasp_matrix_and_jacobian_from_pybullet_contacts(held, dexmart):
    """G and J built from PyBullet's contact points equal the kinematic ones for the same
    material points: each point is fixed in its link with PyBullet's link pose and mapped
    through our forward kinematics; J is checked against PyBullet's calculateJacobian."""
    scene, result, _ = held
    last = result.n_steps - 1
    # the scene is at the last step: PyBullet link poses are those of the recorded state
    torch.testing.assert_close(scene.pb_hand.joint_positions(), result.q[last])
    c = contacts_in_hand_frame(result.contacts_at(last), result.base_pose)
    m = merge_contacts(c, dexmart)
    assert len(m) == 3
    center = result.object_pose[last, :3, 3]
    G_sim = grasp_matrix(m.points, center)
    poses = scene.pb_hand.link_poses(frame="hand")
    fk = dexmart.forward_kinematics(result.q[last])
    kin_pts = []
    for link, pt in zip(m.links, m.points):
        local = poses[link][:3, :3].mT @ (pt - poses[link][:3, 3])
        kin_pts.append(fk[link][:3, :3] @ local + fk[link][:3, 3])
    kin_pts = torch.stack(kin_pts)
    torch.testing.assert_close(kin_pts, m.points, atol=1e-5, rtol=0)
    torch.testing.assert_close(grasp_matrix(kin_pts, center), G_sim, atol=1e-5, rtol=0)
    # hand Jacobian vs PyBullet's, per part of the split hand (fixed base: each finger is its
    # own multibody, columns = its movable joints in PyBullet order; the other fingers'
    # columns of ours must vanish)
    pbh = scene.pb_hand
    assert pbh.split and len(pbh.body_ids) == 6
    J = hand_jacobian(dexmart, result.q[last], m.links, kin_pts)  # (9, Q)
    R_wh = result.base_pose[:3, :3]
    q_list = result.q[last].tolist()
    pts_w = m.points @ R_wh.mT + result.base_pose[:3, 3]
    for ci, (link, pt_w) in enumerate(zip(m.links, pts_w)):
        body, li = pbh.link_refs[link]
        movable = [i for i in range(p.getNumJoints(body, physicsClientId=scene.client))
                   if p.getJointInfo(body, i, physicsClientId=scene.client)[2] != p.JOINT_FIXED]
        cols = {j: movable.index(idx) for j, (b, idx) in enumerate(pbh.joint_refs) if b == body}
        q_pb = [0.0] * len(movable)
        for j, k in cols.items():
            q_pb[k] = q_list[j]
        st = p.getLinkState(body, li, computeForwardKinematics=True, physicsClientId=scene.client)
        # calculateJacobian's point is relative to the URDF link frame (st[4], st[5]) here;
        # its docs say the centre of mass, which gives a wrong column for the joint the link
        # origin lies on (checked)
        org = torch.tensor(st[4], dtype=torch.float64)
        R_l = torch.tensor(p.getMatrixFromQuaternion(st[5]), dtype=torch.float64).reshape(3, 3)
        local = (R_l.mT @ (pt_w - org)).tolist()
        lin, _ = p.calculateJacobian(body, li, local, q_pb, [0.0] * len(q_pb),
                                     [0.0] * len(q_pb), physicsClientId=scene.client)
        lin = R_wh.mT @ torch.tensor(lin, dtype=torch.float64)
        ours = J[3 * ci:3 * ci + 3]
        for j in range(dexmart.n_joints):
            expected = lin[:, cols[j]] if j in cols else torch.zeros(3, dtype=torch.float64)
            torch.testing.assert_close(ours[:, j], expected, atol=1e-5, rtol=0)


def test_simulated_analysis_against_kinematic_prediction(held, dexmart, tripod):
    _, result, _ = held
    sim = evaluate_step(result, result.n_steps - 1)
    kin = evaluate_grasp(dexmart, tripod.q, tripod.links, tripod.points, tripod.normals,
                         tripod.object.position, w=sim.w, mu=MU)
    from experiments.scenes.analysis import compare_grasps

    cmp = compare_grasps(sim, kin)
    assert cmp["matched_fingers"] == ["thumb", "index", "middle"]
    assert not cmp["missing_fingers"]
    # the physical contacts stay near the planned ones (within a finger radius or two)
    assert max(cmp["point_error"].values()) < 0.03
    assert sim.G.shape == (6, 9) and sim.J.shape == (9, dexmart.n_joints)
    assert sim.force_closure and math.isfinite(sim.cost)
    for name, (a, b) in cmp["indices"].items():
        assert math.isfinite(a) and math.isfinite(b), name


def test_rotation_run_turns_the_object(dexmart, plan):
    tripod = plan.grasp
    ax = default_rotation_axis(tripod)
    angle = 0.3
    traj = object_motion_trajectory(dexmart, tripod, rotation=angle * ax, t_move=1.0,
                                    n_move=16, t_final=0.4, t_hold=0.3, targets=plan.targets,
                                    pre_shape=plan.pre_shape, a_grasp=plan.a_grasp)
    with _scene(dexmart, tripod.object) as scene:
        result = scene.run(traj.t, a=traj.a, phases=traj.phases, release_time=traj.release_time,
                           release_duration=traj.release_duration,
                           commanded_motion=traj.commanded_motion)
    s = result.summary()
    assert not s["drop_dropped"]
    assert s["rotation_commanded"] == pytest.approx(angle)
    assert s["rotation_achieved_along"] >= 0.5 * angle
    assert s["rotation_ratio"] >= 0.5


# ----------------------------------------------------------------------------- determinism
def _short_run(hand, plan, seed: int, noise: float = 5e-4):
    traj = grasp_trajectory(hand, plan.grasp, t_close=0.5, t_settle=0.4, t_hold=0.2,
                            n_close=11, pre_shape=plan.pre_shape, a_grasp=plan.a_grasp)
    with _scene(hand, plan.grasp.object, object_noise=noise, seed=seed) as scene:
        return scene.run(traj.t, a=traj.a, release_time=traj.release_time,
                         release_duration=traj.release_duration)


def test_same_seed_same_outcome(dexmart, plan):
    a = _short_run(dexmart, plan, seed=3)
    b = _short_run(dexmart, plan, seed=3)
    assert torch.equal(a.object_pose_world, b.object_pose_world)
    assert torch.equal(a.q, b.q)
    assert torch.equal(a.contact_table, b.contact_table)
    c = _short_run(dexmart, plan, seed=4)
    assert not torch.equal(a.object_pose_world[0], c.object_pose_world[0])


# ----------------------------------------------------------------------------- drop, images
def test_open_hand_drops_the_object(dexmart, plan):
    """No support and the hand left in its pre-shape: the object falls and the drop is
    detected."""
    q_open = dexmart.joints_from_actuators(plan.pre_shape)
    t = torch.tensor([0.0, 0.6], dtype=torch.float64)
    with Scene(dexmart, plan.grasp.object, object_mass=MASS) as scene:
        r = scene.run(t, torch.stack([q_open, q_open]))
    d = detect_drop(r, 0)
    assert d["dropped"] and d["time"] is not None and d["time"] < 0.6
    # free fall: z(t) = z0 - g t^2 / 2 (no contact on the way)
    i = r.step_at(0.3)
    fall = float(r.object_pose_world[0, 2, 3] - r.object_pose_world[i, 2, 3])
    t_i, t_0 = float(r.times[i]), float(r.times[0])
    assert fall == pytest.approx(0.5 * 9.81 * (t_i ** 2 - t_0 ** 2), rel=0.05)


def test_snapshots_and_gif(held):
    from PIL import Image

    _, result, traj = held
    assert list(result.snapshots) == ["00_close", "01_release", "02_hold", "end"]
    for path in result.snapshots.values():
        img = np.asarray(Image.open(path).convert("RGB"))
        assert img.shape == (360, 480, 3)
        r, g, b = (img[..., k].astype(int) for k in range(3))
        red = (r > 90) & (r > 1.8 * g) & (r > 1.8 * b)  # the object (red, shaded)
        skin = (img[..., 0] > 150) & (img[..., 1] > 110) & (img[..., 2] > 90) & \
            (img[..., 0] < 250)  # the hand
        assert red.sum() > 1000 and skin.sum() > 2000
    gif = Image.open(result.gif)
    assert gif.n_frames == int(float(result.times[-1]) * 4.0) + 1


def test_scene_render_current_state(held, tmp_path):
    from PIL import Image

    scene, _, _ = held
    img = scene.render(tmp_path / "now.png", camera={"width": 200, "height": 150})
    assert img.shape == (150, 200, 3) and img.dtype == np.uint8
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "now.png").convert("RGB")), img)
    assert (img < 250).any(axis=-1).sum() > 1000  # something in front of the white background


# ----------------------------------------------------------------------------- breakaway
def test_barrett_breakaway_distal_keeps_closing(tmp_path_factory):
    """A heavy block over finger 3's proximal link stops it; the TorqueSwitch breaks away
    and the distal joint keeps closing with the actuator. With a rigid coupling instead the
    distal joint stops with the proximal one."""
    hand = _load("barrett", tmp_path_factory)
    block = Cube((0.03, 0.03, 0.03), pose=torch.tensor(
        [[1, 0, 0, 0.0], [0, 1, 0, 0.09], [0, 0, 1, 0.045], [0, 0, 0, 1]], dtype=torch.float64))
    k = hand.actuator_names.index("finger3_proximal")
    prox, dist = hand.joint_names.index("finger3_proximal"), hand.joint_names.index("finger3_distal")
    a0 = torch.zeros(hand.n_actuators, dtype=torch.float64)
    a1 = a0.clone()
    a1[k] = 1.5
    t = torch.tensor([0.0, 1.0, 1.5], dtype=torch.float64)
    a = torch.stack([a0, a1, a1])
    out = {}
    for mode in (True, False):
        with Scene(hand, block, object_mass=50.0, gravity=(0.0, 0.0, 0.0), breakaway=mode,
                   max_force=2.0) as scene:
            out[mode] = scene.run(t, a=a, release_time=10.0)  # the support holds the block
    r = out[True]
    assert bool(r.broken_away[:, k].any()) and bool(r.broken_away[-1, k])
    q_end = r.q[-1]
    assert float(q_end[prox]) < 1.0  # blocked well short of 1.5
    coupled = float(hand.coupling[dist, k]) * 1.5 + float(hand.coupling_offset[dist])
    # the blocked proximal joint is held where it stopped, the distal one is still driven
    # to the actuator's coupled value and closes until it reaches it or touches the block
    assert float(r.q_target[-1, prox]) == pytest.approx(float(q_end[prox]), abs=0.01)
    assert float(r.q_target[-1, dist]) == pytest.approx(coupled, abs=1e-9)
    assert float(q_end[dist]) == pytest.approx(coupled, abs=0.03) or \
        "finger3_distal" in r.contacts_at(-1).links
    rigid = out[False]
    assert not bool(rigid.broken_away.any())
    ratio = float(hand.coupling[dist, k] / hand.coupling[prox, k])
    expect = ratio * float(rigid.q[-1, prox]) + float(hand.coupling_offset[dist])
    assert float(rigid.q[-1, dist]) == pytest.approx(expect, abs=0.02)
    assert float(q_end[dist]) > float(rigid.q[-1, dist]) + 0.1


# ----------------------------------------------------------------------------- bad input
def test_bad_trajectories_raise(dexmart, plan):
    tripod = plan.grasp
    traj = grasp_trajectory(dexmart, tripod, t_hold=0.1, pre_shape=plan.pre_shape,
                            a_grasp=plan.a_grasp)
    q = dexmart.joints_from_actuators(traj.a)
    with Scene(dexmart, tripod.object) as scene:
        with pytest.raises(ValueError, match="samples but `t` has"):
            scene.run(traj.t[:-1], q)
        with pytest.raises(ValueError, match=r"`q` expected shape \(\d+, 20\)"):
            scene.run(traj.t, q[:, :-1])
        with pytest.raises(ValueError, match=r"`a` expected shape \(\d+, 15\)"):
            scene.run(traj.t, a=q)
        with pytest.raises(ValueError, match="exactly one of"):
            scene.run(traj.t, q, a=traj.a)
        with pytest.raises(ValueError, match="strictly increasing"):
            scene.run(traj.t.flip(0), q)
        bad = q.clone()
        bad[3, 2] = float("nan")
        with pytest.raises(ValueError, match="NaN"):
            scene.run(traj.t, bad)
        with pytest.raises(ValueError, match="phase 'x'"):
            scene.run(traj.t, q, phases={"x": (1.0, 0.5)})
    with pytest.raises(ValueError, match="this Scene is closed"):
        scene.run(traj.t, q)


def test_object_spawned_in_collision_raises(dexmart, plan):
    """The squeezed grasp posture itself (2 mm into the object) as the first posture."""
    a = plan.a_grasp[None].expand(2, -1)
    with Scene(dexmart, plan.grasp.object) as scene:
        depth, link, _ = scene.penetration(dexmart.joints_from_actuators(plan.a_grasp))
        assert depth == pytest.approx(0.002, abs=1e-3) and link is not None
        with pytest.raises(ValueError, match="object spawned in collision with the hand"):
            scene.run(torch.tensor([0.0, 0.5], dtype=torch.float64), a=a)


def test_bad_scene_arguments(dexmart, tripod):
    with pytest.raises(TypeError, match="Primitive"):
        Scene(dexmart, "sphere")
    with pytest.raises(ValueError, match="object_mass"):
        Scene(dexmart, tripod.object, object_mass=0.0)
    with pytest.raises(ValueError, match=r"`max_force` expected shape \(20,?\)"):
        Scene(dexmart, tripod.object, max_force=[1.0, 2.0])
    with pytest.raises(ValueError, match="`gravity` expected shape"):
        Scene(dexmart, tripod.object, gravity=(0.0, -9.81))
    with pytest.raises(ValueError, match="coupling"):
        Scene(dexmart, tripod.object, coupling="mimic")


# ----------------------------------------------------------------------------- helpers
def test_interpolate_trajectory_linear_and_held():
    t = torch.tensor([0.0, 1.0, 3.0], dtype=torch.float64)
    x = torch.tensor([[0.0, 1.0], [2.0, 1.0], [2.0, 5.0]], dtype=torch.float64)
    out = interpolate_trajectory(t, x, torch.tensor([0.0, 0.5, 2.0, 3.0, 4.0], dtype=torch.float64))
    expect = torch.tensor([[0.0, 1.0], [1.0, 1.0], [2.0, 3.0], [2.0, 5.0], [2.0, 5.0]],
                          dtype=torch.float64)
    torch.testing.assert_close(out, expect)


def test_rotation_vector_roundtrip(generator):
    v = torch.randn(500, 3, generator=generator, dtype=torch.float64)
    v = v / v.norm(dim=-1, keepdim=True) * torch.rand(500, 1, generator=generator,
                                                      dtype=torch.float64) * (math.pi - 1e-6)
    torch.testing.assert_close(rotation_vector(axis_angle_to_matrix(v)), v, atol=1e-9, rtol=0)
    torch.testing.assert_close(rotation_vector(torch.eye(3, dtype=torch.float64)),
                               torch.zeros(3, dtype=torch.float64))


def test_motion_tracking_projection():
    ach = {"rotation": torch.tensor([0.3, 0.4, 0.0], dtype=torch.float64),
           "translation": torch.zeros(3, dtype=torch.float64)}
    out = motion_tracking(ach, {"rotation": torch.tensor([0.0, 0.8, 0.0], dtype=torch.float64)})
    assert out["rotation"]["achieved_along"] == pytest.approx(0.4)
    assert out["rotation"]["ratio"] == pytest.approx(0.5)
    assert out["rotation"]["direction_error"] == pytest.approx(math.atan2(0.3, 0.4))
    assert "translation" not in out


def test_grasp_type_from_links(dexmart):
    assert grasp_type(["thumb_distal", "index_distal"], dexmart)["name"] == "bipodal"
    assert grasp_type(["thumb_distal", "index_distal"], dexmart)["kind"] == "precision"
    g = grasp_type(["thumb_distal", "index_middle", "middle_distal", "ring_distal"], dexmart)
    assert (g["name"], g["kind"]) == ("quadpodal", "intermediate")
    g = grasp_type(["palm", "index_distal", "thumb_distal"], dexmart)
    assert g["kind"] == "power" and g["palm"] and g["n_fingers"] == 2
    assert grasp_type([], dexmart)["kind"] == "none"


# ----------------------------------------------------------------------------- tasks helpers
def test_run_grasp_scene_with_a_plan(dexmart, plan):
    from experiments.scenes.tasks import run_grasp_scene

    r = run_grasp_scene(dexmart, "sphere", "hold", plan=plan, object_mass=MASS, friction=MU,
                        max_force=FORCE, trajectory_kw={"t_hold": 0.5})
    s = r.summary()
    assert s["grasp_type"] == "tripodal" and not s["drop_dropped"]
    assert s["displacement_max"] < 5e-3
    assert r.info["plan"] is plan
    cmp = r.info["comparison"]
    assert cmp["matched_fingers"] == ["thumb", "index", "middle"]
    # the slip of each finger over the hold is a distance on the object, well under its size
    assert set(s["slip"]) == {"thumb", "index", "middle"}
    assert all(0.0 <= v < 0.025 for v in s["slip"].values())
    with pytest.raises(ValueError, match="unknown task"):
        run_grasp_scene(dexmart, "sphere", "juggle", plan=plan)


def test_trajectory_builders(dexmart, plan):
    g = plan.grasp
    tr = grasp_trajectory(dexmart, g, pre_shape=plan.pre_shape, a_grasp=plan.a_grasp,
                          t_close=0.8, t_hold=1.0)
    torch.testing.assert_close(tr.a[0], plan.pre_shape)
    torch.testing.assert_close(tr.a[-1], plan.a_grasp)
    assert tr.phases["hold"][1] == pytest.approx(tr.duration)
    assert bool((tr.t.diff() > 0).all())
    with pytest.raises(ValueError, match="pre_shape"):
        grasp_trajectory(dexmart, g, pre_shape=1.0)
    with pytest.raises(ValueError, match="t_settle"):
        grasp_trajectory(dexmart, g, t_settle=0.1, t_release=0.1, release_duration=0.3)
    with pytest.raises(ValueError, match="rotation"):
        object_motion_trajectory(dexmart, g)
    with pytest.raises(ValueError, match="profile"):
        object_motion_trajectory(dexmart, g, rotation=(0.0, 0.0, 0.1), profile="sine")
    ax = default_rotation_axis(g)
    assert float(ax.norm()) == pytest.approx(1.0)
    opp = g.points[1:].mean(0) - g.points[0]
    assert abs(float(ax @ opp)) < 1e-9 and abs(float(ax[2])) < 1e-12


def test_make_object_and_planner_errors(dexmart):
    from experiments.scenes.tasks import make_object

    assert float(make_object("sphere").radius) == pytest.approx(0.025)
    with pytest.raises(ValueError, match="unknown object"):
        make_object("torus")
    with pytest.raises(ValueError, match="no executable tripodal grasp"):
        plan_executable_grasp(dexmart, Sphere(0.025), "tripodal",
                              lambda o: _scene(dexmart, o), seeds=[])


def test_translation_run_moves_the_object(dexmart, plan):
    from experiments.scenes.tasks import run_grasp_scene

    d = (0.01, 0.0, 0.0)
    r = run_grasp_scene(dexmart, "sphere", "translate", plan=plan, translation=d,
                        object_mass=MASS, friction=MU, max_force=FORCE,
                        trajectory_kw=dict(t_move=1.0, n_move=11, t_final=0.4, t_hold=0.3))
    s = r.summary()
    assert not s["drop_dropped"]
    assert s["translation_commanded"] == pytest.approx(0.01)
    assert s["translation_ratio"] >= 0.5


def test_joint_and_actuator_trajectories_execute_alike(dexmart, plan):
    """A (T, Q) joint trajectory is executed through its actuators: the same run as the
    (T, A) actuator trajectory it came from."""
    traj = grasp_trajectory(dexmart, plan.grasp, t_close=0.4, t_settle=0.4, t_hold=0.1,
                            n_close=9, pre_shape=plan.pre_shape, a_grasp=plan.a_grasp)
    q = dexmart.joints_from_actuators(traj.a)
    out = []
    for kw in ({"a": traj.a}, {"q": q}):
        with _scene(dexmart, plan.grasp.object) as scene:
            out.append(scene.run(traj.t, release_time=traj.release_time,
                                 release_duration=traj.release_duration, **kw))
    torch.testing.assert_close(out[0].a_command, out[1].a_command, atol=1e-12, rtol=0)
    # identical while the support holds the sphere; once it fades, the sphere settles by
    # sliding on its contacts, which amplifies the 1e-16 round-off of the least-squares
    # conversion exponentially (measured: 1e-9 m at the fade's end, 2.8 mm 0.1 s later),
    # so from there both runs must only hold it and end close
    i = out[0].step_at(traj.release_time)
    torch.testing.assert_close(out[0].object_pose_world[:i], out[1].object_pose_world[:i],
                               atol=1e-9, rtol=0)
    for r in out:
        assert not r.summary()["drop_dropped"]
    end = (out[0].object_pose_world[-1, :3, 3] - out[1].object_pose_world[-1, :3, 3]).norm()
    assert float(end) < 0.005
    # coupled joints follow their master: DIP = 2/3 PIP of the measured angles, one step late
    r = out[0]
    pip, dip = dexmart.joint_names.index("index_pip"), dexmart.joint_names.index("index_dip")
    torch.testing.assert_close(r.q_target[1:, dip], (2.0 / 3.0) * r.q[:-1, pip], atol=1e-12,
                               rtol=0)
