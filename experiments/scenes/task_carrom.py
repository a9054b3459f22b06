"""Carrom (the paper's carrom task): a 15 g striker grasped, released at a target position
on a flat board and pushed by the fingers.

The scene: the hand's base is carried by a stiff constraint (``movable_base``, the "arm"),
the striker is a flat disc (a :class:`~hand_models.objects.Cylinder`, axis vertical) held
by a tripod, and the board is a static box built here from a PyBullet primitive, its top
``board_clearance`` below the hand's lowest collision shape over the grasping, releasing and
pushing postures (the Dexmart fingertips reach about 19 mm below the striker's rim, so the
striker falls that far when released). The run:

* **close / release / hold**: the grasp of :func:`experiments.scenes.tasks.grasp_trajectory`
  (the support fades, the hand alone holds the striker);
* **carry**: the wrist moves the striker (minimum jerk) by ``target`` in the board plane;
* **place**: the squeeze eases to the touching grasp (the striker slides down between the
  fingertips onto the board), then the contacts draw back ``release_retreat`` along their
  normals; the striker settles, and its position gives the *release error*;
* **prepare**: the fingers other than the thumb extend out of the way while the wrist rises
  by 25 mm, moves across until the thumb tip stands 15 mm behind the striker's rim on the
  push line (the thumb's grasp normal, horizontal) and comes down until the hand's lowest
  point is ``board_clearance`` above the board;
* **push**: the wrist moves the thumb ``15 mm + push_distance`` along the push line (minimum
  jerk over ``t_push``): the thumb pushes the striker, which slides on once it decelerates;
* **coast**: the command is held while the striker slides on the board.

The striker's resting place is only known once it has settled, so a first run stops after
the settle and the full run (identical up to there: PyBullet DIRECT is deterministic) aims
the push at the place the first one found, as a player looks before striking.

Criteria (measured on the recorded run): ``release_error``, the horizontal distance of the
settled striker from the target (m); ``released``, no hand contact on the striker at the end
of the settle; ``striker_speed``, the striker's horizontal speed at the first step after its
last contact with the hand (m/s); ``peak_push_force`` and ``mean_push_force``, the largest
and the mean (over the steps with contact) horizontal magnitude of the summed force the hand
applies to the striker during the push (N; the paper reports 1.25 N); ``push_contact_time``
(s, steps with contact) and ``slide_distance``, how far the striker moves from the
separation to the end of the run (m). Thresholds: ``release_error <= max_release_error``
(5 mm), ``released``, ``striker_speed >= min_speed`` (0.1 m/s).

Measured (Dexmart, defaults, seed 0; the striker 40 mm across, 12 mm thick, 15 g): the
task succeeds: release error 4.2 mm (the striker tilts by up to 60 deg between the thumb and
the middle finger while they open and lands 4 mm off; without rolling friction it then
wobbles on its rim, tilted 5 deg, like Euler's disk), separation speed 0.26 m/s, peak
pushing force 0.47 N and mean 0.055 N over 0.14 s of contact (the paper reports 1.25 N);
it then slides 24 mm (``v^2 / (2 mu g)`` with ``mu = 0.15`` predicts 24 mm). The release is
sensitive to the striker and the release posture, because a three-finger grasp on the rim
of a thin disc lets it pivot about the thumb-middle line: other targets (0.02, 0.02),
(0.03, 0), (0, 0.03) give 2.4-4.6 mm, but the grasp planned from seed 8 keeps the striker
wedged between two fingers after the opening (``released`` False, 13 mm), a 10 mm thick
striker tilts 30 deg in the grip during the carry and lands 23-27 mm off, a 16 mm one
9.9 mm off (peak force 1.20 N), and a release retreat of 8 mm instead of 15 mm leaves
the 12 mm striker wedged (10 mm).

Convention:
    World frame z up; the hand starts palm down (identity base orientation), so its root
    frame and the world differ by a translation. Positions in metres, forces in newtons,
    times in seconds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import pybullet as p
import torch
from torch import Tensor

from hand_models.objects import Cylinder

from ..motion import minimum_jerk
from .runner import Scene, SceneResult
from .tasks import (ExecutableGrasp, TaskOutcome, judge_criteria, grasp_trajectory, plan_executable_grasp,
                    pre_shape_candidates)

__all__ = ["carrom_task", "push_forces", "PAPER_PUSH_FORCE"]

#: The pushing force the paper reports for its carrom task, N.
PAPER_PUSH_FORCE = 1.25


def push_forces(result: SceneResult, start: int, end: int) -> Tensor:
    """(end - start, 3) the summed force the hand applies to the object at each recorded step
    in ``[start, end)`` (world frame, N; zero where nothing touches).

    Each contact contributes ``f_n n + f_1 d_1 + f_2 d_2`` (see
    :attr:`experiments.scenes.runner.StepContacts.forces`)."""
    if not 0 <= start <= end <= result.n_steps:
        raise ValueError(f"steps [{start}, {end}) outside the recorded run (0..{result.n_steps})")
    tab = result.contact_table
    f = tab[:, 7:8] * tab[:, 3:6] + tab[:, 8:9] * tab[:, 9:12] + tab[:, 12:13] * tab[:, 13:16]
    out = torch.zeros(result.n_steps, 3, dtype=tab.dtype)
    out.index_add_(0, result.contact_step, f)
    return out[start:end]


def _board(client: int, top: float, center: Sequence[float], half: float, friction: float
           ) -> int:
    """A static square board (a box 10 mm thick) whose top face lies at height ``top``."""
    ext = [half, half, 0.005]
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=ext, physicsClientId=client)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=ext, rgbaColor=[0.85, 0.7, 0.45, 1.0],
                              physicsClientId=client)
    body = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col,
                             baseVisualShapeIndex=vis,
                             basePosition=[float(center[0]), float(center[1]), top - 0.005],
                             physicsClientId=client)
    p.changeDynamics(body, -1, lateralFriction=float(friction), physicsClientId=client)
    return body


#: Height (m) the wrist rises to carry the thumb over the striker before the push, and the
#: distance (m) of the thumb tip's centre behind the striker's rim where the push starts.
_HOVER, _STANDOFF = 0.025, 0.015

def _lowest(client: int, pbh, q: Tensor) -> float:
    """Lowest world height of the hand's collision shapes (their AABBs) at posture ``q``
    (teleports the hand there)."""
    pbh.set_joint_positions(q, hold=False)
    return min(p.getAABB(pbh.body_id, i, physicsClientId=client)[0][2]
               for i in pbh.link_indices.values())


def _release_path(a_grip: Tensor, a_touch: Tensor, a_pre: Tensor, s: Tensor) -> Tensor:
    """(K, A) the opening: the squeeze eases to the touching grasp over the first half of the
    profile ``s`` (K,), so the striker slides down between the fingertips, then the fingers
    draw back to the release posture."""
    first = (2 * s).clamp(max=1.0)[:, None]
    second = (2 * s - 1).clamp(min=0.0)[:, None]
    return a_grip + first * (a_touch - a_grip) + second * (a_pre - a_touch)


def _positive(x, name: str) -> float:
    v = float(x)
    if not v > 0 or v != v or v == float("inf"):
        raise ValueError(f"`{name}` must be finite and > 0, got {x!r}")
    return v


def carrom_task(hand="dexmart", *, seed: int = 0, snapshots: str | Path | None = None,
                gif: str | Path | None = None, striker_radius: float = 0.02,
                striker_height: float = 0.012, striker_mass: float = 0.015,
                target: Sequence[float] = (0.03, 0.02), board_clearance: float = 0.0015,
                push_distance: float = 0.06, t_push: float = 0.35,
                board_friction: float = 0.15, friction: float = 1.0, max_force: float = 0.3,
                release_retreat: float = 0.015, t_open: float = 1.0, t_carry: float = 1.0,
                settle: float = 0.4, t_coast: float = 0.8,
                plan: ExecutableGrasp | None = None, max_release_error: float = 0.005,
                min_speed: float = 0.1, camera: dict | None = None) -> TaskOutcome:
    """Grasp a striker, release it at ``target`` on a board and push it with the thumb
    (module docstring).

    Args:
        hand: hand name or ``Hand``.
        seed: planning seeds ``seed .. seed + 7`` and the scene's seed.
        snapshots, gif, camera: images (see :meth:`experiments.scenes.runner.Scene.run`;
            the default camera looks down on the board).
        striker_radius, striker_height, striker_mass: the disc (m, m, kg; 15 g default).
        target: (2,) release position on the board relative to where the striker is grasped,
            world x, y (m).
        board_clearance: gap between the hand's lowest collision shape and the board (m).
        release_retreat: how far the contacts draw back along their normals to release (m).
        t_open: duration of the opening (s).
        push_distance, t_push: the push stroke beyond the thumb tip's centre meeting the
            striker's rim (m) and the push's duration (s).
        board_friction, friction: lateral friction of the board and of the hand and striker
            (PyBullet multiplies the two bodies' coefficients).
        max_force: motor force bound (see :class:`~experiments.scenes.runner.Scene`).
        t_carry, settle, t_coast: durations of the carry, of the settle after opening and of
            the final coast (s).
        plan: a ready :class:`~experiments.scenes.tasks.ExecutableGrasp` of the striker.
        max_release_error, min_speed: the thresholds (m, m/s).

    Returns:
        :class:`~experiments.scenes.tasks.TaskOutcome` with the criteria of the module
        docstring; ``result.info`` holds ``"plan"``, ``"target_world"`` (2,), ``"aim"`` (2,)
        and ``"aim_error"`` (m, the full run's settled place against the first run's),
        ``"push_direction"`` (3,), ``"push_start"`` (2,), ``"push_stroke"``, ``"board_top"``,
        ``"release_height"`` (the striker's drop), ``"thumb_height"``, ``"settle_step"``,
        ``"first_push_step"``, ``"separation_step"``, ``"push_force"`` (steps, 3) and
        ``"paper_push_force"``.

    Raises:
        ValueError: a non-positive size, mass, duration or distance, a negative friction,
            a target not of shape (2,), or no executable grasp of the striker.
    """
    from hand_models.hand import load_hand

    for name, v in [("striker_radius", striker_radius), ("striker_height", striker_height),
                    ("striker_mass", striker_mass), ("board_clearance", board_clearance),
                    ("push_distance", push_distance), ("t_push", t_push),
                    ("t_carry", t_carry), ("release_retreat", release_retreat),
                    ("t_open", t_open), ("settle", settle), ("t_coast", t_coast),
                    ("max_force", max_force), ("max_release_error", max_release_error)]:
        _positive(v, name)
    for name, v in [("board_friction", board_friction),
                    ("friction", friction), ("min_speed", min_speed)]:
        if not float(v) >= 0:
            raise ValueError(f"`{name}` must be >= 0, got {v!r}")
    tgt = torch.as_tensor(target, dtype=torch.float64)
    if tgt.shape != (2,) or not bool(torch.isfinite(tgt).all()):
        raise ValueError(f"`target` expected a finite shape (2,), got {tuple(tgt.shape)}")
    if isinstance(hand, (str, Path)):
        hand = load_hand(hand)
    disc = Cylinder(float(striker_radius), float(striker_height))

    def make_scene(o):
        return Scene(hand, o, object_mass=float(striker_mass), friction=float(friction),
                     max_force=float(max_force), movable_base=True, seed=int(seed))

    if plan is None:
        plan = plan_executable_grasp(hand, disc, "tripodal", make_scene,
                                     seeds=range(int(seed), int(seed) + 8))
    grasp = plan.grasp
    base = grasp_trajectory(hand, grasp, pre_shape=plan.pre_shape, a_grasp=plan.a_grasp,
                            t_hold=0.3)
    dt = base.t.dtype
    a_grip = base.a[-1]
    # release: the contacts drawn back `release_retreat` along their normals (fingertip IK)
    a_pre = pre_shape_candidates(hand, grasp, retreats=(float(release_retreat),),
                                 fractions=())[0].to(dt)
    # the fingers opposing the thumb open fully for the push; the thumb keeps its pre-shape
    a_open = hand.clamp_actuators(torch.zeros(hand.n_actuators, dtype=dt))
    a_push = a_pre.clone()
    for k, name in enumerate(hand.actuator_names):
        if not name.startswith(grasp.fingers[0]):
            a_push[k] = a_open[k]
    n_c, n_o, n_p, n_s = 21, 11, 31, 21
    t0 = base.duration
    s_c = minimum_jerk(torch.linspace(0.0, 1.0, n_c, dtype=dt)[1:])
    s_o = minimum_jerk(torch.linspace(0.0, 1.0, n_o, dtype=dt)[1:])
    s_3 = minimum_jerk(torch.linspace(0.0, 1.0, (n_p - 1) // 3 + 1, dtype=dt)[1:])
    s_s = minimum_jerk(torch.linspace(0.0, 1.0, n_s, dtype=dt)[1:])
    t_open, t_prep = float(t_open), 0.9
    t_carry_end = t0 + t_carry
    t_open_end = t_carry_end + t_open
    t_settle_end = t_open_end + settle
    t_prep_end = t_settle_end + t_prep
    t_push_end = t_prep_end + t_push
    end = t_push_end + t_coast
    times = [base.t,
             t0 + torch.linspace(0.0, 1.0, n_c, dtype=dt)[1:] * t_carry,
             t_carry_end + torch.linspace(0.0, 1.0, n_o, dtype=dt)[1:] * t_open,
             torch.tensor([t_settle_end], dtype=dt),
             t_settle_end + torch.linspace(0.0, 1.0, n_p, dtype=dt)[1:] * t_prep,
             t_prep_end + torch.linspace(0.0, 1.0, n_s, dtype=dt)[1:] * t_push,
             torch.tensor([end], dtype=dt)]
    acts = [base.a, a_grip.expand(n_c - 1, -1),
            _release_path(a_grip, grasp.a.to(dt), a_pre, s_o), a_pre[None],
            a_pre + s_3[:, None] * (a_push - a_pre), a_push.expand(2 * len(s_3), -1),
            a_push.expand(n_s - 1, -1), a_push[None]]
    t = torch.cat(times)
    base_dt = 1.0 / 240.0
    a = torch.cat(acts)
    phases = dict(base.phases)
    phases.update({"carry": (t0, t_carry_end), "place": (t_carry_end, t_settle_end),
                   "prepare": (t_settle_end, t_prep_end), "push": (t_prep_end, t_push_end),
                   "coast": (t_push_end, end)})

    def simulate(aim: Tensor | None, duration: float | None, images: bool):
        """One run; the push aims the thumb at ``aim`` (2,) (None: at the target)."""
        with make_scene(grasp.object) as scene:
            B0 = scene.base_pose
            c0 = (B0 @ grasp.object.pose)[:3, 3]
            target_world = c0[:2] + tgt
            # the board lies just below the hand's lowest collision shape over the run's
            # postures: the fingertips reach below the striker's rim, so it falls the rest
            cid, pbh = scene.client, scene.pb_hand
            low = min(_lowest(cid, pbh, hand.joints_from_actuators(x))
                      for x in (a_grip, a_pre))
            low_push = _lowest(cid, pbh, hand.joints_from_actuators(a_push))
            top = min(low, low_push) - float(board_clearance)
            carry = torch.cat([tgt, tgt.new_zeros(1)])
            # the thumb tip in the pushing posture, after the carry
            pbh.set_joint_positions(hand.joints_from_actuators(a_push), hold=False)
            tip_link = pbh.link_indices[grasp.links[0]]
            tip = torch.tensor(p.getLinkState(pbh.body_id, tip_link, physicsClientId=cid)[4],
                               dtype=dt) + carry
            goal = target_world if aim is None else aim
            # prepare: up by `hover`, across until the thumb tip stands `standoff` behind
            # the striker's rim on the push line, down; push along the thumb's normal
            n_th = B0[:3, :3] @ grasp.normals[0].to(dt)
            n_th = torch.cat([n_th[:2], n_th.new_zeros(1)])
            n_th = n_th / n_th.norm()
            start = goal - (float(striker_radius) + _STANDOFF) * n_th[:2]
            shift = torch.cat([start - tip[:2], tip.new_zeros(1)])
            up = tip.new_tensor([0.0, 0.0, _HOVER])
            stroke = _STANDOFF + float(push_distance)
            # and down until the pushing posture's lowest point is `board_clearance` above
            # the board (the thumb tip, opened, is higher than the grasping fingertips)
            ready = carry + shift - tip.new_tensor([0.0, 0.0, low_push - (top + float(
                board_clearance))])
            up_end = ready + up
            off = torch.cat([torch.zeros(base.t.shape[0], 3, dtype=dt), s_c[:, None] * carry,
                             carry.expand(n_o - 1 + 1, -1), carry + s_3[:, None] * up,
                             carry + up + s_3[:, None] * (up_end - carry - up),
                             up_end - s_3[:, None] * up,
                             ready + s_s[:, None] * stroke * n_th, (ready + stroke * n_th)[None]])
            base_poses = B0.expand(t.shape[0], 4, 4).clone()
            base_poses[:, :3, 3] += off
            _board(cid, top, c0[:2].tolist(), 0.2, board_friction)
            cam = {"target": [float(target_world[0]), float(target_world[1]), top],
                   "distance": 0.35, "yaw": 200.0, "pitch": -35.0}
            cam.update(camera or {})
            result = scene.run(t, a=a, phases=phases, release_time=base.release_time,
                               release_duration=base.release_duration, base_poses=base_poses,
                               duration=duration, snapshots=snapshots if images else None,
                               gif=gif if images else None, camera=cam)
        extras = {"target_world": target_world, "push_direction": n_th, "board_top": top,
                  "release_height": float(c0[2]) - 0.5 * float(striker_height) - top,
                  "thumb_height": float(tip[2] + ready[2] - carry[2]) - top,
                  "push_stroke": stroke,
                  "push_start": start}
        return result, extras

    # a first run up to the settle finds where the striker lies (the simulation is
    # deterministic, so the full run repeats it), the full run aims the push there
    first, _ = simulate(None, t_settle_end + 0.5 * base_dt, False)
    aim = first.object_pose_world[first.step_at(t_settle_end), :2, 3]
    result, extras = simulate(aim, None, True)
    target_world = extras["target_world"]
    criteria, info = _measure(result, target_world, t_settle_end, t_prep_end)
    thresholds = {"release_error": ("<=", float(max_release_error)), "released": ("==", True),
                  "striker_speed": (">=", float(min_speed))}
    result.info.update(info)
    result.info.update(extras)
    result.info.update({"plan": plan, "aim": aim, "paper_push_force": PAPER_PUSH_FORCE,
                        "aim_error": float((result.object_pose_world[info["settle_step"], :2, 3]
                                            - aim).norm())})
    return TaskOutcome("carrom", result, criteria, thresholds, judge_criteria(criteria, thresholds))


def _measure(result: SceneResult, target_world: Tensor, t_settle_end: float,
             t_prep_end: float) -> tuple[dict, dict]:
    """The criteria of the module docstring from a recorded run."""
    dt = float(result.time_step)
    xy = result.object_pose_world[:, :2, 3]
    i_set = result.step_at(t_settle_end)
    counts = result.contact_counts()
    release_error = float((xy[i_set] - target_world).norm())
    i0 = result.step_at(t_prep_end)
    touching = torch.nonzero(counts[i0:] > 0).flatten() + i0
    info: dict = {"settle_step": i_set}
    if touching.numel() == 0:  # the thumb never reached the striker
        info.update({"separation_step": None, "push_force": torch.zeros(0, 3)})
        return ({"release_error": release_error, "released": bool(counts[i_set] == 0),
                 "striker_speed": 0.0, "peak_push_force": 0.0, "mean_push_force": 0.0,
                 "push_contact_time": 0.0, "slide_distance": 0.0}, info)
    first, last = int(touching[0]), int(touching[-1])
    sep = min(last + 1, result.n_steps - 1)
    speed = float((xy[sep] - xy[sep - 1]).norm()) / dt
    f = push_forces(result, first, last + 1)
    horiz = f[:, :2].norm(dim=-1)
    on = counts[first:last + 1] > 0
    slide = float((xy[-1] - xy[sep]).norm())
    info.update({"separation_step": sep, "push_force": f, "first_push_step": first})
    return ({"release_error": release_error, "released": bool(counts[i_set] == 0),
             "striker_speed": speed, "peak_push_force": float(horiz.max()),
             "mean_push_force": float(horiz[on].mean()),
             "push_contact_time": float(on.sum()) * dt, "slide_distance": slide}, info)
