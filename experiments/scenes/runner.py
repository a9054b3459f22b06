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

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pybullet as p
import torch
from torch import Tensor

from hand_models.objects import Primitive
from hand_models.pybullet_io import PyBulletHand, pose_to_matrix
from kernsyn_torch._checks import as_tensor, check_positive, check_shape

__all__ = ["Scene", "SceneResult", "StepContacts", "CONTACT_COLUMNS", "interpolate_trajectory",
           "interpolate_poses"]


@dataclass
class StepContacts:
    """The object-hand contacts of one step (PyBullet's contact manifold points).

    Attributes:
        links: C hand link names.
        points: (C, 3) contact points on the object, world frame.
        normals: (C, 3) unit normals pointing into the object, world frame.
        normal_forces: (C,) normal force magnitudes, N.
        friction_forces: (C, 2) the two lateral friction forces on the object (N) along
        friction_directions: (C, 2, 3) PyBullet's unit lateral directions, world frame.
        distances: (C,) signed contact distances (negative: penetration), m.
    """

    links: list[str]
    points: Tensor
    normals: Tensor
    normal_forces: Tensor
    friction_forces: Tensor
    friction_directions: Tensor
    distances: Tensor

    @property
    def forces(self) -> Tensor:
        """(C, 3) force each contact applies to the object: ``f_n n + f_1 d_1 + f_2 d_2``, N."""
        return self.normal_forces[:, None] * self.normals + \
            (self.friction_forces[:, :, None] * self.friction_directions).sum(-2)

    def __len__(self) -> int:
        return len(self.links)


#: Columns of the flat contact table :attr:`SceneResult.contact_table`.
CONTACT_COLUMNS = ("px", "py", "pz", "nx", "ny", "nz", "distance", "normal_force",
                   "friction_1", "d1x", "d1y", "d1z", "friction_2", "d2x", "d2y", "d2z")


def _contact_rows(raw: list) -> list[list[float]]:
    """PyBullet contact tuples (object = body A, hand = body B) -> table rows.

    ``contactNormalOnB`` points from the hand (B) towards the object (A), i.e. into the object.
    The friction force on the object is minus PyBullet's ``lateralFriction1/2`` along
    ``lateralFrictionDir1/2``: with that sign the mean contact force on a held object
    balances its weight, with the other it does not (the equilibrium test)."""
    return [[*c[5], *c[7], c[8], c[9], -c[10], *c[11], -c[12], *c[13]] for c in raw]


@dataclass
class SceneResult:
    """Everything recorded in one :meth:`Scene.run`.

    Attributes:
        hand_name: the hand's name.
        times: (T,) simulation time of each recorded step (after the step), s.
        object_pose_world: (T, 4, 4) object poses, world frame.
        object_pose: (T, 4, 4) object poses in the hand root frame.
        q: (T, Q) measured joint angles.  q_target: (T, Q) commanded joint targets.
        a_command: (T, A) commanded actuator values.
        contact_table: (N, 16) every recorded contact of the run, columns
            :data:`CONTACT_COLUMNS` (world frame; friction already as forces on the object).
        contact_step: (N,) int64 step index of each row.  contact_link: (N,) int64 PyBullet
            link index of each row (names in ``link_names``).
        link_names: ``{PyBullet link index: link name}`` of the hand.
        broken_away: (T, A) bool, the actuators in breakaway at each step.
        base_pose: (4, 4) world pose of the hand root frame.
        phases: ``{name: (t_start, t_end)}``.
        release_time: when the support started fading (None: no support).
        release_end: when it was gone.
        object_mass, friction, time_step: the scene's parameters.
        snapshots: ``{phase: path}`` of the PNG snapshots written.
        gif: path of the animated GIF (None if none was written).
        wall_time: wall-clock seconds spent in the stepping loop; cpu_time: CPU seconds of
            this process in it (the fair figure on a shared machine).
        commanded_motion: optional ``{"rotation": (3,), "translation": (3,), "window": (t0, t1)}``
            the object motion the trajectory commands, in the hand frame.
        info: free-form extras (grasp, analysis results).
        hand: the :class:`~hand_models.hand.Hand` that ran (for the analysis).
        base_poses: (T, 4, 4) recorded world poses of the hand root frame when the base is
            movable (None for a welded base); ``object_pose`` is relative to them.
    """

    hand_name: str
    times: Tensor
    object_pose_world: Tensor
    object_pose: Tensor
    q: Tensor
    q_target: Tensor
    a_command: Tensor
    contact_table: Tensor
    contact_step: Tensor
    contact_link: Tensor
    link_names: dict[int, str]
    broken_away: Tensor
    base_pose: Tensor
    phases: dict[str, tuple[float, float]]
    release_time: float | None
    release_end: float | None
    object_mass: float
    friction: float
    time_step: float
    snapshots: dict[str, Path] = field(default_factory=dict)
    gif: Path | None = None
    wall_time: float = 0.0
    cpu_time: float = 0.0
    commanded_motion: dict | None = None
    info: dict = field(default_factory=dict)
    hand: Any = field(default=None, repr=False)
    base_poses: Tensor | None = None

    def base_pose_at(self, step: int) -> Tensor:
        """(4, 4) world pose of the hand root frame at ``step`` (the fixed base pose unless
        the base moved)."""
        return self.base_pose if self.base_poses is None else self.base_poses[step]

    @property
    def n_steps(self) -> int:
        return int(self.times.shape[0])

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second of the stepping loop."""
        return float(self.times[-1]) / max(self.wall_time, 1e-12)

    @property
    def real_time_factor_cpu(self) -> float:
        """Simulated seconds per CPU second of the stepping loop."""
        return float(self.times[-1]) / max(self.cpu_time, 1e-12)

    def contacts_at(self, step: int) -> StepContacts:
        """The contacts recorded at ``step`` (negative indices count from the end)."""
        i = int(step) + (self.n_steps if int(step) < 0 else 0)
        if not 0 <= i < self.n_steps:
            raise ValueError(f"step {step} outside the recorded run (0..{self.n_steps - 1})")
        sel = torch.nonzero(self.contact_step == i).flatten()
        t = self.contact_table[sel]
        return StepContacts(
            links=[self.link_names.get(int(k), str(int(k))) for k in self.contact_link[sel]],
            points=t[:, 0:3], normals=t[:, 3:6], normal_forces=t[:, 7],
            friction_forces=t[:, [8, 12]],
            friction_directions=torch.stack([t[:, 9:12], t[:, 13:16]], dim=1),
            distances=t[:, 6])

    def contact_counts(self) -> Tensor:
        """(T,) int64 number of contact points at each step."""
        return torch.bincount(self.contact_step, minlength=self.n_steps)

    def total_normal_force(self) -> Tensor:
        """(T,) sum of the contact normal forces at each step, N."""
        out = torch.zeros(self.n_steps, dtype=torch.float64)
        return out.index_add_(0, self.contact_step, self.contact_table[:, 7])

    def total_contact_force(self) -> Tensor:
        """(T, 3) sum of the contact forces on the object at each step, world frame, N."""
        t = self.contact_table
        f = t[:, 7:8] * t[:, 3:6] + t[:, 8:9] * t[:, 9:12] + t[:, 12:13] * t[:, 13:16]
        out = torch.zeros(self.n_steps, 3, dtype=torch.float64)
        return out.index_add_(0, self.contact_step, f)

    def step_at(self, t: float) -> int:
        """Index of the last recorded step at or before time ``t`` (clamped to the run)."""
        i = int(torch.searchsorted(self.times, torch.tensor(float(t) + 1e-9,
                                                             dtype=self.times.dtype))) - 1
        return min(max(i, 0), self.n_steps - 1)

    def summary(self) -> dict:
        """Headline numbers (grasp type, drop, displacement, motion, analysis) as a dict of
        plain Python values; see :func:`experiments.scenes.analysis.summarize`."""
        from .analysis import summarize

        return summarize(self)


def interpolate_trajectory(t: Tensor, x: Tensor, times: Tensor) -> Tensor:
    """Piecewise-linear interpolation of ``x (T, D)`` sampled at increasing ``t (T,)`` onto
    ``times (N,)``, holding the end values outside ``[t_0, t_{T-1}]``.

    Returns:
        (N, D) interpolated values.
    """
    idx = torch.searchsorted(t, times, right=True).clamp(1, t.shape[0] - 1) if t.shape[0] > 1 \
        else torch.ones_like(times, dtype=torch.long)
    if t.shape[0] == 1:
        return x[:1].expand(times.shape[0], -1).clone()
    t0, t1 = t[idx - 1], t[idx]
    w = ((times - t0) / (t1 - t0)).clamp(0.0, 1.0)[:, None]
    return x[idx - 1] + w * (x[idx] - x[idx - 1])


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
        gravity: (3,) world gravity, m/s^2.
        time_step: simulation step, s (240 Hz default).
        max_force: motor force bound per joint (N m): a number for all joints, (Q,) per joint,
            or None for the URDF efforts.
        position_gain, velocity_gain: PyBullet position-control gains.
        breakaway: model the Barrett TorqueSwitch (module docstring); None: only for the
            Barrett hand.
        breakaway_error: joint lag (rad) that counts as blocked.
        solver_iterations: PyBullet constraint-solver iterations per step (at most).
        solver_residual: the solver stops early below this residual (PyBullet's default
            1e-7 buys no accuracy here: 1e-4 gives the same hold and ~20 % faster steps).
        object_noise: std (m) of a Gaussian perturbation of the object's initial position
            (0: none), drawn from ``seed``.
        seed: seed of the scene's ``torch.Generator`` (the only randomness; PyBullet DIRECT
            itself is deterministic for identical calls).
        spawn_tolerance: penetration (m) of the object into the hand at the first posture
            above which :meth:`run` refuses to start.
        movable_base: hold the hand's base by a stiff fixed constraint instead of welding it,
            so :meth:`run` can move it (``base_poses``: a wrist carried by an arm).
        base_force: force bound (N) of that constraint.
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
                 spinning_friction: float = 0.0,
                 gravity: Sequence[float] = (0.0, 0.0, -9.81), time_step: float = 1.0 / 240.0,
                 max_force: float | Sequence[float] | None = None, position_gain: float = 0.3,
                 velocity_gain: float = 1.0, breakaway: bool | None = None,
                 breakaway_error: float = 0.05, solver_iterations: int = 50,
                 solver_residual: float = 1e-4,
                 object_noise: float = 0.0, seed: int = 0, gui: bool = False,
                 spawn_tolerance: float = 1e-3, coupling: str = "follow",
                 movable_base: bool = False, base_force: float = 1e3) -> None:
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
            self.pb_hand = PyBulletHand(hand, self.client, base_position, base_orientation,
                                        use_fixed_base=not movable_base)
            self._forces = forces if forces is not None else list(self.pb_hand._efforts)
            self.base_pose = self.pb_hand.base_pose()
            for idx in self.pb_hand.link_indices.values():
                p.changeDynamics(self.pb_hand.body_id, idx, lateralFriction=1.0,
                                 spinningFriction=0.0, physicsClientId=self.client)
            pose_w = self.base_pose.to(obj.pose) @ obj.pose
            if self.object_noise > 0:
                pose_w = pose_w.clone()
                pose_w[:3, 3] += self.object_noise * torch.randn(
                    3, generator=self.generator, dtype=torch.float64).to(pose_w)
            self.object = obj
            self.object_world = obj.with_pose(pose_w)
            self.object_id = self.object_world.to_pybullet(self.client, mass=self.object_mass,
                                                           friction=self.friction,
                                                           spinning_friction=self.spinning_friction)
            self._initial_object = p.getBasePositionAndOrientation(
                self.object_id, physicsClientId=self.client)
            self.movable_base = bool(movable_base)
            self._base_force = check_positive(base_force, "base_force")
            self._initial_base = p.getBasePositionAndOrientation(
                self.pb_hand.body_id, physicsClientId=self.client)
            self._base_constraint = None
            if self.movable_base:
                # parent frame: the URDF root frame seen from the base's inertial frame
                inv_in = torch.linalg.inv(self.pb_hand._base_inertial)
                pos, orn = _matrix_to_pos_quat(self.base_pose)
                ppos, porn = _matrix_to_pos_quat(inv_in)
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
        child = {}
        for j, idx in enumerate(self.pb_hand.joint_indices):
            info = p.getJointInfo(self.pb_hand.body_id, idx, physicsClientId=self.client)
            child[j] = info[12].decode()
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
        teleported to posture ``q`` (Q,), within ``distance``."""
        self._check_open()
        q = as_tensor(q, "q", dtype=torch.float64)
        check_shape(q, "q", (self.hand.n_joints,), batch=False)
        p.resetBasePositionAndOrientation(self.object_id, *self._initial_object,
                                          physicsClientId=self.client)
        self.pb_hand.set_joint_positions(q, hold=False)
        p.performCollisionDetection(physicsClientId=self.client)
        return p.getClosestPoints(self.object_id, self.pb_hand.body_id, distance,
                                  physicsClientId=self.client)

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
        worst = min(pts, key=lambda c: c[8])
        normal = self.base_pose[:3, :3].mT @ torch.tensor(worst[7], dtype=torch.float64)
        return (max(0.0, -float(worst[8])), self._link_name.get(worst[4], str(worst[4])),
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
        for c in pts:
            f = self.hand.finger_of_link(self._link_name.get(c[4], ""))
            if f in out and -c[8] > out[f][0]:
                out[f] = (-float(c[8]), R @ torch.tensor(c[7], dtype=torch.float64))
        return out

    def _check_spawn(self, q0: Tensor) -> None:
        depth, link, _ = self.penetration(q0)
        if depth > self.spawn_tolerance:
            raise ValueError(
                f"object spawned in collision with the hand: it penetrates link {link!r} by "
                f"{depth * 1e3:.1f} mm at the trajectory's first posture (tolerance "
                f"{self.spawn_tolerance * 1e3:.1f} mm); start from a more open pre-shape or "
                "move the object")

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

    def set_state(self, q: Tensor, object_pose_world: Tensor, base_pose: Tensor | None = None
                  ) -> None:
        """Teleport the hand joints (Q,), the object (4, 4 world pose) and, for a movable
        base, the hand root (4, 4 world pose), zero velocities (used to replay recorded
        steps for rendering)."""
        from hand_models.objects import _quaternion_wxyz

        if base_pose is not None and self.movable_base:
            T = base_pose.to(torch.float64) @ self.pb_hand._base_inertial
            pos, orn = _matrix_to_pos_quat(T)
            p.resetBasePositionAndOrientation(self.pb_hand.body_id, pos, orn,
                                              physicsClientId=self.client)
        self.pb_hand.set_joint_positions(q, hold=False)
        w, x, y, z = _quaternion_wxyz(object_pose_world[:3, :3].to(torch.float64)).tolist()
        p.resetBasePositionAndOrientation(self.object_id, object_pose_world[:3, 3].tolist(),
                                          [x, y, z, w], physicsClientId=self.client)
        p.resetBaseVelocity(self.object_id, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)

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
            record: bool = True, commanded_motion: dict | None = None,
            snapshots: str | Path | None = None, gif: str | Path | None = None,
            camera: dict | None = None, gif_fps: float = 10.0,
            base_poses: Tensor | None = None) -> SceneResult:
        """Execute a trajectory and record every step.

        Args:
            t: (T,) increasing time stamps (s, from >= 0).
            q: (T, Q) joint trajectory (converted to actuators by least squares), or
            a: (T, A) actuator trajectory (keyword).
            duration: simulated time (default the last time stamp; the last command is held
                beyond it).
            phases: ``{name: (t_start, t_end)}`` for the record and the snapshots.
            release_time: when the support starts fading (None: no support).
            release_duration: how long it fades (s, >= 0).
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

        Returns:
            :class:`SceneResult`.

        Raises:
            ValueError: trajectory of the wrong length or joint count, non-increasing times,
                NaN, bad phases, or an object spawned in collision with the hand.
        """
        import time as _time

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
        release_duration = check_positive(release_duration, "release_duration", strict=False)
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
            quats = _matrices_to_quaternions(per_step[:, :3, :3])
            base_cmd = (per_step[:, :3, 3].tolist(), quats.tolist())
        if self.movable_base:
            p.resetBasePositionAndOrientation(self.pb_hand.body_id, *self._initial_base,
                                              physicsClientId=self.client)
            p.resetBaseVelocity(self.pb_hand.body_id, [0, 0, 0], [0, 0, 0],
                                physicsClientId=self.client)
            pos0, orn0 = _matrix_to_pos_quat(self.base_pose)
            p.changeConstraint(self._base_constraint, pos0, orn0, maxForce=self._base_force,
                               physicsClientId=self.client)
        # start: hand at the first posture, object back at its spawn pose
        p.resetBasePositionAndOrientation(self.object_id, *self._initial_object,
                                          physicsClientId=self.client)
        p.resetBaseVelocity(self.object_id, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        self._check_spawn(q_cmd[0])
        support = None
        if release_time is not None:
            pos, orn = self._initial_object
            support = p.createConstraint(self.object_id, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0],
                                         [0, 0, 0], pos, childFrameOrientation=orn,
                                         physicsClientId=self.client)
            support_force = 1e3 * self.object_mass * max(float(self.gravity.norm()), 1.0)
            p.changeConstraint(support, maxForce=support_force, physicsClientId=self.client)
        release_end = None if release_time is None else float(release_time) + release_duration

        body, cid, joints = self.pb_hand.body_id, self.client, self.pb_hand.joint_indices
        n_q, n_a = hand.n_joints, hand.n_actuators
        targets = q_cmd.tolist()
        a_list = a_cmd.tolist()
        forces, zeros = list(self._forces), [0.0] * n_q
        kp, kv = [self.position_gain] * n_q, [self.velocity_gain] * n_q
        groups = self._breakaway_groups
        group_link = [self.pb_hand.link_indices[g[3]] for g in groups]
        coupling = hand.coupling.tolist()
        offset = hand.coupling_offset.tolist()
        locked: dict[int, float] = {}  # group -> blocked master angle
        poses = np.empty((n_steps, 7))
        q_meas = np.empty((n_steps, n_q))
        q_tgt = np.empty((n_steps, n_q))
        broken = np.zeros((n_steps, n_a), dtype=bool)
        base_rec = np.empty((n_steps, 7)) if self.movable_base else None
        base_c, base_f = self._base_constraint, self._base_force
        rows: list = []
        row_step: list = []
        row_link: list = []
        last_raw: list = []
        obj_id = self.object_id
        start, cpu_start = _time.perf_counter(), _time.process_time()
        q_now = [s[0] for s in p.getJointStates(body, joints, physicsClientId=cid)]
        follow = self._followers if self.coupling_mode == "follow" else []
        group_of = {k: gi for gi, (k, *_rest) in enumerate(groups)}
        for i in range(n_steps):
            tgt = list(targets[i])
            if groups:
                touching = {c[4] for c in last_raw}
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
            p.setJointMotorControlArray(body, joints, p.POSITION_CONTROL, targetPositions=tgt,
                                        targetVelocities=zeros, forces=forces,
                                        positionGains=kp, velocityGains=kv,
                                        physicsClientId=cid)
            if support is not None:
                tc = i * dt
                if tc >= release_time:
                    frac = 0.0 if release_duration == 0 else \
                        max(0.0, 1.0 - (tc - release_time) / release_duration)
                    if frac <= 0.0:
                        p.removeConstraint(support, physicsClientId=cid)
                        support = None
                    else:
                        p.changeConstraint(support, maxForce=support_force * frac ** 3,
                                           physicsClientId=cid)
            if base_cmd is not None:
                p.changeConstraint(base_c, base_cmd[0][i], base_cmd[1][i], maxForce=base_f,
                                   physicsClientId=cid)
            p.stepSimulation(physicsClientId=cid)
            if base_rec is not None:
                bpos, born = p.getBasePositionAndOrientation(body, physicsClientId=cid)
                base_rec[i, :3], base_rec[i, 3:] = bpos, born
            pos, orn = p.getBasePositionAndOrientation(obj_id, physicsClientId=cid)
            poses[i, :3], poses[i, 3:] = pos, orn
            q_now = [s[0] for s in p.getJointStates(body, joints, physicsClientId=cid)]
            q_meas[i] = q_now
            q_tgt[i] = tgt
            if record or groups:
                last_raw = p.getContactPoints(bodyA=obj_id, bodyB=body, physicsClientId=cid)
                if record and last_raw:
                    rows.extend(_contact_rows(last_raw))
                    row_step.extend([i] * len(last_raw))
                    row_link.extend([c[4] for c in last_raw])
        wall = _time.perf_counter() - start
        cpu = _time.process_time() - cpu_start
        if support is not None:
            p.removeConstraint(support, physicsClientId=cid)

        pose_w = _poses_to_matrices(poses)
        base_traj = None
        if base_rec is not None:
            base_traj = _poses_to_matrices(base_rec) @ torch.linalg.inv(self.pb_hand._base_inertial)
            inv_base = torch.linalg.inv(base_traj)
        else:
            inv_base = torch.linalg.inv(self.base_pose)
        result = SceneResult(
            hand_name=hand.name, times=sim_t + dt, object_pose_world=pose_w,
            object_pose=inv_base @ pose_w, q=torch.as_tensor(q_meas),
            q_target=torch.as_tensor(q_tgt), a_command=a_cmd,
            contact_table=torch.tensor(rows, dtype=torch.float64).reshape(-1, 16),
            contact_step=torch.tensor(row_step, dtype=torch.int64),
            contact_link=torch.tensor(row_link, dtype=torch.int64),
            link_names=dict(self._link_name),
            broken_away=torch.as_tensor(broken), base_pose=self.base_pose.clone(),
            phases=phases, release_time=None if release_time is None else float(release_time),
            release_end=release_end, object_mass=self.object_mass, friction=self.friction,
            time_step=dt, hand=hand, wall_time=wall, cpu_time=cpu, commanded_motion=commanded_motion,
            base_poses=base_traj)
        result.info["gravity"] = self.gravity.clone()
        if snapshots is not None or gif is not None:
            from .media import render_gif, render_snapshots

            if snapshots is not None:
                result.snapshots = render_snapshots(self, result, snapshots, camera=camera)
            if gif is not None:
                result.gif = render_gif(self, result, gif, fps=gif_fps, camera=camera)
        return result


def _matrices_to_quaternions(R: Tensor) -> Tensor:
    """(..., 3, 3) rotations -> (..., 4) unit quaternions (x, y, z, w), w >= 0 (Shepperd)."""
    m = R
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = torch.stack([
        torch.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                     m[..., 1, 0] - m[..., 0, 1], 1 + tr], -1),
        torch.stack([1 + 2 * m[..., 0, 0] - tr, m[..., 0, 1] + m[..., 1, 0],
                     m[..., 0, 2] + m[..., 2, 0], m[..., 2, 1] - m[..., 1, 2]], -1),
        torch.stack([m[..., 0, 1] + m[..., 1, 0], 1 + 2 * m[..., 1, 1] - tr,
                     m[..., 1, 2] + m[..., 2, 1], m[..., 0, 2] - m[..., 2, 0]], -1),
        torch.stack([m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1],
                     1 + 2 * m[..., 2, 2] - tr, m[..., 1, 0] - m[..., 0, 1]], -1)], -2)
    k = torch.stack([tr, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1).argmax(-1)
    q = torch.take_along_dim(cands, k[..., None, None].expand(*k.shape, 1, 4), -2)[..., 0, :]
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., 3:] < 0, -q, q)


def _matrix_to_pos_quat(T: Tensor) -> tuple[list[float], list[float]]:
    return T[:3, 3].tolist(), _matrices_to_quaternions(T[:3, :3]).tolist()


def interpolate_poses(t: Tensor, poses: Tensor, times: Tensor) -> Tensor:
    """Interpolate (T, 4, 4) poses sampled at ``t`` onto ``times`` (N,): positions linearly,
    rotations along the geodesic between neighbours; ends held.

    Returns:
        (N, 4, 4) poses.
    """
    from experiments.motion import axis_angle_to_matrix

    from .analysis import rotation_vector

    if t.shape[0] == 1:
        return poses[:1].expand(times.shape[0], 4, 4).clone()
    idx = torch.searchsorted(t, times, right=True).clamp(1, t.shape[0] - 1)
    w = ((times - t[idx - 1]) / (t[idx] - t[idx - 1])).clamp(0.0, 1.0)
    P0, P1 = poses[idx - 1], poses[idx]
    rel = rotation_vector(P0[:, :3, :3].mT @ P1[:, :3, :3])
    out = torch.eye(4, dtype=poses.dtype).repeat(times.shape[0], 1, 1)
    out[:, :3, :3] = P0[:, :3, :3] @ axis_angle_to_matrix(w[:, None] * rel)
    out[:, :3, 3] = P0[:, :3, 3] + w[:, None] * (P1[:, :3, 3] - P0[:, :3, 3])
    return out


def _poses_to_matrices(poses: np.ndarray) -> Tensor:
    """(T, 7) positions + (x, y, z, w) quaternions -> (T, 4, 4) float64."""
    pos = torch.as_tensor(poses[:, :3])
    x, y, z, w = torch.as_tensor(poses[:, 3:]).unbind(-1)
    n = (x * x + y * y + z * z + w * w).sqrt()
    x, y, z, w = x / n, y / n, z / n, w / n
    rot = torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1).reshape(-1, 3, 3)
    out = torch.eye(4, dtype=torch.float64).repeat(poses.shape[0], 1, 1)
    out[:, :3, :3] = rot
    out[:, :3, 3] = pos
    return out
