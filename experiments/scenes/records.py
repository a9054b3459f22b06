"""What a scene run records: the per-step contacts, the extra bodies, and
:class:`SceneResult`.

Convention:
    World frame z up. Contact points and normals are stored in the world frame; normals
    point **into** the body they touch, and a contact's force is the force the hand applies
    to it. Poses are (T, 4, 4): ``*_world`` in the world frame, the others in the hand root
    frame of the same step.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

__all__ = ["StepContacts", "SceneResult", "BodyRecord", "CONTACT_COLUMNS", "contact_rows"]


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


def contact_rows(raw: list) -> list[list[float]]:
    """PyBullet contact tuples (object = body A, hand = body B) -> table rows.

    ``contactNormalOnB`` points from the hand (B) towards the object (A), i.e. into the object.
    The friction force on the object is minus PyBullet's ``lateralFriction1/2`` along
    ``lateralFrictionDir1/2``: with that sign the mean contact force on a held object
    balances its weight, with the other it does not (the equilibrium test)."""
    return [[*c[5], *c[7], c[8], c[9], -c[10], *c[11], -c[12], *c[13]] for c in raw]


@dataclass
class BodyRecord:
    """What a run records of one extra body (:meth:`Scene.add_body`).

    Attributes:
        name: the body's name.
        pose_world: (T, 4, 4) world poses.  pose: (T, 4, 4) poses in the hand root frame.
        contact_table: (N, 16) its contacts with the hand, :data:`CONTACT_COLUMNS`.
        contact_step, contact_link: (N,) int64 step and hand link index of each row.
        joints: (T, J) values of its recorded joints (None when none were asked for).
        mass: kg (the base link's).
        release_time, release_end: its support's fade (None: it had no support).
        touching_object: (T,) bool, whether it touches the scene's object at each step.
    """

    name: str
    pose_world: Tensor
    pose: Tensor
    contact_table: Tensor
    contact_step: Tensor
    contact_link: Tensor
    joints: Tensor | None
    mass: float
    release_time: float | None
    release_end: float | None
    touching_object: Tensor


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
        object_joints: (T, J) the object's own joint values when it is an articulated body
            (:meth:`Scene.build_object` set ``object_joints``), else None.
        bodies: ``{name: BodyRecord}`` of the extra bodies (:meth:`Scene.add_body`).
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
    object_joints: Tensor | None = None
    bodies: dict[str, BodyRecord] = field(default_factory=dict)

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

    def as_seen_from(self, name: str) -> SceneResult:
        """The same run with the extra body ``name`` in the place of the object: its poses,
        contacts, mass and support, so every analysis of the object (drop, displacement,
        grasp type, :meth:`summary`) applies to it. ``bodies`` then holds the others and the
        object (under ``"object"``)."""
        if name not in self.bodies:
            raise ValueError(f"no extra body {name!r} in this run (bodies: {sorted(self.bodies)})")
        b = self.bodies[name]
        others = {k: v for k, v in self.bodies.items() if k != name}
        others["object"] = BodyRecord(
            name="object", pose_world=self.object_pose_world, pose=self.object_pose,
            contact_table=self.contact_table, contact_step=self.contact_step,
            contact_link=self.contact_link, joints=self.object_joints,
            mass=self.object_mass, release_time=self.release_time,
            release_end=self.release_end, touching_object=b.touching_object)
        out = dataclasses.replace(
            self, object_pose_world=b.pose_world, object_pose=b.pose,
            contact_table=b.contact_table, contact_step=b.contact_step,
            contact_link=b.contact_link, object_mass=b.mass, release_time=b.release_time,
            release_end=b.release_end, object_joints=b.joints, bodies=others,
            snapshots=dict(self.snapshots), info={"seen_from": name}, commanded_motion=None)
        return out

    def summary(self) -> dict:
        """Headline numbers (grasp type, drop, displacement, motion, analysis) as a dict of
        plain Python values; see :func:`experiments.scenes.analysis.summarize`."""
        from .analysis import summarize

        return summarize(self)
