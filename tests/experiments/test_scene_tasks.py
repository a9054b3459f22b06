"""The paper's tasks as scenes (issue 6, item 2): the carried wrist (movable base); the
pouring task is tested in test_scene_task_pour.py."""

from __future__ import annotations

import math

import pytest
import torch

from experiments.motion import axis_angle_to_matrix
from experiments.scenes.analysis import rotation_vector
from experiments.scenes.runner import Scene, interpolate_poses
from hand_models.objects import Sphere


def test_interpolate_poses_geodesic():
    t = torch.tensor([0.0, 1.0], dtype=torch.float64)
    P = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    P[1, :3, :3] = axis_angle_to_matrix(torch.tensor([0.0, 0.0, 1.2], dtype=torch.float64))
    P[1, :3, 3] = torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64)
    out = interpolate_poses(t, P, torch.tensor([0.0, 0.25, 1.0, 2.0], dtype=torch.float64))
    torch.testing.assert_close(rotation_vector(out[1, :3, :3]),
                               torch.tensor([0.0, 0.0, 0.3], dtype=torch.float64))
    torch.testing.assert_close(out[1, :3, 3], torch.tensor([0.025, -0.05, 0.075],
                                                           dtype=torch.float64))
    torch.testing.assert_close(out[2], P[1])
    torch.testing.assert_close(out[3], P[1])


def test_movable_base_follows_commanded_poses(dexmart):
    """With the base carried by the constraint, the recorded root pose tracks the command
    (no object in the way: it sits far from the hand)."""
    obj = Sphere(0.02, center=(0.0, 0.0, -0.5))
    q = dexmart.joints_from_actuators(dexmart.clamp_actuators(
        torch.zeros(dexmart.n_actuators, dtype=torch.float64)))
    t = torch.tensor([0.0, 1.0, 1.5], dtype=torch.float64)
    with Scene(dexmart, obj, movable_base=True, gravity=(0.0, 0.0, 0.0)) as scene:
        B0 = scene.base_pose
        B1 = B0.clone()
        B1[:3, :3] = axis_angle_to_matrix(torch.tensor([0.5, 0.0, 0.0], dtype=torch.float64)) @ B0[:3, :3]
        B1[:3, 3] += torch.tensor([0.0, 0.02, 0.0], dtype=torch.float64)
        r = scene.run(t, q.expand(3, -1), base_poses=torch.stack([B0, B1, B1]))
        with pytest.raises(ValueError, match=r"`base_poses` expected shape"):
            scene.run(t, q.expand(3, -1), base_poses=torch.stack([B0, B1]))
    err_p = (r.base_poses[-1, :3, 3] - B1[:3, 3]).norm()
    err_r = rotation_vector(r.base_poses[-1, :3, :3] @ B1[:3, :3].mT).norm()
    assert float(err_p) < 1e-3 and float(err_r) < math.radians(1.0)
    i = r.step_at(0.5)  # half way: the geodesic interpolation
    mid = rotation_vector(r.base_poses[i, :3, :3] @ B0[:3, :3].mT)
    assert float(mid[0]) == pytest.approx(0.25, abs=0.03)
    with Scene(dexmart, obj) as scene:
        with pytest.raises(ValueError, match="movable_base=True"):
            scene.run(t, q.expand(3, -1), base_poses=torch.stack([B0, B1, B1]))

