"""The split hand: a fixed-base hand loaded as one PyBullet multibody per finger
(hand_models.urdf_parts, PyBulletHand(split=True)) moves exactly as the whole hand, its
parts never collide with each other, and every query maps PyBullet's (body, link) pairs
back to the hand's links."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pybullet as p
import pytest
import torch

from hand_models.hand import available_hands, load_hand
from hand_models.objects import Sphere
from hand_models.pybullet_io import HAND_COLLISION_GROUP, PyBulletHand, direct_client
from hand_models.urdf_parts import split_urdf

HANDS = available_hands()


@pytest.fixture(scope="module")
def dexmart():
    return load_hand("dexmart")


@pytest.mark.parametrize("name", HANDS)
def test_parts_partition_the_hand(name):
    hand = load_hand(name)
    text = hand.urdf_path.read_text()
    parts = split_urdf(text)
    robot = ET.fromstring(text)
    root = parts[0].links[0]
    assert parts[0].name == "palm"
    # one part per finger: every finger's links lie in exactly one part
    assert len(parts) - 1 == len(hand.finger_names)
    all_joints = [j.get("name") for j in robot.findall("joint")]
    assert sorted(j for part in parts for j in part.joints) == sorted(all_joints)
    links = [n for part in parts for n in part.links if n != root]
    assert sorted(links) == sorted(n for n in hand.link_names if n != root)
    for part in parts:
        assert part.links[0] == root
        fingers = {hand.finger_of_link(n) for n in part.links[1:]}
        assert len(fingers) <= 1, (part.name, fingers)
        doc = ET.fromstring(part.urdf)
        r = [e for e in doc.findall("link") if e.get("name") == root][0]
        shapes = len(r.findall("collision")) + len(r.findall("visual"))
        # only the palm part carries the palm's shapes
        assert (shapes > 0) == (part.name == "palm")
        # joints are copied verbatim (limits, efforts, axes)
        for j in doc.findall("joint"):
            orig = [e for e in robot.findall("joint") if e.get("name") == j.get("name")][0]
            assert ET.tostring(j) == ET.tostring(orig)


def test_split_refuses_bad_documents():
    with pytest.raises(ValueError, match="DOCTYPE"):
        split_urdf('<!DOCTYPE r [<!ENTITY x "y">]><robot name="r"><link name="a"/></robot>')
    with pytest.raises(ValueError, match="malformed"):
        split_urdf("<robot><link name='a'>")
    with pytest.raises(ValueError, match="one root link"):
        split_urdf('<robot name="r"><link name="a"/><link name="b"/></robot>')
    with pytest.raises(ValueError, match="parent or child"):
        split_urdf('<robot name="r"><link name="a"/><joint name="j" type="fixed">'
                   '<parent link="a"/></joint></robot>')


def test_a_fixed_only_subtree_stays_with_the_palm():
    doc = ('<robot name="r"><link name="base"/><link name="cam"/><link name="f1"/>'
           '<joint name="cam_j" type="fixed"><parent link="base"/><child link="cam"/></joint>'
           '<joint name="f1_j" type="revolute"><parent link="base"/><child link="f1"/>'
           '<axis xyz="0 0 1"/><limit lower="0" upper="1" effort="1" velocity="1"/></joint>'
           '</robot>')
    palm, finger = split_urdf(doc)
    assert palm.links == ("base", "cam") and palm.joints == ("cam_j",)
    assert finger.name == "f1_j" and finger.links == ("base", "f1")


def _joint_run(hand, split, a, q0, *, motors: bool, iterations: int, n: int = 60):
    with direct_client() as cid:
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setPhysicsEngineParameter(numSolverIterations=iterations,
                                    solverResidualThreshold=1e-14, physicsClientId=cid)
        pb = PyBulletHand(hand, cid, (0, 0, 0.3), (0.3, 0.0, 0.0, 0.95), split=split)
        pb.set_joint_positions(q0, hold=False)
        if motors:
            pb.set_actuators(a, forces=[0.2] * hand.n_joints)
        else:  # PyBullet's default velocity motors off: free fall of the fingers
            pb.command([0.0] * hand.n_joints, [0.0] * hand.n_joints, [0.0] * hand.n_joints,
                       [1.0] * hand.n_joints)
        out = []
        for _ in range(n):
            pb.step()
            out.append(pb.joint_positions())
        return torch.stack(out)


@pytest.mark.parametrize("name", ["dexmart", "barrett"])
def test_split_and_whole_hand_move_alike(name, generator):
    """A welded palm decouples the fingers: falling freely the split hand's joints equal the
    whole hand's exactly, and under saturated position control they agree once the
    constraint solver has converged (1000 iterations; at PyBullet's 50 the two orderings of
    the motor rows stop at different unconverged points, e.g. 0.04 and 0.08 rad on the
    Dexmart thumb after a jump, so equality is only a property of the converged solve)."""
    hand = load_hand(name)
    lo, hi = hand.actuator_lower, hand.actuator_upper
    a = lo + torch.rand(hand.n_actuators, generator=generator, dtype=torch.float64) * (hi - lo)
    q0 = hand.joints_from_actuators(0.5 * (lo + hi))
    free = [_joint_run(hand, s, a, q0, motors=False, iterations=50) for s in (False, True)]
    assert float((free[0] - free[0][0]).abs().max()) > 0.01   # the fingers did move
    torch.testing.assert_close(free[1], free[0], atol=1e-12, rtol=0)
    driven = [_joint_run(hand, s, a, q0, motors=True, iterations=1000) for s in (False, True)]
    assert float((driven[0] - driven[0][0]).abs().max()) > 0.05
    torch.testing.assert_close(driven[1], driven[0], atol=1e-6, rtol=0)


def test_parts_do_not_collide_and_queries_name_links(dexmart):
    with direct_client() as cid:
        p.setGravity(0, 0, 0, physicsClientId=cid)
        pb = PyBulletHand(dexmart, cid, split=True)
        assert len(pb.body_ids) == 1 + len(dexmart.finger_names)
        assert set(pb.link_refs) == set(dexmart.link_names)
        # every finger flexed fully and the thumb across the palm: no part touches another
        pb.set_actuators(dexmart.actuator_upper, reset=True)
        pb.step(20)
        for b in pb.body_ids:
            for c in p.getContactPoints(bodyA=b, physicsClientId=cid):
                assert c[2] not in pb.body_ids, "two parts of the hand collide"
        # a static ball just below the index fingertip (the distal link's shapes; the tip is
        # a frame): the queries name the hand's links
        q = torch.zeros(dexmart.n_joints, dtype=torch.float64)
        pb.set_joint_positions(q)
        tip = pb.link_pose("index_tip")
        torch.testing.assert_close(tip, dexmart.forward_kinematics(q)["index_tip"],
                                   atol=1e-6, rtol=0)
        lo, hi = pb.aabb("index_distal")
        centre = 0.5 * (lo + hi)
        centre[2] = lo[2] - 0.0105   # 0.5 mm below the link's box (it holds a margin)
        ball = Sphere(0.01).with_pose(_translation(centre)).to_pybullet(cid, mass=0.0)
        p.performCollisionDetection(physicsClientId=cid)
        near = pb.closest_points(ball, 0.003)
        names = {dexmart_name(pb, k) for k, _ in near}
        assert "index_distal" in names and names <= set(dexmart.link_names)
        for k, c in near:   # PyBullet's own (body, link) of each point maps to the same link
            assert pb.link_index(c[2], c[4]) == k
            assert pb.link_name(c[2], c[4]) == dexmart_name(pb, k)
        # the whole hand's box holds every link's box
        lo_all, hi_all = pb.aabb()
        for link in ("palm", "thumb_distal", "index_proximal", "little_middle"):
            lo_l, hi_l = pb.aabb(link)
            assert bool((lo_l >= lo_all).all() and (hi_l <= hi_all).all())
        assert pb.link_name(ball, -1) is None and pb.link_index(ball, -1) is None
        with pytest.raises(ValueError, match="no link"):
            pb.link_pose("nope")
        # a default body (collision group 1) still collides with the hand
        assert HAND_COLLISION_GROUP & 1 == 0


def dexmart_name(pb, k):
    return {i: n for n, i in pb.link_indices.items()}[k]


def test_split_needs_a_fixed_base(dexmart):
    with direct_client() as cid:
        with pytest.raises(ValueError, match="fixed base"):
            PyBulletHand(dexmart, cid, use_fixed_base=False, split=True)


def _translation(x):
    T = torch.eye(4, dtype=torch.float64)
    T[:3, 3] = x
    return T
