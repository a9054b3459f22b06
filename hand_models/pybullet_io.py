"""Loading a :class:`~hand_models.hand.Hand` in PyBullet, driving it with coupling, reading it
back, and headless rendering to PNG.

PyBullet ignores ``<mimic>`` tags, so coupled joints are driven explicitly: actuator values
``a`` become joint targets ``q = coupling @ a + offset`` for every joint (position control),
or are written directly with ``resetJointState``. Links are looked up by name, never by
PyBullet index order.

Convention:
    Quaternions are PyBullet's ``(x, y, z, w)``. Poses returned by :meth:`PyBulletHand.link_poses`
    are URDF link frames (not PyBullet's centre-of-mass frames), as 4x4 float64 tensors, in
    the world frame (``frame="world"``) or in the hand root frame (``frame="hand"``).
    Joint values are in the order of ``hand.joint_names``.
"""

from __future__ import annotations

import atexit
import contextlib
import operator
import shutil
import struct
import tempfile
import zlib
from pathlib import Path
from typing import Callable, Iterator, Sequence

import numpy as np
import pybullet as p
import torch
from torch import Tensor

from kernsyn_torch._checks import as_tensor, check_shape

from .hand import Hand
from .urdf_parts import UrdfPart, split_urdf

__all__ = ["PyBulletHand", "HAND_COLLISION_GROUP", "render_png", "write_png", "direct_client", "pose_to_matrix"]


@contextlib.contextmanager
def direct_client() -> Iterator[int]:
    """A headless PyBullet client (``p.DIRECT``), disconnected on exit."""
    cid = p.connect(p.DIRECT)
    try:
        yield cid
    finally:
        p.disconnect(physicsClientId=cid)


def pose_to_matrix(position: Sequence[float], quaternion_xyzw: Sequence[float]) -> Tensor:
    """4x4 float64 homogeneous transform from a position and an (x, y, z, w) quaternion."""
    t = torch.eye(4, dtype=torch.float64)
    rot = np.asarray(p.getMatrixFromQuaternion(quaternion_xyzw), dtype=np.float64).reshape(3, 3)
    t[:3, :3] = torch.as_tensor(rot)
    t[:3, 3] = torch.as_tensor(np.asarray(position, dtype=np.float64))
    return t


#: Collision group of every link of a split hand: the parts never collide with each other
#: (as the links of one multibody do not), and collide with every body of another group.
HAND_COLLISION_GROUP = 1 << 6

_PART_FILES: dict[tuple[str, int], list[tuple[UrdfPart, Path]]] = {}


def _part_files(hand: Hand) -> list[tuple[UrdfPart, Path]]:
    """The hand's split URDFs written once per process to a temporary directory (PyBullet
    loads URDFs from files); cached by path and modification time."""
    path = Path(hand.urdf_path)
    key = (str(path.resolve()), path.stat().st_mtime_ns)
    if key not in _PART_FILES:
        parts = split_urdf(path.read_bytes())
        tmp = Path(tempfile.mkdtemp(prefix=f"kernsyn_{hand.name}_"))
        atexit.register(shutil.rmtree, tmp, True)
        files = []
        for k, part in enumerate(parts):
            f = tmp / f"{k:02d}_{part.name}.urdf"
            f.write_text(part.urdf)
            files.append((part, f))
        _PART_FILES[key] = files
    return _PART_FILES[key]


class PyBulletHand:
    """A hand loaded in a PyBullet client, with a fixed (default) or free base.

    With ``split=True`` (fixed base only) the hand is loaded as one multibody per finger
    plus the palm, all at the base pose (:mod:`hand_models.urdf_parts`): the same motion,
    since a welded palm decouples the fingers, at about half the stepping cost. Every
    method below hides the difference; code that calls PyBullet itself uses
    :attr:`link_refs` / :attr:`joint_refs` (``(body, index)`` pairs) or the query methods
    (:meth:`contact_points`, :meth:`closest_points`).

    Args:
        hand: the :class:`Hand` to load (its ``urdf_path``).
        client: PyBullet physics client id (e.g. from :func:`direct_client`).
        base_position: (3,) world position of the hand root frame.
        base_orientation: (4,) world orientation of the root frame, quaternion (x, y, z, w).
        use_fixed_base: weld the root link to the world.
        split: one multibody per finger (needs ``use_fixed_base``).

    Attributes:
        body_id: the body carrying the root link (the palm part when split).
        body_ids: every body of the hand (one unless split).
        joint_refs: ``(body, PyBullet joint index)`` of each of ``hand.joint_names``.
        link_refs: ``{link_name: (body, PyBullet link index)}`` (the root link is -1).
        link_indices: ``{link_name: index}``, a hand-wide link numbering: PyBullet's link
            index when not split (the root is -1), else the links numbered part after part
            (palm first, then the fingers in URDF order), each part in PyBullet's order.
        joint_indices: ``link_indices`` of each joint's child link (PyBullet's joint index
            when not split).
        joint_links: the child link name of each joint.
    """

    def __init__(self, hand: Hand, client: int, base_position: Sequence[float] = (0.0, 0.0, 0.0),
                 base_orientation: Sequence[float] = (0.0, 0.0, 0.0, 1.0), *,
                 use_fixed_base: bool = True, split: bool = False) -> None:
        pos = as_tensor(base_position, "base_position")
        orn = as_tensor(base_orientation, "base_orientation")
        check_shape(pos, "base_position", (3,), batch=False)
        check_shape(orn, "base_orientation", (4,), batch=False)
        if float(orn.norm()) < 1e-9:
            raise ValueError("`base_orientation` must be a non-zero quaternion (x, y, z, w)")
        if split and not use_fixed_base:
            raise ValueError("`split=True` needs a fixed base: a free palm couples the fingers")
        orn = orn / orn.norm()
        self.hand = hand
        self.client = client
        self.split = bool(split)
        files = [f for _, f in _part_files(hand)] if split else [Path(hand.urdf_path)]
        self.body_ids: tuple[int, ...] = tuple(
            p.loadURDF(str(f), basePosition=pos.tolist(), baseOrientation=orn.tolist(),
                       useFixedBase=use_fixed_base, flags=p.URDF_USE_INERTIA_FROM_FILE,
                       physicsClientId=client) for f in files)
        self.body_id = self.body_ids[0]
        root = p.getBodyInfo(self.body_id, physicsClientId=client)[0].decode()
        self._root = root
        joint_ref, joint_child, efforts = {}, {}, {}
        self.link_refs: dict[str, tuple[int, int]] = {root: (self.body_id, -1)}
        for b in self.body_ids:
            for i in range(p.getNumJoints(b, physicsClientId=client)):
                info = p.getJointInfo(b, i, physicsClientId=client)
                name, child = info[1].decode(), info[12].decode()
                joint_ref[name], joint_child[name] = (b, i), child
                self.link_refs[child] = (b, i)
                efforts[name] = float(info[10])
        missing = [n for n in hand.joint_names if n not in joint_ref]
        if missing:
            raise ValueError(f"PyBullet did not create joints {missing} of {hand.urdf_path}")
        if split:
            order = [root] + [n for n in joint_child.values()]
            self.link_indices = {n: i - 1 for i, n in enumerate(order)}
            for b in self.body_ids:
                for i in range(-1, p.getNumJoints(b, physicsClientId=client)):
                    p.setCollisionFilterGroupMask(b, i, HAND_COLLISION_GROUP,
                                                  ~HAND_COLLISION_GROUP & 0xFFFF,
                                                  physicsClientId=client)
        else:
            self.link_indices = {n: ref[1] for n, ref in self.link_refs.items()}
        self._link_of = {ref: self.link_indices[n] for n, ref in self.link_refs.items()}
        self._link_name = {self.link_indices[n]: n for n in self.link_refs}
        self.joint_refs: list[tuple[int, int]] = [joint_ref[n] for n in hand.joint_names]
        self.joint_links: list[str] = [joint_child[n] for n in hand.joint_names]
        self.joint_indices: list[int] = [self.link_indices[c] for c in self.joint_links]
        self._efforts = [efforts[n] for n in hand.joint_names]
        # per body: its joint indices and their positions in q, for the Array calls
        self._groups: list[tuple[int, list[int], list[int]]] = []
        for b in self.body_ids:
            cols = [k for k, (bb, _) in enumerate(self.joint_refs) if bb == b]
            if cols:
                self._groups.append((b, [self.joint_refs[k][1] for k in cols], cols))
        self._read_joints = self._reader()
        dyn = p.getDynamicsInfo(self.body_id, -1, physicsClientId=client)
        self._base_inertial = pose_to_matrix(dyn[3], dyn[4])

    # ------------------------------------------------------------------ joints
    def _q(self, q) -> Tensor:
        q = as_tensor(q, "q", dtype=torch.float64)
        check_shape(q, "q", (self.hand.n_joints,), batch=False)
        return q

    def set_joint_positions(self, q, *, hold: bool = True) -> None:
        """Teleport the joints to ``q`` (Q,) with ``resetJointState``; with ``hold`` also set
        the position-control targets to ``q`` so stepping keeps them there."""
        q = self._q(q)
        for (b, idx), value in zip(self.joint_refs, q.tolist()):
            p.resetJointState(b, idx, value, 0.0, physicsClientId=self.client)
        if hold:
            self.set_joint_targets(q)

    def set_joint_targets(self, q, *, forces: Sequence[float] | None = None,
                          position_gain: float = 0.3, velocity_gain: float = 1.0) -> None:
        """Position-control targets ``q`` (Q,) for every joint (``setJointMotorControlArray``).

        Args:
            forces: maximum motor force per joint (default: the URDF efforts).
        """
        q = self._q(q)
        f = list(forces) if forces is not None else self._efforts
        if len(f) != self.hand.n_joints:
            raise ValueError(f"`forces` expected {self.hand.n_joints} values, got {len(f)}")
        self.command(q.tolist(), f, [position_gain] * len(f), [velocity_gain] * len(f))

    def command(self, targets: list[float], forces: list[float], position_gains: list[float],
                velocity_gains: list[float]) -> None:
        """Position-control command of every joint from plain lists in ``hand.joint_names``
        order, unchecked."""
        self.motor_sender(forces, position_gains, velocity_gains)(targets)

    def motor_sender(self, forces: Sequence[float], position_gains: Sequence[float],
                     velocity_gains: Sequence[float]) -> Callable[[Sequence[float]], None]:
        """A function ``send(targets)`` that commands position targets (Q values in
        ``hand.joint_names`` order) with these fixed force bounds and gains: the fast path
        of a stepping loop (the per-body argument lists are built once)."""
        cid, calls = self.client, []
        for b, idx, cols in self._groups:
            pick = operator.itemgetter(*cols) if len(cols) > 1 else (lambda x, k=cols[0]: (x[k],))
            calls.append((b, idx, pick, [0.0] * len(cols), [float(forces[k]) for k in cols],
                          [float(position_gains[k]) for k in cols],
                          [float(velocity_gains[k]) for k in cols]))
        control = p.POSITION_CONTROL
        send_one = p.setJointMotorControlArray

        def send(targets: Sequence[float]) -> None:
            for b, idx, pick, zeros, f, kp, kv in calls:
                send_one(b, idx, control, targetPositions=pick(targets), targetVelocities=zeros,
                         forces=f, positionGains=kp, velocityGains=kv, physicsClientId=cid)

        return send

    def joint_values(self) -> list[float]:
        """Current joint values as a plain list in ``hand.joint_names`` order (the fast path
        of a stepping loop; :meth:`joint_positions` returns a tensor)."""
        return self._read_joints()

    def _reader(self) -> Callable[[], list[float]]:
        cid, get = self.client, p.getJointStates
        groups = [(b, idx) for b, idx, _ in self._groups]
        flat = [k for _, _, cols in self._groups for k in cols]   # body order -> joint
        where = [flat.index(j) for j in range(self.hand.n_joints)]
        order = operator.itemgetter(*where)

        def read() -> list[float]:
            return list(order([s[0] for b, idx in groups for s in get(b, idx,
                                                                       physicsClientId=cid)]))

        return read

    def set_actuators(self, a, *, reset: bool = False, forces: Sequence[float] | None = None,
                      position_gain: float = 0.3) -> Tensor:
        """Drive the hand from actuator values ``a`` (A,): every joint, coupled ones included,
        gets the target ``q = coupling @ a + offset`` (PyBullet itself ignores ``<mimic>``).

        Args:
            reset: also teleport the joints there (``resetJointState``).

        Returns:
            The joint targets q (Q,).
        """
        a = as_tensor(a, "a", dtype=torch.float64)
        check_shape(a, "a", (self.hand.n_actuators,), batch=False)
        q = self.hand.joints_from_actuators(a.to(self.hand.coupling))
        q = q.to(torch.float64)
        if reset:
            self.set_joint_positions(q, hold=False)
        self.set_joint_targets(q, forces=forces, position_gain=position_gain)
        return q

    def joint_positions(self) -> Tensor:
        """Current joint values (Q,) float64."""
        return torch.tensor(self.joint_values(), dtype=torch.float64)

    def actuator_positions(self) -> Tensor:
        """Least-squares actuator values (A,) of the current joint values."""
        return self.hand.actuators_from_joints(self.joint_positions().to(self.hand.coupling))

    def step(self, n: int = 1) -> None:
        """Advance the simulation ``n`` steps."""
        for _ in range(int(n)):
            p.stepSimulation(physicsClientId=self.client)

    # ------------------------------------------------------------------ queries
    def link_name(self, body: int, link: int) -> str | None:
        """The hand link of PyBullet's ``(body, link)`` (None if it is not the hand's)."""
        i = self._link_of.get((body, link))
        return None if i is None else self._link_name[i]

    def link_index(self, body: int, link: int) -> int | None:
        """The :attr:`link_indices` entry of PyBullet's ``(body, link)`` (None if not the
        hand's)."""
        return self._link_of.get((body, link))

    def contact_points(self, other: int) -> list[tuple[int, tuple]]:
        """PyBullet's contact points between body ``other`` (as body A) and the hand:
        ``(link index, contact tuple)`` pairs, the index from :attr:`link_indices` (the
        tuple's own link index ``[4]`` is PyBullet's, per part)."""
        link_of = self._link_of
        return [(link_of[(c[2], c[4])], c)
                for c in p.getContactPoints(bodyA=other, physicsClientId=self.client)
                if (c[2], c[4]) in link_of]

    def closest_points(self, other: int, distance: float) -> list[tuple[int, tuple]]:
        """PyBullet's closest points between body ``other`` (as body A) and the hand within
        ``distance`` (call ``performCollisionDetection`` first when nothing was stepped):
        ``(link index, tuple)`` pairs as :meth:`contact_points`."""
        out = []
        for b in self.body_ids:
            for c in p.getClosestPoints(other, b, distance, physicsClientId=self.client):
                out.append((self._link_of[(b, c[4])], c))
        return out

    def aabb(self, link: str | None = None) -> tuple[Tensor, Tensor]:
        """World axis-aligned bounding box ``(lo (3,), hi (3,))`` of one link's collision
        shapes, or of the whole hand (``link=None``)."""
        refs = self.link_refs.values() if link is None else [self._ref(link)]
        boxes = torch.tensor([p.getAABB(b, i, physicsClientId=self.client) for b, i in refs],
                             dtype=torch.float64)
        return boxes[:, 0].amin(0), boxes[:, 1].amax(0)

    def _ref(self, link: str) -> tuple[int, int]:
        if link not in self.link_refs:
            raise ValueError(f"{self.hand.name} has no link {link!r}")
        return self.link_refs[link]

    # ------------------------------------------------------------------ poses
    def base_pose(self) -> Tensor:
        """World pose (4, 4) of the hand root frame (URDF frame of the root link)."""
        pos, orn = p.getBasePositionAndOrientation(self.body_id, physicsClientId=self.client)
        return pose_to_matrix(pos, orn) @ torch.linalg.inv(self._base_inertial)

    def link_pose(self, link: str) -> Tensor:
        """World pose (4, 4) of one link's URDF frame."""
        b, i = self._ref(link)
        if i == -1:
            return self.base_pose()
        st = p.getLinkState(b, i, computeForwardKinematics=True, physicsClientId=self.client)
        return pose_to_matrix(st[4], st[5])

    def link_poses(self, frame: str = "world") -> dict[str, Tensor]:
        """URDF frames of all links as ``{name: (4, 4)}``, in the world or the hand frame.

        Args:
            frame: "world" or "hand" (the root link frame, comparable with
                ``hand.forward_kinematics``).
        """
        if frame not in ("world", "hand"):
            raise ValueError(f"`frame` must be 'world' or 'hand', got {frame!r}")
        base = self.base_pose()
        out = {self._root: base}
        for b in self.body_ids:
            names = [n for n, (bb, i) in self.link_refs.items() if bb == b and i >= 0]
            idx = [self.link_refs[n][1] for n in names]
            if not idx:
                continue
            states = p.getLinkStates(b, idx, computeForwardKinematics=True,
                                     physicsClientId=self.client)
            for name, st in zip(names, states):
                out[name] = pose_to_matrix(st[4], st[5])
        if frame == "hand":
            inv = torch.linalg.inv(base)
            out = {k: inv @ v for k, v in out.items()}
        return out

    def link_masses(self) -> dict[str, float]:
        """Mass (kg) of every link as PyBullet sees it."""
        return {name: float(p.getDynamicsInfo(b, i, physicsClientId=self.client)[0])
                for name, (b, i) in self.link_refs.items()}

    def set_dynamics(self, **kw) -> None:
        """``changeDynamics(**kw)`` on every link of the hand (e.g. ``lateralFriction``)."""
        for b, i in self.link_refs.values():
            p.changeDynamics(b, i, physicsClientId=self.client, **kw)

    def remove(self) -> None:
        """Remove the hand's bodies from the client."""
        for b in self.body_ids:
            p.removeBody(b, physicsClientId=self.client)


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write an (H, W, 3) or (H, W, 4) uint8 image as a PNG file (no extra dependency)."""
    img = np.ascontiguousarray(image, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"`image` expected shape (H, W, 3|4), got {tuple(img.shape)}")
    h, w, c = img.shape
    raw = b"".join(b"\x00" + img[row].tobytes() for row in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", w, h, 8, 2 if c == 3 else 6, 0, 0, 0)
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 6)) \
        + chunk(b"IEND", b"")
    path = Path(path)
    path.write_bytes(png)
    return path


def render_png(client: int, path: str | Path | None = None, *,
               target: Sequence[float] = (0.0, 0.05, 0.0), distance: float = 0.35,
               yaw: float = 30.0, pitch: float = -35.0, roll: float = 0.0,
               width: int = 480, height: int = 360, fov: float = 50.0, near: float = 0.01,
               far: float = 3.0, light_direction: Sequence[float] = (1.0, 1.0, 2.0),
               eye: Sequence[float] | None = None, up: Sequence[float] = (0.0, 0.0, 1.0)
               ) -> tuple[np.ndarray, np.ndarray]:
    """Render the scene headlessly with ``ER_TINY_RENDERER`` and optionally save a PNG.

    Args:
        client: PyBullet client id.
        path: PNG file to write (None: do not write).
        target, distance, yaw, pitch, roll: orbit camera (degrees), z up.
        eye, up: if ``eye`` is given, a look-at camera from ``eye`` to ``target`` with image
            up direction ``up`` instead of the orbit camera.
        width, height, fov, near, far: image size (pixels) and perspective (degrees, m).

    Returns:
        ``(rgb, segmentation)``: (H, W, 3) uint8 colours and (H, W) int body/link mask
        (-1 = background).
    """
    if width <= 0 or height <= 0:
        raise ValueError(f"`width` and `height` must be > 0, got {width}x{height}")
    if eye is None:
        view = p.computeViewMatrixFromYawPitchRoll(list(target), distance, yaw, pitch, roll, 2)
    else:
        view = p.computeViewMatrix(list(eye), list(target), list(up))
    proj = p.computeProjectionMatrixFOV(fov, width / height, near, far)
    _, _, rgba, _, seg = p.getCameraImage(width, height, view, proj,
                                          lightDirection=list(light_direction), shadow=0,
                                          renderer=p.ER_TINY_RENDERER, physicsClientId=client)
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3].copy()
    seg = np.asarray(seg).reshape(height, width)
    if path is not None:
        write_png(path, rgb)
    return rgb, seg
