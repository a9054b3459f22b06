"""The carrom task scene (issue 6, item 2): a 15 g striker grasped, released at a target on a
board and pushed by the thumb; release error, speed and pushing force."""

from __future__ import annotations

import math

import pytest
import torch

from experiments.scenes.task_carrom import PAPER_PUSH_FORCE, carrom_task, push_forces

# the task's defaults: striker mass and thickness, board x striker friction, gravity
MASS, HEIGHT, MU, G = 0.015, 0.012, 0.15, 9.81
TARGET = (0.03, 0.02)


@pytest.fixture(scope="module")
def outcome(dexmart, tmp_path_factory):
    old = torch.get_default_dtype()  # module fixtures run before the per-test dtype fixture
    torch.set_default_dtype(torch.float64)
    try:
        return carrom_task(dexmart, seed=0, snapshots=tmp_path_factory.mktemp("carrom"))
    finally:
        torch.set_default_dtype(old)


def _impulse(result):
    """The thumb's impulse along the push line from its first touch to the separation, the
    striker's momentum at separation and the board's friction impulse over that window,
    ``mu int N dt`` with ``N = m g - F_z`` (the thumb's vertical force taken off the
    weight)."""
    f0, sep = result.info["first_push_step"], result.info["separation_step"]
    F = push_forces(result, f0, sep)
    dt = result.time_step
    J = float(F[:, :2].sum(0) @ result.info["push_direction"][:2]) * dt
    xy = result.object_pose_world[:, :2, 3]
    mv = MASS * float((xy[sep] - xy[sep - 1]).norm()) / dt
    normal = MASS * G * (sep - f0) * dt - float(F[:, 2].sum()) * dt
    return J, mv, result.info["board_mu"] * normal


def test_phases_snapshots_and_verdict(outcome):
    r, c, th = outcome.result, outcome.criteria, outcome.thresholds
    assert set(r.phases) >= {"close", "release", "hold", "carry", "place", "prepare", "push",
                             "coast"}
    assert {"00_close", "end"} <= set(r.snapshots)
    assert all(path.stat().st_size > 0 for path in r.snapshots.values())
    assert th == {"release_error": ("<=", 0.005), "released": ("==", True),
                  "striker_speed": (">=", 0.1)}
    ok = c["release_error"] <= 0.005 and c["released"] and c["striker_speed"] >= 0.1
    assert outcome.success == ok
    assert r.info["paper_push_force"] == PAPER_PUSH_FORCE == 1.25
    assert all(math.isfinite(float(v)) for v in c.values())


def test_release_error_against_the_spawn_and_the_target(outcome):
    """The target is the spawn position shifted by ``target``; the release error is the
    settled striker's horizontal distance from it, with no hand contact left."""
    r, c = outcome.result, outcome.criteria
    spawn = r.object_pose_world[0, :2, 3]
    target = spawn + torch.tensor(TARGET, dtype=torch.float64)
    torch.testing.assert_close(r.info["target_world"], target, atol=2e-4, rtol=0)
    i = r.info["settle_step"]
    assert c["release_error"] == pytest.approx(float((r.object_pose_world[i, :2, 3]
                                                      - r.info["target_world"]).norm()))
    assert c["released"] and int(r.contact_counts()[i]) == 0
    # it lies flat on the board, at rest
    assert float(r.object_pose_world[i, 2, 3]) == pytest.approx(
        r.info["board_top"] + HEIGHT / 2, abs=1e-3)
    assert abs(float(r.object_pose_world[i, 2, 2])) > math.cos(math.radians(3.0))
    assert float((r.object_pose_world[i, :3, 3] - r.object_pose_world[i - 1, :3, 3]).norm()) \
        / r.time_step < 1e-3
    # the full run repeats the aiming run up to the settle (determinism), so the push aims
    # at the place the striker really lies
    assert r.info["aim_error"] < 1e-9
    # measured outcome of the default scene (module docstring): 0.1 mm off (the landing
    # scatters by about a millimetre with any change of the scene)
    assert c["release_error"] < 0.002 and outcome.success


def test_carry_is_corrected_by_where_the_striker_sits_in_the_hand(outcome):
    """A first carry by ``target`` leaves the striker 3.1 mm off (it settles in the grip);
    the recorded run carries by ``target - offset`` and holds it over the target."""
    r = outcome.result
    off = r.info["held_offset"]
    assert 1e-3 < float(off.norm()) < 6e-3
    torch.testing.assert_close(r.info["carry"], torch.tensor(TARGET, dtype=torch.float64) - off)
    i = r.step_at(r.phases["carry"][1])
    assert float((r.object_pose_world[i, :2, 3] - r.info["target_world"]).norm()) < 5e-4
    assert int(r.contact_counts()[i]) > 0  # still held there


def test_the_striker_falls_free_after_the_fingers_let_go(outcome):
    """The release posture leaves ``release_clearance`` around the striker's fall path, the
    fingers let go along their contact normals: from the first step without contact until
    the end of the settle nothing touches it, and until it lands it falls at ``g``."""
    r = outcome.result
    assert r.info["release_gaps"] == pytest.approx({"thumb": 0.01, "index": 0.01,
                                                    "middle": 0.01})
    assert r.info["let_go"] == {"thumb": "normal", "index": "normal", "middle": "normal"}
    counts = r.contact_counts()
    i0, i_set = r.step_at(r.phases["place"][0]), r.info["settle_step"]
    free = i0 + int(torch.nonzero(counts[i0:i_set] == 0).flatten()[0])
    assert int(counts[free:i_set + 1].sum()) == 0
    z = r.object_pose_world[:, 2, 3]
    landed = free + int(torch.nonzero(z[free:] < r.info["board_top"] + HEIGHT / 2 + 1e-3
                                      ).flatten()[0])
    assert landed - free > 8  # a fall of ~16 mm takes ~57 ms, 13 steps
    acc = (z[free + 2:landed - 1] - 2 * z[free + 1:landed - 2] + z[free:landed - 3]) \
        / r.time_step ** 2
    assert float(acc.mean()) == pytest.approx(-G, rel=0.02)
    # the drop: the fingers curl below the striker's rim, the board lies under them
    assert float(z[free]) - HEIGHT / 2 - r.info["board_top"] == pytest.approx(
        r.info["release_height"], abs=2e-3)


def test_push_forces_equal_the_runner_contacts(outcome):
    r = outcome.result
    f0, sep = r.info["first_push_step"], r.info["separation_step"]
    F = push_forces(r, f0, sep)
    assert F.shape == (sep - f0, 3)
    torch.testing.assert_close(F, r.info["push_force"])
    for k in (f0, (f0 + sep) // 2, sep - 1):
        sc = r.contacts_at(k)
        want = sc.forces.sum(0) if len(sc) else torch.zeros(3, dtype=torch.float64)
        torch.testing.assert_close(F[k - f0], want)
    horiz = F[:, :2].norm(dim=-1)
    on = r.contact_counts()[f0:sep] > 0
    assert outcome.criteria["peak_push_force"] == pytest.approx(float(horiz.max()))
    assert outcome.criteria["mean_push_force"] == pytest.approx(float(horiz[on].mean()))
    assert outcome.criteria["push_contact_time"] == pytest.approx(float(on.sum()) * r.time_step)
    with pytest.raises(ValueError, match="outside the recorded run"):
        push_forces(r, 5, r.n_steps + 1)


def test_push_impulse_balances_momentum_and_board_friction(outcome):
    """Impulse-momentum over the contact: the thumb's impulse along the push line equals the
    striker's momentum at separation plus the board's kinetic friction impulse (it slides
    from the first touch) within 3 % (measured ratio 0.996); at this slow push the friction
    impulse is ~40 % of the total, so leaving it out fails the balance."""
    J, mv, friction = _impulse(outcome.result)
    assert J == pytest.approx(mv + friction, rel=0.03)
    assert mv < 0.7 * J and J != pytest.approx(mv, rel=0.2)
    # the mean force is that impulse over the contact time: ~0.045 N, 28x below the paper's
    c = outcome.criteria
    assert c["mean_push_force"] == pytest.approx(J / c["push_contact_time"], rel=0.1)
    assert c["mean_push_force"] < PAPER_PUSH_FORCE / 20
    # the separation speed is the striker's measured speed (backward difference) there
    r = outcome.result
    sep = r.info["separation_step"]
    xy = r.object_pose_world[:, :2, 3]
    assert c["striker_speed"] == pytest.approx(float((xy[sep] - xy[sep - 1]).norm())
                                               / r.time_step)


def test_speed_predicts_the_slide_on_the_board(outcome):
    """After the push the striker decelerates by board friction alone: it slides
    ``v^2 / (2 mu g)`` (within 10 %)."""
    c = outcome.criteria
    assert 0.25 < c["striker_speed"] < 0.4  # measured 0.31 m/s for a 0.40 m/s command
    pred = c["striker_speed"] ** 2 / (2 * MU * G)
    assert c["slide_distance"] == pytest.approx(pred, rel=0.1)
    r = outcome.result
    sep = r.info["separation_step"]
    assert int(r.contact_counts()[sep:].sum()) == 0  # the hand never touches it again


def test_board_is_clear_of_the_hand_at_rest(outcome):
    """The board's top lies below the striker's grasped bottom by the measured drop."""
    r = outcome.result
    bottom = float(r.object_pose_world[0, 2, 3]) - HEIGHT / 2
    assert r.info["release_height"] == pytest.approx(bottom - r.info["board_top"], abs=1e-9)
    assert 0.005 < r.info["release_height"] < 0.025


def test_same_seed_same_outcome(dexmart, outcome):
    again = carrom_task(dexmart, seed=0)  # planned again from the seed
    assert again.criteria == outcome.criteria
    torch.testing.assert_close(again.result.object_pose_world, outcome.result.object_pose_world,
                               rtol=0, atol=0)


@pytest.mark.parametrize("kw, plan_seed", [
    ({"seed": 1}, 1),  # another tripod (measured release error 1.8 mm)
    ({"seed": 15, "striker_height": 0.016}, 15),  # the rim grasp of a 16 mm striker (0.7 mm)
])
def test_other_sweep_points_succeed(dexmart, kw, plan_seed):
    out = carrom_task(dexmart, **kw)
    r, c = out.result, out.criteria
    assert r.info["plan"].seed == plan_seed
    assert out.success
    assert c["release_error"] < 0.003 and c["striker_speed"] > 0.25
    J, mv, friction = _impulse(r)
    assert J == pytest.approx(mv + friction, rel=0.03)


def test_push_speed_sets_the_stroke_and_the_force(dexmart, outcome):
    """``push_speed`` is the stroke's peak speed: a 1.2 m/s push (the same grasp) throws the
    striker at ~1.0 m/s with a peak force above the paper's 1.25 N; impulse-momentum holds."""
    r0 = outcome.result
    fast = carrom_task(dexmart, plan=r0.info["plan"], push_speed=1.2)
    r, c = fast.result, fast.criteria
    assert r.info["push_speed"] == pytest.approx(1.2)
    assert r.info["t_push"] == pytest.approx(1.875 * r.info["push_stroke"] / 1.2)
    assert r0.info["push_speed"] == pytest.approx(1.875 * r0.info["push_stroke"] / 0.35)
    # the same release (the push comes after it)
    assert c["release_error"] == pytest.approx(outcome.criteria["release_error"], abs=1e-12)
    assert 0.8 < c["striker_speed"] < 1.2
    assert c["peak_push_force"] > PAPER_PUSH_FORCE > outcome.criteria["peak_push_force"]
    assert c["mean_push_force"] > 4 * outcome.criteria["mean_push_force"]
    assert c["push_contact_time"] < 0.5 * outcome.criteria["push_contact_time"]
    J, mv, friction = _impulse(r)
    assert J == pytest.approx(mv + friction, rel=0.03)
    assert mv > 0.85 * J  # a fast push: the momentum dominates the friction impulse


@pytest.mark.parametrize("kw, match", [
    ({"target": (0.01, 0.02, 0.0)}, r"`target` expected a finite shape \(2,\)"),
    ({"target": (float("nan"), 0.0)}, r"`target` expected a finite shape"),
    ({"striker_mass": 0.0}, "`striker_mass` must be finite and > 0"),
    ({"push_distance": -0.01}, "`push_distance` must be finite and > 0"),
    ({"t_push": float("inf")}, "`t_push` must be finite and > 0"),
    ({"push_speed": 0.0}, "`push_speed` must be finite and > 0"),
    ({"t_push": 0.3, "push_speed": 0.5}, "give `t_push` or `push_speed`, not both"),
    ({"board_friction": -0.1}, "`board_friction` must be >= 0"),
    ({"spinning_friction": -0.001}, "`spinning_friction` must be >= 0"),
    ({"release_clearance": 0.0}, "`release_clearance` must be finite and > 0"),
    ({"t_snap": 0.3}, r"`t_snap` \(0.3\) must be shorter than `t_open`"),
])
def test_bad_input_raises(dexmart, kw, match):
    with pytest.raises(ValueError, match=match):
        carrom_task(dexmart, **kw)
