"""The scene runner: a fixed-base hand executes a joint trajectory on a dynamic object in
PyBullet, and every step is recorded.

A :class:`Scene` owns a headless PyBullet client (``p.DIRECT``): the hand is loaded with a
fixed base at ``base_position`` / ``base_orientation``; the object (a
:class:`~hand_models.objects.Primitive` whose pose is given in the **hand frame**, as
:func:`hand_models.grasping.precision_grasp` returns it) becomes a dynamic body with the given
mass and friction. Gravity is on and the simulation steps at ``time_step`` (240 Hz).

Execution (:meth:`Scene.run`): a joint trajectory ``q (T, Q)`` or actuator trajectory
``a (T, A)`` with its time stamps ``t (T,)`` is linearly interpolated on the simulation's time
grid and executed by position control of the actuators, with motor forces bounded by
``max_force``. Each actuator drives its own joint (the joint of the same name, the *master*)
to ``coupling @ a + offset``; the coupled joints follow (PyBullet ignores ``<mimic>``, so
they are driven explicitly): by default each tracks its coupling ratio times the master's
*measured* angle, a rigid linkage, so a blocked master stops its followers too
(``coupling="command"`` makes every joint track the command instead). With ``breakaway``
(the default for the Barrett hand) an actuator whose master is blocked (its link touches the
object while the joint lags its target by more than ``breakaway_error``) breaks away as the
Barrett TorqueSwitch does: the blocked joint is held at the angle it stopped at and the
coupled distal joints keep closing with the actuator (``coupling @ a + offset``), until the
command reopens past the breakaway angle (a kinematic model of the clutch: no torque
threshold, the block is detected from contact and lag).

Support: a precision grasp can only form around an object that stays put while the fingers
close, so until ``release_time`` the object is held by a *support* (a fixed constraint to the
world, as if handed over by a person or resting on a removable pedestal); its force bound
then fades to zero over ``release_duration`` (as ``(1 - s)^3``, so the last newtons go
gently) and from there on only the hand holds the object against gravity. ``release_time=None`` means no support at all.

Recorded every step (:class:`SceneResult`): the object pose, the measured and commanded joint
angles, and every contact between the object and the hand (link, point, inward normal, normal
force, the two friction forces and their directions). Rendering never happens inside the
stepping loop: snapshots and GIF frames are rendered afterwards by replaying recorded states
(:mod:`experiments.scenes.media`).

Convention:
    World frame z up. Recorded object poses are (4, 4) in the world frame
    (``object_pose_world``) and in the hand root frame (``object_pose``); contact points and
    normals are stored in the world frame and converted by the analysis. Contact normals point
    **into** the object, and a contact's force is the force the hand applies to the object.
    Quaternions are PyBullet's (x, y, z, w).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pybullet as p
import torch
from torch import Tensor

from hand_models.objects import Primitive
from hand_models.pybullet_io import PyBulletHand, pose_to_matrix
from kernsyn_torch._checks import as_tensor, check_positive, check_shape

from .poses import (interpolate_poses, interpolate_trajectory, matrices_to_quaternions,
                    matrix_to_pos_quat, pos_quat_to_matrices)
from .records import CONTACT_COLUMNS, BodyRecord, SceneResult, StepContacts, contact_rows

__all__ = ["Scene", "SceneResult", "StepContacts", "StepState", "BodyRecord", "CONTACT_COLUMNS",
           "interpolate_trajectory", "interpolate_poses"]


@dataclass
class StepState:
    """What a :meth:`Scene.run` controller sees before a step.

    Attributes:
        step: the step index.  time: its command time (s).
        q: the measured joint angles after the previous step (Q,), a list.
        targets: this step's joint targets from the trajectory (Q,), a list.
        object_position: (3,) world position of the object after the previous step.
        object_orientation: (4,) its world quaternion (x, y, z, w).
        scene: the :class:`Scene` (for the base pose, the extra bodies' ids, queries).
    """

    step: int
    time: float
    q: list
    targets: list
    object_position: tuple
    object_orientation: tuple
    scene: "Scene"


@dataclass
class _Body:
    """An extra body of a scene (:meth:`Scene.add_body`)."""

    name: str
    body_id: int
    joints: tuple[int, ...]
    initial_pose: tuple
    initial_joints: list[float]
    mass: float


class Scene:
    """A fixed-base hand and one dynamic object in a headless PyBullet client.

    Use as a context manager (the client is disconnected on exit) or call :meth:`close`.

    Args:
        hand: a :class:`hand_models.hand.Hand`.
        obj: the object, its pose in the hand root frame.
        base_position: (3,) world position of the hand root frame.
        base_orientation: (4,) world orientation (x, y, z, w) of the hand root frame.
        object_mass: kg (> 0).
        friction: the Coulomb friction coefficient of every object-hand contact. Bullet
            multiplies the two bodies' lateral frictions, so the hand's links get 1 and the
            object gets ``friction``: a contact's coefficient is exactly this number, the
            same ``mu`` the grasp analysis uses.
        spinning_friction: torsional friction of every object-hand contact (m): a contact
            resists spinning about its normal up to this length times its normal force, the
            soft-finger contact model of SynGrasp (0: hard fingers, point contacts with
            friction). Bullet combines it as ``s_obj * mu_hand + s_hand * mu_obj``, so the
            object carries it and the hand's links carry 0.
        friction_anchor: Bullet's friction anchors on the hand's links and the bodies:
            a sticking contact keeps its anchor point, so the solver's residual does not
            let a held object creep (measured on a Dexmart tripod holding a 50 g sphere
            for 4 s: 3.2 mm of drift over the last 3 s without, 0.2 mm with).
        gravity: (3,) world gravity, m/s^2.
        time_step: simulation step, s (240 Hz default).
        max_force: motor force bound per joint (N m): a number for all joints, (Q,) per joint,
            or None for the URDF efforts.
        position_gain, velocity_gain: PyBullet position-control gains.
        breakaway: model the Barrett TorqueSwitch (module docstring); None: only for the
            Barrett hand.
        breakaway_error: joint lag (rad) that counts as blocked.
        solver_iterations: PyBullet constraint-solver iterations per step (at most).
        solver_residual: the solver stops early below this residual (a sum of squared
            impulse changes). 1e-4 gives the same tripod hold of a 50 g sphere as
            PyBullet's default 1e-7 with ~20 % faster steps; light or loosely held bodies
            need the default (the jar task's 30 g lid turns while the fingers close on it
            at 1e-4).
        object_noise: std (m) of a Gaussian perturbation of the object's initial position
            (0: none), drawn from ``seed``.
        seed: seed of the scene's ``torch.Generator`` (the only randomness; PyBullet DIRECT
            itself is deterministic for identical calls).
        spawn_tolerance: penetration (m) of the object into the hand at the first posture
            above which :meth:`run` refuses to start.
        movable_base: hold the hand's base by a stiff fixed constraint instead of welding it,
            so :meth:`run` can move it (``base_poses``: a wrist carried by an arm).
        base_force: force bound (N) of that constraint.
        split_fingers: load the hand as one multibody per finger
            (:class:`~hand_models.pybullet_io.PyBulletHand` ``split``): the same dynamics
            with a welded palm at about half the stepping cost. None: whenever the base is
            welded (a movable base couples the fingers, so it keeps one multibody).
        coupling: ``"follow"``: a coupled joint tracks ``ratio * (measured master angle)``
            (a rigid linkage: a blocked master stops it too); ``"command"``: every joint
            tracks ``coupling @ a + offset`` of the command.
        gui: open PyBullet's GUI instead of DIRECT mode (needs a display; ValueError
            otherwise). Images are rendered with TinyRenderer either way.

    Raises:
        ValueError: bad shapes or values (the message names the argument).
    """

    def __init__(self, hand, obj: Primitive, *, base_position: Sequence[float] = (0.0, 0.0, 0.3),
                 base_orientation: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
                 object_mass: float = 0.05, friction: float = 1.0,
                 spinning_friction: float = 0.0, friction_anchor: bool = False,
                 gravity: Sequence[float] = (0.0, 0.0, -9.81), time_step: float = 1.0 / 240.0,
                 max_force: float | Sequence[float] | None = None, position_gain: float = 0.3,
                 velocity_gain: float = 1.0, breakaway: bool | None = None,
                 breakaway_error: float = 0.05, solver_iterations: int = 50,
                 solver_residual: float = 1e-4,
                 object_noise: float = 0.0, seed: int = 0, gui: bool = False,
                 spawn_tolerance: float = 1e-3, coupling: str = "follow",
                 movable_base: bool = False, base_force: float = 1e3,
                 split_fingers: bool | None = None) -> None:
        if not isinstance(obj, Primitive):
            raise TypeError(f"`obj` must be a hand_models.objects.Primitive, got {type(obj).__name__}")
        self.object_mass = check_positive(object_mass, "object_mass")
        self.friction = check_positive(friction, "friction", strict=False)
        self.spinning_friction = check_positive(spinning_friction, "spinning_friction",
                                                strict=False)
        self.time_step = check_positive(time_step, "time_step")
        self.position_gain = check_positive(position_gain, "position_gain")
        self.velocity_gain = check_positive(velocity_gain, "velocity_gain", strict=False)
        self.breakaway_error = check_positive(breakaway_error, "breakaway_error")
        self.spawn_tolerance = check_positive(spawn_tolerance, "spawn_tolerance", strict=False)
        self.object_noise = check_positive(object_noise, "object_noise", strict=False)
        if isinstance(solver_iterations, bool) or not isinstance(solver_iterations, int) \
                or solver_iterations < 1:
            raise ValueError(f"`solver_iterations` must be a positive int, got {solver_iterations!r}")
        g = as_tensor(gravity, "gravity", dtype=torch.float64)
        check_shape(g, "gravity", (3,), batch=False)
        self.gravity = g
        self.hand = hand
        self.seed = int(seed)
        self.generator = torch.Generator().manual_seed(self.seed)
        n_q = hand.n_joints
        if max_force is None:
            forces = None
        else:
            f = as_tensor(max_force, "max_force", dtype=torch.float64)
            if f.dim() == 0:
                f = f.expand(n_q)
            check_shape(f, "max_force", (n_q,), batch=False)
            if bool((f <= 0).any()) or not bool(torch.isfinite(f).all()):
                raise ValueError("`max_force` must be finite and > 0")
            forces = f.tolist()
        if gui and not os.environ.get("DISPLAY"):
            raise ValueError("`gui=True` needs a display (DISPLAY is not set): run headless "
                             "(the default DIRECT mode) and look at the snapshots and GIF")
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        if self.client < 0:
            raise ValueError("PyBullet could not open its GUI; use the default DIRECT mode")
        try:
            p.resetSimulation(physicsClientId=self.client)
            p.setPhysicsEngineParameter(fixedTimeStep=self.time_step,
                                        numSolverIterations=solver_iterations,
                                        solverResidualThreshold=check_positive(
                                            solver_residual, "solver_residual"),
                                        deterministicOverlappingPairs=1,
                                        physicsClientId=self.client)
            p.setGravity(*g.tolist(), physicsClientId=self.client)
            self.split_fingers = (not movable_base) if split_fingers is None \
                else bool(split_fingers)
            self.pb_hand = PyBulletHand(hand, self.client, base_position, base_orientation,
                                        use_fixed_base=not movable_base,
                                        split=self.split_fingers)
            self._forces = forces if forces is not None else list(self.pb_hand._efforts)
            self.base_pose = self.pb_hand.base_pose()
            self.friction_anchor = bool(friction_anchor)
            self.pb_hand.set_dynamics(lateralFriction=1.0, spinningFriction=0.0,
                                      frictionAnchor=int(self.friction_anchor))
            pose_w = self.base_pose.to(obj.pose) @ obj.pose
            if self.object_noise > 0:
                pose_w = pose_w.clone()
                pose_w[:3, 3] += self.object_noise * torch.randn(
                    3, generator=self.generator, dtype=torch.float64).to(pose_w)
            self.object = obj
            self.object_world = obj.with_pose(pose_w)
            self.object_joints: tuple[int, ...] = ()
            self.object_id = self.build_object(self.object_world)
            self._anchor(self.object_id)
            self._initial_object = p.getBasePositionAndOrientation(
                self.object_id, physicsClientId=self.client)
            self._initial_object_joints = [
                p.getJointState(self.object_id, j, physicsClientId=self.client)[0]
                for j in self.object_joints]
            self.bodies: dict[str, _Body] = {}
            self.movable_base = bool(movable_base)
            self._base_force = check_positive(base_force, "base_force")
            self._initial_base = p.getBasePositionAndOrientation(
                self.pb_hand.body_id, physicsClientId=self.client)
            self._base_constraint = None
            if self.movable_base:
                # parent frame: the URDF root frame seen from the base's inertial frame
                inv_in = torch.linalg.inv(self.pb_hand._base_inertial)
                pos, orn = matrix_to_pos_quat(self.base_pose)
                ppos, porn = matrix_to_pos_quat(inv_in)
                self._base_constraint = p.createConstraint(
                    self.pb_hand.body_id, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], ppos, pos,
                    parentFrameOrientation=porn, childFrameOrientation=orn,
                    physicsClientId=self.client)
                p.changeConstraint(self._base_constraint, maxForce=self._base_force,
                                   physicsClientId=self.client)
        except Exception:
            p.disconnect(physicsClientId=self.client)
            raise
        self._link_name = {i: n for n, i in self.pb_hand.link_indices.items()}
        self._breakaway_groups = self._find_breakaway_groups() if (
            breakaway if breakaway is not None else hand.name == "barrett") else []
        if coupling not in ("follow", "command"):
            raise ValueError(f"`coupling` must be 'follow' or 'command', got {coupling!r}")
        self.coupling_mode = coupling
        self._followers = self._find_followers()
        self._closed = False

    # ------------------------------------------------------------------ bodies
    def build_object(self, object_world: Primitive) -> int:
        """Create the scene's object in the client and return its body id.

        The extension point for articulated objects: a subclass may build any multibody
        whose *base* is the object (the runner records the base's pose and the base-hand
        contacts), and list the joints to record every step in ``self.object_joints``
        (their values at build time are restored at the start of every run). The default
        is a single rigid body of ``object_world`` with the scene's mass and friction.

        Args:
            object_world: the object with its world pose.
        """
        return object_world.to_pybullet(self.client, mass=self.object_mass,
                                        friction=self.friction,
                                        spinning_friction=self.spinning_friction)

    def add_body(self, body: Primitive | int, *, name: str, mass: float = 0.05,
                 friction: float | None = None, joints: Sequence[int] = (),
                 rgba: Sequence[float] = (0.2, 0.4, 0.8, 1.0)) -> int:
        """Add another body to the scene: recorded every step like the object (pose,
        contacts with the hand, the listed joints), reset to its initial state at the start
        of every run, checked for collision with the hand at the first posture, and
        optionally held by a fading support (:meth:`run` ``body_releases``).

        Args:
            body: a :class:`~hand_models.objects.Primitive` posed in the **hand frame**
                (created here with ``mass`` and ``friction``), or the id of a body already
                built in :attr:`client` (its dynamics are left as they are).
            name: the body's name in :attr:`SceneResult.bodies` (not ``"object"``).
            mass: kg, for a primitive (> 0; 0 makes a static body).
            friction: contact friction coefficient of a primitive (default the scene's).
            joints: joint indices of the body to record every step.
            rgba: colour of a primitive.

        Returns:
            The PyBullet body id.

        Raises:
            ValueError: a duplicate or reserved name, a bad body id or joint index.
        """
        self._check_open()
        if not isinstance(name, str) or not name or name == "object" or name in self.bodies:
            raise ValueError(f"`name` must be a new non-empty name other than 'object', got "
                             f"{name!r}")
        if isinstance(body, Primitive):
            mass = check_positive(mass, "mass", strict=False)
            mu = self.friction if friction is None else check_positive(friction, "friction",
                                                                       strict=False)
            world = body.with_pose(self.base_pose.to(body.pose) @ body.pose)
            body_id = world.to_pybullet(self.client, mass=mass, friction=mu,
                                        spinning_friction=self.spinning_friction,
                                        rgba=tuple(rgba))
        elif isinstance(body, int) and not isinstance(body, bool):
            if not 0 <= body < p.getNumBodies(physicsClientId=self.client) or \
                    body in (self.object_id, *self.pb_hand.body_ids):
                raise ValueError(f"`body` {body} is not an extra body of this client")
            body_id = body
            mass = float(p.getDynamicsInfo(body_id, -1, physicsClientId=self.client)[0])
        else:
            raise TypeError(f"`body` must be a Primitive or a PyBullet body id, got "
                            f"{type(body).__name__}")
        if isinstance(body, Primitive):
            self._anchor(body_id)
        n_j = p.getNumJoints(body_id, physicsClientId=self.client)
        joints = tuple(int(j) for j in joints)
        if any(not 0 <= j < n_j for j in joints):
            raise ValueError(f"`joints` {joints} out of range for a body with {n_j} joints")
        self.bodies[name] = _Body(
            name, body_id, joints,
            p.getBasePositionAndOrientation(body_id, physicsClientId=self.client),
            [p.getJointState(body_id, j, physicsClientId=self.client)[0] for j in joints],
            float(mass))
        return body_id

    def _anchor(self, body: int) -> None:
        for link in range(-1, p.getNumJoints(body, physicsClientId=self.client)):
            p.changeDynamics(body, link, frictionAnchor=int(self.friction_anchor),
                             physicsClientId=self.client)

    def reset_bodies(self) -> None:
        """Put the object and every extra body back at their initial poses and joint values,
        at rest."""
        cid = self.client
        items = [(self.object_id, self._initial_object, self.object_joints,
                  self._initial_object_joints)]
        items += [(b.body_id, b.initial_pose, b.joints, b.initial_joints)
                  for b in self.bodies.values()]
        for body, pose, joints, values in items:
            p.resetBasePositionAndOrientation(body, *pose, physicsClientId=cid)
            p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
            for j, v in zip(joints, values):
                p.resetJointState(body, j, v, 0.0, physicsClientId=cid)

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> "Scene":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        if not self._closed:
            p.disconnect(physicsClientId=self.client)
            self._closed = True

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError("this Scene is closed; create a new one")

    # ------------------------------------------------------------------ breakaway
    def _find_followers(self) -> list[tuple[int, int, int, float, float, float]]:
        """(joint, master joint, actuator, ratio, joint offset, master offset) for every
        coupled joint whose actuator has a joint of its own name (the master)."""
        hand = self.hand
        out = []
        for k, name in enumerate(hand.actuator_names):
            if name not in hand.joint_names:
                continue
            m = hand.joint_names.index(name)
            cm = float(hand.coupling[m, k])
            if cm == 0.0:
                continue
            for j in torch.nonzero(hand.coupling[:, k]).flatten().tolist():
                if j != m:
                    out.append((j, m, k, float(hand.coupling[j, k]) / cm,
                                float(hand.coupling_offset[j]), float(hand.coupling_offset[m])))
        return out

    def _find_breakaway_groups(self) -> list[tuple[int, int, list[int], str]]:
        """(actuator, master joint, follower joints, master child link) per coupled actuator
        whose followers lie on the master's finger, downstream of it."""
        hand = self.hand
        groups = []
        child = dict(enumerate(self.pb_hand.joint_links))
        for k, name in enumerate(hand.actuator_names):
            rows = torch.nonzero(hand.coupling[:, k]).flatten().tolist()
            if len(rows) < 2 or name not in hand.joint_names:
                continue
            master = hand.joint_names.index(name)
            finger = hand.finger_of_link(child[master])
            followers = [r for r in rows if r != master and finger is not None
                         and hand.finger_of_link(child[r]) == finger]
            if followers:
                groups.append((k, master, followers, child[master]))
        return groups

    # ------------------------------------------------------------------ state
    def _closest_points(self, q, distance: float) -> list:
        """PyBullet's closest points between the object at its spawn pose and the hand
        teleported to posture ``q`` (Q,), within ``distance``: ``(link index, tuple)``."""
        return self._closest_points_of(self.object_id, q, distance)

    def _closest_points_of(self, body: int, q, distance: float) -> list:
        self._check_open()
        q = as_tensor(q, "q", dtype=torch.float64)
        check_shape(q, "q", (self.hand.n_joints,), batch=False)
        self.reset_bodies()
        self.pb_hand.set_joint_positions(q, hold=False)
        p.performCollisionDetection(physicsClientId=self.client)
        return self.pb_hand.closest_points(body, distance)

    def penetration(self, q) -> tuple[float, str | None, Tensor | None]:
        """Deepest penetration of the object (at its spawn pose) into the hand at posture
        ``q`` (Q,). Teleports the hand there.

        Returns:
            ``(depth, link, normal)``: depth (m, >= 0), the link where it occurs and the unit
            normal (3,) in the hand frame along which moving the object frees it (None, None
            when nothing touches).
        """
        pts = self._closest_points(q, 0.0)
        if not pts:
            return 0.0, None, None
        link, worst = min(pts, key=lambda kc: kc[1][8])
        normal = self.base_pose[:3, :3].mT @ torch.tensor(worst[7], dtype=torch.float64)
        return (max(0.0, -float(worst[8])), self._link_name.get(link, str(link)),
                normal)

    def finger_depths(self, q, fingers: Sequence[str], reach: float = 0.03
                      ) -> dict[str, tuple[float, Tensor | None]]:
        """Per finger, how deep its collision shapes reach into the object (at its spawn pose)
        at posture ``q``: ``(depth, normal)`` with depth > 0 a penetration, < 0 a gap (down
        to ``-reach``; ``-reach`` and None when farther), the normal (3,) in the hand frame
        pointing into the object. Teleports the hand there."""
        pts = self._closest_points(q, reach)
        out: dict[str, tuple[float, Tensor | None]] = {f: (-reach, None) for f in fingers}
        R = self.base_pose[:3, :3].mT
        for link, c in pts:
            f = self.hand.finger_of_link(self._link_name.get(link, ""))
            if f in out and -c[8] > out[f][0]:
                out[f] = (-float(c[8]), R @ torch.tensor(c[7], dtype=torch.float64))
        return out

    def _check_spawn(self, q0: Tensor) -> None:
        for what, body in [("object", self.object_id)] + [
                (f"body {b.name!r}", b.body_id) for b in self.bodies.values()]:
            pts = self._closest_points_of(body, q0, 0.0)
            if not pts:
                continue
            link, worst = min(pts, key=lambda kc: kc[1][8])
            depth = max(0.0, -float(worst[8]))
            if depth > self.spawn_tolerance:
                raise ValueError(
                    f"{what} spawned in collision with the hand: it penetrates link "
                    f"{self._link_name.get(link, str(link))!r} by {depth * 1e3:.1f} mm at the "
                    f"trajectory's first posture (tolerance {self.spawn_tolerance * 1e3:.1f} "
                    "mm); start from a more open pre-shape or move it")

    def object_pose_world(self) -> Tensor:
        """Current (4, 4) world pose of the object."""
        pos, orn = p.getBasePositionAndOrientation(self.object_id, physicsClientId=self.client)
        return pose_to_matrix(pos, orn)

    def render(self, path: str | Path | None = None, camera: dict | None = None) -> np.ndarray:
        """Render the scene as it is now (TinyRenderer), optionally to a PNG file.

        Args:
            path: PNG file (None: do not write).
            camera: ``render_png`` keyword overrides of the default camera (looking at the
                object's current position, see :func:`experiments.scenes.media.default_camera`).

        Returns:
            (H, W, 3) uint8 image.
        """
        from hand_models.pybullet_io import render_png

        self._check_open()
        cam = {"target": self.object_pose_world()[:3, 3].tolist(), "distance": 0.24,
               "yaw": 240.0, "pitch": 15.0, "width": 480, "height": 360}
        cam.update(camera or {})
        rgb, _ = render_png(self.client, path, **cam)
        return rgb

    def set_state(self, q: Tensor, object_pose_world: Tensor, base_pose: Tensor | None = None,
                  *, object_joints: Sequence[float] | None = None,
                  bodies: dict[str, tuple[Tensor, Sequence[float] | None]] | None = None
                  ) -> None:
        """Teleport the hand joints (Q,), the object (4, 4 world pose, and its recorded
        joints), the extra bodies (``{name: (4, 4 world pose, joint values or None)}``) and,
        for a movable base, the hand root (4, 4 world pose), zero velocities (used to replay
        recorded steps for rendering)."""
        cid = self.client
        if base_pose is not None and self.movable_base:
            T = base_pose.to(torch.float64) @ self.pb_hand._base_inertial
            pos, orn = matrix_to_pos_quat(T)
            p.resetBasePositionAndOrientation(self.pb_hand.body_id, pos, orn, physicsClientId=cid)
        self.pb_hand.set_joint_positions(q, hold=False)
        items = [(self.object_id, object_pose_world, self.object_joints, object_joints)]
        for name, (pose, values) in (bodies or {}).items():
            if name not in self.bodies:
                raise ValueError(f"no extra body {name!r} in this scene")
            items.append((self.bodies[name].body_id, pose, self.bodies[name].joints, values))
        for body, pose, joints, values in items:
            if values is not None:  # joints first: a joint moves the links, not the base
                for j, v in zip(joints, [float(v) for v in values]):
                    p.resetJointState(body, j, v, 0.0, physicsClientId=cid)
            pos, orn = matrix_to_pos_quat(pose.to(torch.float64))
            p.resetBasePositionAndOrientation(body, pos, orn, physicsClientId=cid)
            p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=cid)

    def replay(self, result: SceneResult, step: int) -> None:
        """Put the whole scene (hand, base, object and extra bodies, with their recorded
        joints) in the state ``result`` recorded at ``step``."""
        i = int(step)
        if not 0 <= i < result.n_steps:
            raise ValueError(f"step {i} outside the recorded run (0..{result.n_steps - 1})")
        self.set_state(
            result.q[i], result.object_pose_world[i], result.base_pose_at(i),
            object_joints=None if result.object_joints is None else result.object_joints[i],
            bodies={n: (b.pose_world[i], None if b.joints is None else b.joints[i])
                    for n, b in result.bodies.items() if n in self.bodies})

    # ------------------------------------------------------------------ run
    def _commands(self, t, q, a) -> tuple[Tensor, Tensor]:
        hand = self.hand
        if (q is None) == (a is None):
            raise ValueError("pass exactly one of `q` (T, Q) and `a` (T, A)")
        t = as_tensor(t, "t", dtype=torch.float64)
        check_shape(t, "t", ("T",), batch=False)
        if t.shape[0] < 1:
            raise ValueError("`t` is empty: a trajectory needs at least one sample")
        if not bool(torch.isfinite(t).all()) or bool((t.diff() <= 0).any()):
            raise ValueError("`t` must be finite and strictly increasing")
        if float(t[0]) < 0:
            raise ValueError(f"`t` must start at >= 0, got {float(t[0])}")
        x = q if q is not None else a
        name, n = ("q", hand.n_joints) if q is not None else ("a", hand.n_actuators)
        x = as_tensor(x, name, dtype=torch.float64)
        check_shape(x, name, ("T", n), batch=False)
        if x.shape[0] != t.shape[0]:
            raise ValueError(f"`{name}` has {x.shape[0]} samples but `t` has {t.shape[0]}: "
                             "one joint vector per time stamp")
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"`{name}` contains NaN or inf")
        if q is not None:
            a_traj = (x - hand.coupling_offset.to(x)) @ hand.coupling_pinv.to(x).mT
        else:
            a_traj = x
        a_traj = torch.clamp(a_traj, hand.actuator_lower.to(a_traj), hand.actuator_upper.to(a_traj))
        return t, a_traj

    def run(self, t, q=None, *, a=None, duration: float | None = None,
            phases: dict[str, tuple[float, float]] | None = None,
            release_time: float | None = None, release_duration: float = 0.25,
            body_releases: dict[str, tuple[float, float]] | None = None,
            record: bool = True, commanded_motion: dict | None = None,
            snapshots: str | Path | None = None, gif: str | Path | None = None,
            camera: dict | None = None, gif_fps: float = 10.0,
            base_poses: Tensor | None = None,
            controller: Callable[[StepState], Sequence[float] | None] | None = None
            ) -> SceneResult:
        """Execute a trajectory and record every step.

        Args:
            t: (T,) increasing time stamps (s, from >= 0).
            q: (T, Q) joint trajectory (converted to actuators by least squares), or
            a: (T, A) actuator trajectory (keyword).
            duration: simulated time (default the last time stamp; the last command is held
                beyond it).
            phases: ``{name: (t_start, t_end)}`` for the record and the snapshots.
            release_time: when the object's support starts fading (None: no support).
            release_duration: how long it fades (s, >= 0).
            body_releases: ``{name: (release_time, release_duration)}``: a fading support
                for extra bodies (:meth:`add_body`); bodies not listed have none.
            record: record the contacts of every step (poses and joints are always kept).
            commanded_motion: the object motion the trajectory commands, stored for the
                analysis (see :class:`SceneResult`).
            snapshots: directory for a PNG at the start of each phase and at the end (None:
                none), rendered after the run.
            gif: path of an animated GIF of the run (None: none), rendered after the run.
            camera: keyword arguments for :func:`hand_models.pybullet_io.render_png`
                (default :func:`experiments.scenes.media.default_camera`).
            gif_fps: GIF frame rate (frames are recorded states at that rate).
            base_poses: (T, 4, 4) world poses of the hand root frame at the time stamps
                ``t`` (needs ``movable_base=True``): the base follows them (interpolated, the
                last one held), e.g. a wrist turning to pour.
            controller: a feedback hook called before every step with a
                :class:`StepState` (the measured joints and the object's pose after the
                previous step, this step's joint targets); it returns replacement joint
                targets (Q values, ``hand.joint_names`` order) or None to keep them. Coupled
                joints still follow their masters' measured angles and the breakaway still
                applies, after the controller.

        Returns:
            :class:`SceneResult`.

        Raises:
            ValueError: trajectory of the wrong length or joint count, non-increasing times,
                NaN, bad phases or releases, or a body spawned in collision with the hand.
        """
        self._check_open()
        t, a_traj = self._commands(t, q, a)
        hand = self.hand
        dt = self.time_step
        total = float(t[-1]) if duration is None else check_positive(duration, "duration")
        n_steps = max(int(round(total / dt)), 1)
        phases = dict(phases or {})
        for k, v in phases.items():
            if len(v) != 2 or not float(v[0]) <= float(v[1]):
                raise ValueError(f"phase {k!r} must be (t_start, t_end) with t_start <= t_end, got {v}")
        releases: dict[str, tuple[float, float]] = {}
        if release_time is not None:
            releases["object"] = (float(release_time),
                                  check_positive(release_duration, "release_duration",
                                                 strict=False))
        for name, rel in (body_releases or {}).items():
            if name not in self.bodies:
                raise ValueError(f"`body_releases` names {name!r}, not a body of this scene "
                                 f"(bodies: {sorted(self.bodies)})")
            if len(rel) != 2:
                raise ValueError(f"`body_releases[{name!r}]` must be (release_time, duration)")
            releases[name] = (float(rel[0]), check_positive(rel[1], f"body_releases[{name!r}]",
                                                            strict=False))
        sim_t = torch.arange(n_steps, dtype=torch.float64) * dt  # command time of each step
        a_cmd = interpolate_trajectory(t, a_traj, sim_t)
        q_cmd = a_cmd @ hand.coupling.to(a_cmd).mT + hand.coupling_offset.to(a_cmd)
        base_cmd = None
        if base_poses is not None:
            if not self.movable_base:
                raise ValueError("`base_poses` needs a Scene with movable_base=True")
            bp = as_tensor(base_poses, "base_poses", dtype=torch.float64)
            check_shape(bp, "base_poses", (t.shape[0], 4, 4), batch=False)
            per_step = interpolate_poses(t, bp, sim_t + dt)
            quats = matrices_to_quaternions(per_step[:, :3, :3])
            base_cmd = (per_step[:, :3, 3].tolist(), quats.tolist())
        if self.movable_base:
            p.resetBasePositionAndOrientation(self.pb_hand.body_id, *self._initial_base,
                                              physicsClientId=self.client)
            p.resetBaseVelocity(self.pb_hand.body_id, [0, 0, 0], [0, 0, 0],
                                physicsClientId=self.client)
            pos0, orn0 = matrix_to_pos_quat(self.base_pose)
            p.changeConstraint(self._base_constraint, pos0, orn0, maxForce=self._base_force,
                               physicsClientId=self.client)
        # start: hand at the first posture, every body back at its initial state
        self._check_spawn(q_cmd[0])
        self.reset_bodies()
        g = max(float(self.gravity.norm()), 1.0)
        supports = []  # [constraint, full force, release time, duration]
        for name, (t0, dur) in releases.items():
            body = self.object_id if name == "object" else self.bodies[name].body_id
            mass = self.object_mass if name == "object" else self.bodies[name].mass
            pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
            c = p.createConstraint(body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], pos,
                                   childFrameOrientation=orn, physicsClientId=self.client)
            f0 = 1e3 * max(mass, 1e-3) * g
            p.changeConstraint(c, maxForce=f0, physicsClientId=self.client)
            supports.append([c, f0, t0, dur])

        pbh, cid = self.pb_hand, self.client
        body = pbh.body_id
        n_q, n_a = hand.n_joints, hand.n_actuators
        targets = q_cmd.tolist()
        a_list = a_cmd.tolist()
        forces = list(self._forces)
        kp, kv = [self.position_gain] * n_q, [self.velocity_gain] * n_q
        send = pbh.motor_sender(forces, kp, kv)
        groups = self._breakaway_groups
        group_link = [pbh.link_indices[g[3]] for g in groups]
        coupling = hand.coupling.tolist()
        offset = hand.coupling_offset.tolist()
        locked: dict[int, float] = {}  # group -> blocked master angle
        obj_id = self.object_id
        extra = list(self.bodies.values())
        tracked = [(obj_id, self.object_joints)] + [(b.body_id, b.joints) for b in extra]
        poses = np.empty((1 + len(extra), n_steps, 7))
        joint_rec = [np.empty((n_steps, len(j))) for _, j in tracked]
        q_meas = np.empty((n_steps, n_q))
        q_tgt = np.empty((n_steps, n_q))
        broken = np.zeros((n_steps, n_a), dtype=bool)
        base_rec = np.empty((n_steps, 7)) if self.movable_base else None
        touching_obj = np.zeros((len(extra), n_steps), dtype=bool)
        base_c, base_f = self._base_constraint, self._base_force
        rows: list[list] = [[] for _ in tracked]
        row_step: list[list] = [[] for _ in tracked]
        row_link: list[list] = [[] for _ in tracked]
        last_raw: list = []
        start, cpu_start = time.perf_counter(), time.process_time()
        q_now = pbh.joint_values()
        follow = self._followers if self.coupling_mode == "follow" else []
        group_of = {k: gi for gi, (k, *_rest) in enumerate(groups)}
        obj_pose = p.getBasePositionAndOrientation(obj_id, physicsClientId=cid)
        for i in range(n_steps):
            tgt = list(targets[i])
            if controller is not None:
                new = controller(StepState(i, i * dt, q_now, tgt, obj_pose[0], obj_pose[1],
                                           self))
                if new is not None:
                    if len(new) != n_q:
                        raise ValueError(f"the controller returned {len(new)} joint targets, "
                                         f"expected {n_q}")
                    tgt = [float(v) for v in new]
            if groups:
                touching = {k for k, _ in last_raw}
                for gi, (k, m, _fol, _link) in enumerate(groups):
                    if gi in locked:
                        cmd_m = coupling[m][k] * a_list[i][k] + offset[m]
                        if cmd_m < locked[gi]:  # reopening: re-engage
                            del locked[gi]
                        else:
                            tgt[m] = locked[gi]
                            broken[i, k] = True
                    elif group_link[gi] in touching and tgt[m] - q_now[m] > self.breakaway_error:
                        locked[gi] = q_now[m]
                        tgt[m] = q_now[m]
                        broken[i, k] = True
            for j, m, k, ratio, off_j, off_m in follow:
                if group_of.get(k) not in locked:  # engaged: rigid coupling to the master
                    tgt[j] = ratio * (q_now[m] - off_m) + off_j
            send(tgt)
            tc = i * dt
            for sup in supports:
                c, f0, t0, dur = sup
                if c is None or tc < t0:
                    continue
                frac = 0.0 if dur == 0 else max(0.0, 1.0 - (tc - t0) / dur)
                if frac <= 0.0:
                    p.removeConstraint(c, physicsClientId=cid)
                    sup[0] = None
                else:
                    p.changeConstraint(c, maxForce=f0 * frac ** 3, physicsClientId=cid)
            if base_cmd is not None:
                p.changeConstraint(base_c, base_cmd[0][i], base_cmd[1][i], maxForce=base_f,
                                   physicsClientId=cid)
            p.stepSimulation(physicsClientId=cid)
            if base_rec is not None:
                bpos, born = p.getBasePositionAndOrientation(body, physicsClientId=cid)
                base_rec[i, :3], base_rec[i, 3:] = bpos, born
            for k, (b, joints) in enumerate(tracked):
                pos, orn = p.getBasePositionAndOrientation(b, physicsClientId=cid)
                poses[k, i, :3], poses[k, i, 3:] = pos, orn
                if k == 0:
                    obj_pose = (pos, orn)
                if joints:
                    joint_rec[k][i] = [s[0] for s in p.getJointStates(b, joints,
                                                                       physicsClientId=cid)]
            q_now = pbh.joint_values()
            q_meas[i] = q_now
            q_tgt[i] = tgt
            if record or groups:
                last_raw = pbh.contact_points(obj_id)
                if record and last_raw:
                    rows[0].extend(contact_rows([c for _, c in last_raw]))
                    row_step[0].extend([i] * len(last_raw))
                    row_link[0].extend([k for k, _ in last_raw])
            if record:
                for k, b in enumerate(extra, start=1):
                    raw = pbh.contact_points(b.body_id)
                    if raw:
                        rows[k].extend(contact_rows([c for _, c in raw]))
                        row_step[k].extend([i] * len(raw))
                        row_link[k].extend([li for li, _ in raw])
                    touching_obj[k - 1, i] = bool(p.getContactPoints(
                        bodyA=b.body_id, bodyB=obj_id, physicsClientId=cid))
        wall = time.perf_counter() - start
        cpu = time.process_time() - cpu_start
        for sup in supports:
            if sup[0] is not None:
                p.removeConstraint(sup[0], physicsClientId=cid)

        base_traj = None
        if base_rec is not None:
            base_traj = pos_quat_to_matrices(base_rec) @ torch.linalg.inv(pbh._base_inertial)
            inv_base = torch.linalg.inv(base_traj)
        else:
            inv_base = torch.linalg.inv(self.base_pose)

        def table(k: int) -> tuple[Tensor, Tensor, Tensor]:
            return (torch.tensor(rows[k], dtype=torch.float64).reshape(-1, 16),
                    torch.tensor(row_step[k], dtype=torch.int64),
                    torch.tensor(row_link[k], dtype=torch.int64))

        def release(name: str) -> tuple[float | None, float | None]:
            if name not in releases:
                return None, None
            t0, dur = releases[name]
            return t0, t0 + dur

        bodies = {}
        for k, b in enumerate(extra, start=1):
            pw = pos_quat_to_matrices(poses[k])
            tab, st, li = table(k)
            bodies[b.name] = BodyRecord(
                name=b.name, pose_world=pw, pose=inv_base @ pw, contact_table=tab,
                contact_step=st, contact_link=li,
                joints=torch.as_tensor(joint_rec[k]) if b.joints else None, mass=b.mass,
                release_time=release(b.name)[0], release_end=release(b.name)[1],
                touching_object=torch.as_tensor(touching_obj[k - 1]))
        pose_w = pos_quat_to_matrices(poses[0])
        tab, st, li = table(0)
        result = SceneResult(
            hand_name=hand.name, times=sim_t + dt, object_pose_world=pose_w,
            object_pose=inv_base @ pose_w, q=torch.as_tensor(q_meas),
            q_target=torch.as_tensor(q_tgt), a_command=a_cmd,
            contact_table=tab, contact_step=st, contact_link=li,
            link_names=dict(self._link_name),
            broken_away=torch.as_tensor(broken), base_pose=self.base_pose.clone(),
            phases=phases, release_time=release("object")[0], release_end=release("object")[1],
            object_mass=self.object_mass, friction=self.friction,
            time_step=dt, hand=hand, wall_time=wall, cpu_time=cpu, commanded_motion=commanded_motion,
            base_poses=base_traj,
            object_joints=torch.as_tensor(joint_rec[0]) if self.object_joints else None,
            bodies=bodies)
        result.info["gravity"] = self.gravity.clone()
        if snapshots is not None or gif is not None:
            from .media import render_gif, render_snapshots

            if snapshots is not None:
                result.snapshots = render_snapshots(self, result, snapshots, camera=camera)
            if gif is not None:
                result.gif = render_gif(self, result, gif, fps=gif_fps, camera=camera)
        return result
