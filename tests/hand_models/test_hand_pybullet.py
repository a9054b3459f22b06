"""PyBullet: every hand loads with light links, its link frames equal our FK, coupled joints
follow their actuators under position control, and headless rendering gives an image."""

from __future__ import annotations

import math

import matplotlib.image as mpimg
import numpy as np
import pybullet as p
import pytest
import torch

from hand_models.hand import available_hands, load_hand
from hand_models.pybullet_io import (PyBulletHand, direct_client, pose_to_matrix, render_png,
                                     write_png)

HANDS = available_hands()


@pytest.fixture(scope="module")
def client():
    with direct_client() as cid:
        p.setGravity(0, 0, 0, physicsClientId=cid)
        yield cid


def _random_a(hand, generator):
    u = torch.rand(hand.n_actuators, generator=generator, dtype=torch.float64)
    return hand.actuator_lower + u * (hand.actuator_upper - hand.actuator_lower)


@pytest.mark.parametrize("split", [False, True])
@pytest.mark.parametrize("name", HANDS)
def test_link_poses_match_our_fk(client, name, split, generator):
    hand = load_hand(name)
    base_pos = (0.1, -0.2, 0.3)
    base_orn = (0.1, 0.2, 0.3, 0.9)
    pb = PyBulletHand(hand, client, base_pos, base_orn, split=split)
    try:
        base = pb.base_pose()
        norm = math.sqrt(sum(c * c for c in base_orn))
        torch.testing.assert_close(base, pose_to_matrix(base_pos, [c / norm for c in base_orn]),
                                   atol=1e-6, rtol=0)
        for _ in range(3):
            # independent joints (PyBullet ignores mimic) inside the limits
            lo, hi = hand.lower.clamp(min=-math.pi), hand.upper.clamp(max=math.pi)
            q = lo + torch.rand(hand.n_joints, generator=generator, dtype=torch.float64) * (hi - lo)
            pb.set_joint_positions(q)
            torch.testing.assert_close(pb.joint_positions(), q, atol=1e-12, rtol=0)
            ours = hand.forward_kinematics(q)
            in_hand = pb.link_poses("hand")
            in_world = pb.link_poses("world")
            assert set(in_hand) == set(hand.link_names)
            for link in hand.link_names:
                torch.testing.assert_close(in_hand[link], ours[link], atol=1e-5, rtol=0, msg=link)
                torch.testing.assert_close(in_world[link], base @ ours[link], atol=1e-5, rtol=0, msg=link)
    finally:
        pb.remove()


@pytest.mark.parametrize("name", HANDS)
def test_every_link_is_light(client, name):
    hand = load_hand(name)
    pb = PyBulletHand(hand, client, use_fixed_base=False)   # a fixed base reports mass 0
    try:
        masses = pb.link_masses()
        assert set(masses) == set(hand.link_names)
        for link, m in masses.items():
            assert 0.0 < m < 1.0, (link, m)
        assert max(masses.values()) < 0.9               # no silent 1 kg default anywhere
    finally:
        pb.remove()


@pytest.mark.parametrize("split", [False, True])
@pytest.mark.parametrize("name", HANDS)
def test_position_control_makes_coupled_joints_follow(client, name, split, generator):
    hand = load_hand(name)
    pb = PyBulletHand(hand, client, split=split)
    try:
        a = _random_a(hand, generator)
        target = pb.set_actuators(a)
        torch.testing.assert_close(target, hand.joints_from_actuators(a))
        pb.step(600)
        q = pb.joint_positions()
        torch.testing.assert_close(q, target, atol=2e-3, rtol=0)
        # every coupled joint follows its actuator: q - coupling a - offset ~ 0
        resid = q - hand.coupling @ pb.actuator_positions() - hand.coupling_offset
        assert float(resid.abs().max()) < 2e-3
        assert bool(hand.within_limits(q, tol=2e-3))
        # reset=True teleports exactly
        a2 = _random_a(hand, generator)
        pb.set_actuators(a2, reset=True)
        torch.testing.assert_close(pb.actuator_positions(), a2, atol=1e-9, rtol=0)
    finally:
        pb.remove()


@pytest.mark.parametrize("name", HANDS)
def test_render_gives_a_nonempty_png(client, name, tmp_path):
    hand = load_hand(name)
    pb = PyBulletHand(hand, client)
    try:
        a = hand.actuator_lower + 0.3 * (hand.actuator_upper - hand.actuator_lower)
        pb.set_actuators(a, reset=True)
        path = tmp_path / f"{name}.png"
        target = (0, 0, 0.04) if name == "barrett" else (0, 0.09, -0.02)
        rgb, seg = render_png(client, path, target=target, distance=0.4, width=160, height=120)
        assert rgb.shape == (120, 160, 3) and rgb.dtype == np.uint8
        hand_pixels = seg == pb.body_id
        assert hand_pixels.sum() > 300
        # the hand's pixels differ from the (uniform) background
        background = rgb[~hand_pixels].reshape(-1, 3)
        assert float(np.abs(rgb[hand_pixels].astype(float).mean(0) - background.mean(0)).max()) > 10
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        back = (mpimg.imread(path) * 255).round().astype(np.uint8)   # an independent PNG reader
        np.testing.assert_array_equal(back[..., :3], rgb)
    finally:
        pb.remove()


def test_write_png_rgba_and_bad_shape(tmp_path):
    img = np.zeros((4, 5, 4), dtype=np.uint8)
    img[..., 0] = np.arange(5) * 50
    img[..., 3] = 255
    write_png(tmp_path / "x.png", img)
    back = (mpimg.imread(tmp_path / "x.png") * 255).round().astype(np.uint8)
    np.testing.assert_array_equal(back, img)
    with pytest.raises(ValueError, match="expected shape"):
        write_png(tmp_path / "y.png", np.zeros((4, 5), dtype=np.uint8))


def test_bad_inputs(client):
    hand = load_hand("barrett")
    with pytest.raises(ValueError, match="non-zero quaternion"):
        PyBulletHand(hand, client, base_orientation=(0, 0, 0, 0))
    with pytest.raises(ValueError, match=r"`base_position` expected shape \(3,\)"):
        PyBulletHand(hand, client, base_position=(0, 0))
    pb = PyBulletHand(hand, client)
    try:
        with pytest.raises(ValueError, match=r"`q` expected shape \(8,\), got \(4,\)"):
            pb.set_joint_positions(torch.zeros(4))
        with pytest.raises(ValueError, match=r"`a` expected shape \(4,\), got \(8,\)"):
            pb.set_actuators(torch.zeros(8))
        with pytest.raises(ValueError, match="`q` contains NaN"):
            pb.set_joint_positions(torch.full((8,), float("nan")))
        with pytest.raises(ValueError, match="'world' or 'hand'"):
            pb.link_poses("palm")
    finally:
        pb.remove()
    with pytest.raises(ValueError, match="must be > 0"):
        render_png(client, None, width=0)
