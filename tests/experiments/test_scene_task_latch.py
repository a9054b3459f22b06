"""The latch task (issue 6, item 2, translation primitive): a slider on a prismatic joint
opened over its full travel by a Dexmart tripod; the fingertip force rate."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest
import torch

from experiments.scenes.runner import Scene
from experiments.scenes.task_latch import (PAPER_FORCE_RATE, add_latch, fingertip_force,
                                           force_rate, latch_task, latch_travel)
from experiments.scenes.tasks import judge_criteria
from hand_models.objects import Cube

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def outcome(dexmart):
    return latch_task(dexmart, seed=0)


def test_latch_opens_over_its_full_travel(outcome):
    c = outcome.criteria
    travel = c["full_travel"]
    assert travel == pytest.approx(0.012)
    # the joint (PyBullet's own joint state) ends at its upper limit: fully open
    assert c["joint_travel"] == pytest.approx(travel, abs=1e-4)
    assert c["travel_fraction"] == pytest.approx(c["joint_travel"] / travel)
    assert c["travel_fraction"] >= 0.95
    # the slider's recorded pose agrees with the joint up to the weld's compliance
    assert abs(c["final_travel"] - c["joint_travel"]) < 5e-4
    assert c["peak_travel"] >= c["final_travel"]
    assert c["held"] and c["contact_fraction"] >= 0.9
    assert outcome.success == judge_criteria(c, outcome.thresholds)
    assert outcome.success
    assert set(outcome.result.phases) >= {"close", "release", "hold", "move", "final"}
    # before the stroke the grasp alone has crept the latch open by ~1.2 mm, not more
    pos = outcome.result.info["latch_position"]
    t0 = outcome.result.phases["move"][0]
    assert c["stroke_start"] == float(pos[outcome.result.step_at(t0)])
    assert -2e-4 < c["stroke_start"] < 2e-3


def test_force_rate_is_measured_from_the_recorded_contacts(outcome):
    r = outcome.result
    c = outcome.criteria
    # fingertip force (unsmoothed) = sum over the step's contacts of |contact force|
    raw = fingertip_force(r, smooth=0.0)
    steps = torch.nonzero(r.contact_counts() > 0).flatten()
    for i in steps[:: max(1, steps.numel() // 7)].tolist():
        expect = float(r.contacts_at(i).forces.norm(dim=-1).sum())
        assert float(raw[i]) == pytest.approx(expect, rel=1e-12, abs=1e-12)
    # the rate is the least-squares slope of the smoothed force over the move (numpy oracle)
    F = r.info["fingertip_force"].numpy()
    t = r.times.numpy()
    t0, t1 = r.phases["move"]
    sel = (t >= t0) & (t <= t1)
    slope = np.polyfit(t[sel], F[sel], 1)[0]
    assert c["force_rate"] == pytest.approx(slope, rel=1e-9)
    assert c["force_rate_abs"] == pytest.approx(np.abs(np.diff(F[sel]) / np.diff(t[sel])).mean(),
                                                rel=1e-9)
    assert c["force_rate_abs"] >= abs(c["force_rate"]) - 1e-9
    assert math.isfinite(c["force_rate"]) and c["force_peak"] > 0
    assert c["paper_force_rate"] == PAPER_FORCE_RATE


def test_same_seed_same_outcome(dexmart, outcome):
    again = latch_task(dexmart, seed=0)
    assert again.criteria == outcome.criteria
    assert again.success == outcome.success
    torch.testing.assert_close(again.result.info["latch_position"],
                               outcome.result.info["latch_position"], rtol=0.0, atol=0.0)


def test_add_latch_joint_limits_and_resistance(dexmart):
    """Pushed by an external force (the hand far away), the slider follows the joint and stops
    at the full travel; a push below the joint's friction does not open it."""
    obj = Cube(0.03, pose=(torch.tensor([0.0, 0.0, -0.5]), torch.tensor([1.0, 0.0, 0.0, 0.0])))
    with Scene(dexmart, obj, object_mass=0.05) as scene:
        latch = add_latch(scene, (1.0, 0.0, 0.0), 0.01, resistance=0.3)
        torch.testing.assert_close(latch.axis_world, torch.tensor([1.0, 0.0, 0.0],
                                                                  dtype=torch.float64))
        cid = scene.client
        for _ in range(120):  # 0.2 N < 0.3 N of friction
            p.applyExternalForce(scene.object_id, -1, [0.2, 0.0, 0.0], [0, 0, 0],
                                 p.WORLD_FRAME, physicsClientId=cid)
            p.stepSimulation(physicsClientId=cid)
        assert abs(latch.position()) < 2e-4
        for _ in range(480):  # 2 N: opens to the stop
            p.applyExternalForce(scene.object_id, -1, [2.0, 0.0, 0.0], [0, 0, 0],
                                 p.WORLD_FRAME, physicsClientId=cid)
            p.stepSimulation(physicsClientId=cid)
        assert latch.position() == pytest.approx(0.01, abs=1e-4)
        pos, _ = p.getBasePositionAndOrientation(scene.object_id, physicsClientId=cid)
        along = (torch.tensor(pos, dtype=torch.float64) - latch.origin_world) @ latch.axis_world
        assert float(along) == pytest.approx(latch.position(), abs=5e-4)
        latch.reset()
        assert latch.position() == 0.0
        with pytest.raises(ValueError, match="travel"):
            add_latch(scene, (1.0, 0.0, 0.0), 0.0)
        with pytest.raises(ValueError, match="resistance"):
            add_latch(scene, (1.0, 0.0, 0.0), 0.01, resistance=-1.0)
        with pytest.raises(ValueError, match="axis"):
            add_latch(scene, (0.0, 0.0, 0.0), 0.01)
        with pytest.raises(ValueError, match="axis"):
            add_latch(scene, (1.0, 0.0), 0.01)


def test_latch_travel_projects_on_the_axis(outcome):
    r = outcome.result
    latch = r.info["latch"]
    d = r.object_pose_world[:, :3, 3] - latch.origin_world
    torch.testing.assert_close(latch_travel(r, latch), d @ latch.axis_world)
    # the default hand turn makes the stroke horizontal (world frame)
    assert abs(float(latch.axis_world[2])) < 1e-9


def test_force_rate_closed_form():
    t = torch.linspace(0.0, 2.0, 201, dtype=torch.float64)
    slope, mean_abs = force_rate(t, 1.0 + 2.0 * t, (0.5, 1.5))
    assert slope == pytest.approx(2.0, rel=1e-12)
    assert mean_abs == pytest.approx(2.0, rel=1e-9)
    # a triangle up and down: zero slope on a symmetric window, |rate| still 3
    F = 3.0 * (1.0 - (t - 1.0).abs())
    slope, mean_abs = force_rate(t, F, (0.0, 2.0))
    assert slope == pytest.approx(0.0, abs=1e-12)
    assert mean_abs == pytest.approx(3.0, rel=1e-9)
    with pytest.raises(ValueError, match="fewer than two"):
        force_rate(t, F, (5.0, 6.0))
    with pytest.raises(ValueError, match="matching"):
        force_rate(t, F[:-1], (0.0, 2.0))


def test_bad_inputs_raise(dexmart, outcome):
    with pytest.raises(ValueError, match="travel"):
        latch_task(dexmart, travel=-0.01)
    with pytest.raises(ValueError, match="overshoot"):
        latch_task(dexmart, overshoot=0.5)
    with pytest.raises(ValueError, match="axis"):
        latch_task(dexmart, axis=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="min_fraction"):
        latch_task(dexmart, min_fraction=1.5)
    with pytest.raises(ValueError, match="smooth"):
        fingertip_force(outcome.result, smooth=-1.0)
