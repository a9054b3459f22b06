"""Carrom (the paper's carrom task): a 15 g striker grasped, released at a target position
on a flat board and pushed by the fingers.

The scene: the hand's base is carried by a stiff constraint (``movable_base``, the "arm"),
the striker is a flat disc (a :class:`~hand_models.objects.Cylinder`, axis vertical) held
by a tripod, the board a static 0.8 m square box whose top lies ``board_clearance`` below the
fingers' lowest point over the grip and the opening (measured exactly, by closest points to
a probe slab: collision AABBs of tilted links overstate it by millimetres). The Dexmart's
fingers curl 8-25 mm below the striker's bottom around a 40 mm disc, so the striker cannot
be set down while held: it is let go and drops that far. The run:

* **close / release / hold**: the grasp of :func:`experiments.scenes.tasks.grasp_trajectory`
  (the support fades, the hand alone holds the striker);
* **carry**: the wrist moves the striker (minimum jerk) to above the target;
* **place**: the fingers *ease off* (``t_open - t_snap``): every touching point draws back
  along its finger's contact normal until all fingers have let go together (a fingertip IK
  solve; a finger held by a joint limit takes the grid move that slides least along the
  rim), then *snap open* (``t_snap``) to the release posture, which leaves
  ``release_clearance`` between every grasping finger and the striker where it was held and
  24 mm below (its fall path), so it falls free; the wrist rises, the striker settles, and
  its position gives the *release error*;
* **prepare**: the fingers other than the thumb extend out of the way while the wrist moves
  across, then comes down until the thumb's fingertip stands 15 mm behind the striker's rim
  and the thumb's lowest point is ``board_clearance`` above the board;
* **push**: the wrist moves the thumb ``15 mm + push_distance`` along the push line (minimum
  jerk over ``t_push``, peak speed ``push_speed``): the thumb pushes the striker, which
  slides on once the thumb decelerates faster than board friction can;
* **coast**: the command is held while the striker slides on the board.

Three pieces make the release reliable (each measured below):

* **a rim grasp**: the first executable tripod among the planning seeds
  ``seed .. seed + 23`` whose every finger touches the rim (its contact normal, PyBullet's,
  within 60 deg of horizontal); a finger under a face carries the striker like a tray and
  drags it when it withdraws;
* **a look before letting go**: a first run carries the striker by ``target`` with the grip
  held; the striker has settled 2-5 mm off in the grip, and the recorded run carries by
  ``target`` minus that offset (``correct_carry``) and plans the opening against the pose
  measured there (PyBullet DIRECT is deterministic, so that pose is the recorded one);
* **a clean opening**: let go along the contact normals, all at once, then snap clear of
  the fall path (a straight blend in actuator space pressed the striker first and dragged
  it 17 mm, a retreat along the planned normals left the middle finger, at its abduction
  limit, under the rim).

A second run stops after the settle and the recorded run (identical up to there) aims the
push at the place the striker lies, as a player looks before striking. The pushing posture
is searched too (a grid over the thumb's actuators): the thumb pointing at least 30 deg
forward of straight down with its fingertip nearly its lowest point, so the rounded tip
meets the rim; the push goes where it
points (the thumb's grasp contact drawn back 15 mm met the rim's top edge and pressed the
striker into the board, 1.7 N down, pinning it at 0.3 m/s).

Criteria (measured on the recorded run): ``release_error``, the horizontal distance of the
settled striker from the target (m); ``released``, no hand contact on the striker at the end
of the settle; ``striker_speed``, the striker's horizontal speed at the first step after its
last contact with the hand (m/s); ``peak_push_force`` and ``mean_push_force``, the largest
and the mean (over the steps with contact) horizontal magnitude of the summed force the hand
applies to the striker during the push (N; the paper reports 1.25 N); ``push_contact_time``
(s, steps with contact) and ``slide_distance``, how far the striker moves from the
separation to the end of the run (m). Thresholds: ``release_error <= max_release_error``
(5 mm), ``released``, ``striker_speed >= min_speed`` (0.1 m/s).

Measured (Dexmart, defaults: seed 0, striker 40 mm across, 12 mm thick, 15 g, target
(0.03, 0.02) m, friction 1 with the hand and 0.15 with the board, soft fingers 2 mm): the
task succeeds: the striker sits 3.1 mm off in the grip after the blind carry, drops 15.8 mm
and lands 0.1 mm from the target; separation speed 0.31 m/s (0.40 m/s commanded), peak
pushing force 0.50 N, mean 0.045 N over 0.18 s of contact; it then slides 33.0 mm
(``v^2 / (2 mu g)`` predicts 32.7 mm). Sweep (one setting changed each; the planning seed
found, release error in mm, separation speed in m/s); the landing scatters by about a
millimetre with any change (a 0.4 m instead of 0.8 m board moved the default to 0.9 mm):

=============================  =====  =====  =====  ====================================
setting                        plan   error  speed  note
=============================  =====  =====  =====  ====================================
defaults                       0      0.1    0.31
target (0, 0.03)               0      0.4    0.32
target (0.03, 0)               0      0.2    0.31
target (-0.02, 0.02)           0      0.3    0.28
target (0.02, -0.02)           0      0.3    0.29
target (0.04, 0.04)            0      0.7    0.32
seed 1                         1      1.8    0.31   held 4.3 mm off
seed 2                         12     1.5    0.30   seeds 2-11: trays or no grasp
striker 10 mm                  0      3.7    0.26   tilted 15 deg in the grip
striker 10 mm, seed 1          1      0.8    0.27
striker 14 mm                  0      1.1    0.31
striker 14 mm, seed 1          23     1.6    0.31   seeds 1-22: trays or no grasp
striker 16 mm                  15     0.7    0.33   seeds 0-14: trays or no grasp
correct_carry=False            0      3.2    0.31   the held offset stays
correct_carry=False, seed 1    1      5.9    0.31   fails
correct_carry=False, seed 2    12     5.5    0.32   fails
spinning_friction 4 mm         0      0.1    0.31
spinning_friction 0            12     38.5   0.06   fails: slips 15 mm in the grip
friction 1.5                   0      0.1    0.24
friction 0.7                   0      9.0    0.33   fails: slides down the middle finger
friction 0.5                   0      8.6    0.35   fails: slips out during the carry
release_clearance 5 mm         0      1.4    0.33
t_snap 0.1 s                   0      1.6    0.32
=============================  =====  =====  =====  ====================================

So the release holds over targets, planning seeds and strikers 10-16 mm at the default
frictions, and fails where the grip itself fails (hard fingers, friction 0.7 or less:
two-finger grips that let the striker slide or tilt before it is let go) or without the
look (the 3-6 mm the striker settles in the grip). Rim grasps are rarer for thick strikers:
among seeds 0-23 they are seeds 0, 1, 8, 9, 12, 14, 23 (10 mm), 0, 1, 12, 19, 23 (12 mm),
0, 23 (14 mm) and 15 (16 mm); every rejected seed costs its planning trial (up to ~30 s).

**The push force.** Impulse-momentum over the contact time ``T``: the thumb's impulse along
the push line equals ``m v + mu_b int N dt``, the striker's momentum at separation plus
the board's friction impulse while it slides (``N = m g - F_z``, its weight less the
thumb's vertical force); on the recorded runs the two sides agree within 1 %. The mean
force is that impulse over ``T``: at the default push ``m v = 4.7 mN s`` and the friction
impulse 3.4 mN s over ``T = 0.18 s`` give 0.045 N. The striker rides with the thumb from
contact to past mid-stroke, ``T ~ 0.057 m / v`` over the sweep, so the mean force grows
roughly as ``m v^2 / 0.057 m + mu_b m g``; the peak is the thumb's impact on the resting
striker,
``~m v`` spread over a few 4 ms steps, so it grows about linearly with ``v`` and depends on
the time step. The paper's 1.25 N, read as the mean force of a push at this separation
speed (0.31 m/s), implies a contact of ``m v / (1.25 N - mu_b m g) = 3.8 ms``: an impact,
one simulation step, not a push; with this stroke a mean of 1.25 N needs ``v ~ 2 m/s``
(``push_speed`` 3.2 m/s), and a peak of 1.25 N ``v ~ 0.7 m/s`` (``push_speed`` 0.8 m/s).
Sweep of ``push_speed`` on the default grasp (speed at separation, peak and mean force,
contact time, impulse over ``m v + mu_b N T``):

===========  =======  ======  ======  ======  =======  =================================
push_speed   t_push   speed   peak    mean    T        impulse / (m v + friction)
(m/s)        (s)      (m/s)   (N)     (N)     (s)
===========  =======  ======  ======  ======  =======  =================================
0.2          0.70     0       0.26    0.010   1.36     no separation (see below)
0.3          0.47     0.15    0.38    0.030   0.29     0.994
0.40         0.35     0.31    0.50    0.045   0.18     1.006 (defaults)
0.6          0.23     0.53    0.57    0.091   0.11     1.004
0.8          0.18     0.72    1.21    0.157   0.079    1.000
1.2          0.12     1.02    1.82    0.287   0.058    1.000
1.6          0.088    1.27    2.11    0.443   0.046    1.001
2.4          0.059    1.69    3.93    0.797   0.033    1.001
3.2          0.044    1.97    5.04    1.232   0.025    1.000
===========  =======  ======  ======  ======  =======  =================================

Below ``push_speed`` ~0.26 m/s the stroke's deceleration (``5.77 stroke / t_push^2``) stays
under the board's ``mu_b g = 1.47 m/s^2``: the striker never outruns the thumb and stops
with it (a push that places, not a shot). Fast shots slide far (``v^2 / (2 mu g)`` is 1.3 m at
1.97 m/s: the board is 0.8 m across, so ``slide_distance`` then includes leaving it).

Convention:
    World frame z up; the hand starts palm down (identity base orientation), so its root
    frame and the world differ by a translation. Positions in metres, forces in newtons,
    times in seconds.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import pybullet as p
import torch
from torch import Tensor

from hand_models.objects import Cube, Cylinder

from ..motion import minimum_jerk
from .runner import Scene, SceneResult
from .tasks import (ExecutableGrasp, TaskOutcome, contact_ik, grasp_trajectory, judge_criteria,
                    plan_executable_grasp)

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


#: Distance (m) of the thumb tip's centre behind the striker's rim where the push starts.
_STANDOFF = 0.015
#: Squeeze of the planned grasp (m), the default push duration (s), the preparation's
#: duration (s) and the minimum-jerk profile's peak speed over its mean speed.
_SQUEEZE, _T_PUSH, _T_PREP, _PEAK = 0.002, 0.35, 0.6, 1.875
#: Probe depths (m) below the held striker at which its fall path is checked, the steps
#: (fractions of each actuator's range) of the release posture's search grid, and the
#: fractions of the opening at which it must not press the striker.
_FALL_PROBES = (0.0, 0.008, 0.016, 0.024)
_GRID_STEPS = (-0.3, -0.15, 0.0, 0.15, 0.3)
_PATH_CHECKS = (0.33, 0.67)
#: The gap (m) every finger opens when it lets go of the striker.
_LET_GO = 5e-4
#: Actuator steps (rad) of the let-go search for a finger a joint limit keeps from
#: drawing back along its contact normal.
_LET_GO_STEPS = (-0.12, -0.06, -0.03, 0.0, 0.03, 0.06, 0.12)
#: Planning seeds tried, and the largest tilt (deg) from horizontal of a grasping finger's
#: contact normal (more: the finger is under the striker's face).
_N_SEEDS, _MAX_TRAY = 24, 60.0
#: Depth (m) below the hand's root of the slab that measures the fingers' lowest points.
_FLOOR = 0.2
#: Half the board's side (m): 0.8 m square, about a carrom board.
_BOARD = 0.4
#: Grid steps (fractions of each actuator's range) of the pushing finger's posture search.
_PUSH_STEPS = tuple(i / 6 for i in range(7))


def _lowest(hand, make_scene, postures: Tensor) -> Tensor:
    """(K,) height (hand frame z, m) of the fingers' lowest collision shape at each posture
    ``postures`` (K, A): their closest-point distances (PyBullet) to the top of a flat slab
    :data:`_FLOOR` below the hand's root (exact, where collision AABBs of tilted links are
    not)."""
    pose = torch.eye(4, dtype=torch.float64)
    pose[2, 3] = -_FLOOR - 0.01
    out = []
    with make_scene(Cube((0.8, 0.8, 0.02), pose=pose)) as scene:
        for a in postures:
            depth = scene.finger_depths(hand.joints_from_actuators(a), hand.finger_names,
                                        reach=_FLOOR)
            out.append(-_FLOOR + min(-d for d, _ in depth.values()))
    return torch.tensor(out, dtype=postures.dtype)


def _finger_actuators(hand, finger: str) -> list[int]:
    """Actuators that move ``finger``'s joints and no other finger's."""
    coupled = hand.coupling.abs() > 0
    own = sorted(set(torch.nonzero(coupled[hand.finger_joint_indices(finger)])[:, 1].tolist()))
    others = [j for f in hand.finger_names if f != finger for j in hand.finger_joint_indices(f)]
    return [k for k in own if not bool(coupled[others, k].any())]


def _release_posture(hand, grasp, a_grip: Tensor, held: Tensor, make_scene, clearance: float
                     ) -> tuple[Tensor, dict[str, float]]:
    """Where the fingers open to.

    Per grasping finger, the move of its own actuators on a grid around the grip
    (:data:`_GRID_STEPS` of each actuator's range) that leaves the most room around the
    striker held at pose ``held`` (4, 4, hand frame) and below it, where it falls: the
    finger's least gap to the striker (PyBullet's collision shapes) there and lowered by
    :data:`_FALL_PROBES`, capped at ``clearance``. A candidate whose straight opening in
    actuator space presses the striker deeper than the grip does is dropped; among equal
    gaps the smallest move wins.

    Returns:
        ``(a, gaps)``: the release posture (A,) and each grasping finger's least gap (m).
    """
    dt = a_grip.dtype
    lo, hi = hand.actuator_lower.to(dt), hand.actuator_upper.to(dt)
    steps = torch.tensor(_GRID_STEPS, dtype=dt)
    fingers = list(grasp.fingers)
    own = {f: _finger_actuators(hand, f) for f in fingers}
    n_dim = max(len(v) for v in own.values())
    grid = torch.cartesian_prod(*[steps] * n_dim).reshape(-1, n_dim)  # (K, n_dim)
    cands = a_grip.expand(grid.shape[0], -1).clone()
    for ks in own.values():
        for d, k in enumerate(ks):
            cands[:, k] = (a_grip[k] + grid[:, d] * (hi[k] - lo[k])).clamp(lo[k], hi[k])
    q_c = hand.joints_from_actuators(cands)
    gaps = torch.full((len(_FALL_PROBES), cands.shape[0], len(fingers)), float(clearance),
                      dtype=dt)
    press = torch.zeros(cands.shape[0], len(fingers), dtype=torch.bool)

    def gap_of(scene, q) -> list[float]:
        depth = scene.finger_depths(q, fingers)
        return [-depth[f][0] for f in fingers]

    for i, dz in enumerate(_FALL_PROBES):
        pose = held.clone()
        pose[2, 3] -= dz
        with make_scene(grasp.object.with_pose(pose)) as scene:
            for k in range(cands.shape[0]):
                gaps[i, k] = torch.tensor(gap_of(scene, q_c[k]), dtype=dt).clamp(
                    max=float(clearance))
            if i == 0:
                grip = torch.tensor(gap_of(scene, hand.joints_from_actuators(a_grip)), dtype=dt)
                for s in _PATH_CHECKS:
                    q_s = hand.joints_from_actuators(a_grip + s * (cands - a_grip))
                    for k in range(cands.shape[0]):
                        press[k] |= torch.tensor(gap_of(scene, q_s[k]), dtype=dt) < grip - 5e-4
    score = gaps.amin(0).masked_fill(press, -float("inf"))  # (K, C)
    size = grid.abs().sum(-1)
    a_rel = a_grip.clone()
    best_gap = {}
    for j, f in enumerate(fingers):
        best = score[:, j].max()
        ok = torch.nonzero(score[:, j] >= best - 1e-4).flatten()
        k = int(ok[size[ok].argmin()])
        a_rel[own[f]] = cands[k, own[f]]
        best_gap[f] = float(best)
    return a_rel, best_gap


def _touch_points(hand, grasp, q: Tensor) -> Tensor:
    """(..., C, 3) the grasp's touching points (fixed on their links) at joints ``q``
    (..., Q), hand frame."""
    fk0, fk = hand.forward_kinematics(grasp.q), hand.forward_kinematics(q)
    out = []
    for link, pt in zip(grasp.links, grasp.finger_points):
        T0, T = fk0[link], fk[link]
        local = T0[:3, :3].mT @ (pt.to(T0) - T0[:3, 3])
        out.append((T[..., :3, :3] @ local.to(T)[:, None])[..., 0] + T[..., :3, 3])
    return torch.stack(out, dim=-2)


def _let_go(hand, grasp, a_grip: Tensor, held: Tensor, make_scene
            ) -> tuple[Tensor, dict[str, str]]:
    """The posture (A,) at which every grasping finger has just let go of the striker held
    at ``held`` (4, 4, hand frame): its touching point drawn back along the finger's contact
    normal (PyBullet's, at the grip) by its depth plus :data:`_LET_GO`, all fingers in one
    fingertip IK solve, so none slides along the rim while letting go. For a finger that
    the IK cannot free that way (a joint limit), the move of its own actuators on a small
    grid (:data:`_LET_GO_STEPS`) that opens the gap with the least sliding of its touching
    point across the normal.

    Returns:
        ``(a, how)``: the let-go posture and, per finger, ``"normal"``, ``"search"`` or
        ``"stuck"`` (nothing on the grid frees it).
    """
    dt = a_grip.dtype
    fingers = list(grasp.fingers)
    q_grip = hand.joints_from_actuators(a_grip)
    out = a_grip.clone()
    with make_scene(grasp.object.with_pose(held)) as scene:
        depth = scene.finger_depths(q_grip, fingers)
        targets = _touch_points(hand, grasp, q_grip)
        for i, f in enumerate(fingers):
            d, n = depth[f]
            if n is not None and d > -_LET_GO:
                targets[i] = targets[i] - (d + _LET_GO) * n.to(dt)
        a_ik, _ = contact_ik(hand, grasp, targets, q_grip)
        for f in fingers:
            ks = _finger_actuators(hand, f)
            out[ks] = a_ik.to(dt)[ks]
        gap = scene.finger_depths(hand.joints_from_actuators(out), fingers)
        stuck = [f for f in fingers if -gap[f][0] < 0.5 * _LET_GO]
        how = {f: "stuck" if f in stuck else "normal" for f in fingers}
        if stuck:
            # a joint limit blocks the normal: the small move of the finger's own actuators
            # that opens the gap with the least sliding of its touching point along the rim
            steps = torch.tensor(_LET_GO_STEPS, dtype=dt)
            n_dim = max(len(_finger_actuators(hand, f)) for f in stuck)
            grid = torch.cartesian_prod(*[steps] * n_dim).reshape(-1, n_dim)
            cands = out.expand(grid.shape[0], -1).clone()
            for f in stuck:
                for d, k in enumerate(_finger_actuators(hand, f)):
                    cands[:, k] = a_grip[k] + grid[:, d]
            cands = hand.clamp_actuators(cands)
            q_c = hand.joints_from_actuators(cands)
            moved = _touch_points(hand, grasp, q_c) - _touch_points(hand, grasp, q_grip)
            best = {f: (float("inf"), None) for f in stuck}
            for f in stuck:
                i, n = fingers.index(f), depth[f][1]
                m = moved[:, i]
                slide = (m - (m @ n.to(dt))[:, None] * n.to(dt)).norm(dim=-1) \
                    if n is not None else m.norm(dim=-1)
                for k in torch.argsort(slide).tolist():
                    if -scene.finger_depths(q_c[k], [f])[f][0] >= _LET_GO:
                        best[f] = (float(slide[k]), k)
                        break
            for f in stuck:
                ks = _finger_actuators(hand, f)
                if best[f][1] is not None:
                    out[ks] = cands[best[f][1], ks]
                    how[f] = "search"
    return out, how


def _push_posture(hand, finger: str, make_scene, dtype) -> tuple[Tensor, Tensor]:
    """The pushing posture (A,) and its push direction (3,) (unit, horizontal, hand frame).

    The other fingers open fully; ``finger``'s own actuators come from a grid over their
    ranges (:data:`_PUSH_STEPS`): among the postures whose last link points at least 30 deg
    forward of straight down (the fingertip leads, so the rounded tip meets the striker's
    rim and no link above it does), the one whose fingertip point lies least above the
    finger's lowest collision shape. It pushes along its pointing direction, horizontal.
    """
    lo, hi = hand.actuator_lower.to(dtype), hand.actuator_upper.to(dtype)
    own = _finger_actuators(hand, finger)
    steps = torch.tensor(_PUSH_STEPS, dtype=dtype)
    grid = torch.cartesian_prod(*[steps] * len(own)).reshape(-1, len(own))
    cands = hand.clamp_actuators(torch.zeros(hand.n_actuators, dtype=dtype)).expand(
        grid.shape[0], -1).clone()
    for d, k in enumerate(own):
        cands[:, k] = lo[k] + grid[:, d] * (hi[k] - lo[k])
    i_tip = hand.finger_names.index(finger)
    links = [ln for ln in hand.link_names if hand.finger_of_link(ln) == finger]
    last = links[links.index(hand.fingertip_links[i_tip]) - 1]
    q = hand.joints_from_actuators(cands)
    tip = hand.fingertip_positions(q)[:, i_tip]
    point = tip - hand.forward_kinematics(q)[last][:, :3, 3]
    point = point / point.norm(dim=-1, keepdim=True)
    ahead = point[:, :2].norm(dim=-1) >= 0.5
    rise = tip[:, 2] - _lowest(hand, make_scene, cands)
    k = int(torch.argmin(rise.masked_fill(~ahead, float("inf"))))
    direction = torch.cat([point[k, :2], point.new_zeros(1)])
    return cands[k], direction / direction.norm()


def _rim_grasp(hand, disc: Cylinder, make_scene, seeds) -> ExecutableGrasp:
    """The first executable tripod (:func:`~experiments.scenes.tasks.plan_executable_grasp`,
    seed by seed) that holds the striker by its rim: every grasping finger's deepest
    contact (PyBullet's collision shapes, squeezed grasp) has its normal within
    :data:`_MAX_TRAY` of horizontal. A finger under a face carries the striker like a tray
    and, withdrawing, drags it along.

    Raises:
        ValueError: no seed gives such a grasp (the message lists why each failed).
    """
    attempts = []
    for s in seeds:
        try:
            plan = plan_executable_grasp(hand, disc, "tripodal", make_scene, seeds=[int(s)],
                                         squeeze=_SQUEEZE)
        except ValueError as err:
            attempts.append((int(s), str(err).split("attempts: ")[-1]))
            continue
        grasp = plan.grasp
        axis = grasp.object.pose[:3, 2].to(plan.a_grasp)
        with make_scene(grasp.object) as scene:
            depth = scene.finger_depths(hand.joints_from_actuators(plan.a_grasp), grasp.fingers)
        tray = {f: round(math.degrees(math.asin(min(1.0, abs(float(n @ axis))))), 1)
                for f, (_, n) in depth.items() if n is not None}
        if max(tray.values(), default=90.0) <= _MAX_TRAY:
            plan.attempts = attempts + list(plan.attempts)
            return plan
        attempts.append((int(s), f"a finger under the striker's face (normal tilts, deg: {tray})"))
    raise ValueError(f"no rim grasp of the striker found; attempts: {attempts}")


def _positive(x, name: str) -> float:
    v = float(x)
    if not v > 0 or v != v or v == float("inf"):
        raise ValueError(f"`{name}` must be finite and > 0, got {x!r}")
    return v


def carrom_task(hand="dexmart", *, seed: int = 0, snapshots: str | Path | None = None,
                gif: str | Path | None = None, striker_radius: float = 0.02,
                striker_height: float = 0.012, striker_mass: float = 0.015,
                target: Sequence[float] = (0.03, 0.02), board_clearance: float = 0.0015,
                push_distance: float = 0.06, t_push: float | None = None,
                push_speed: float | None = None, board_friction: float = 0.15,
                friction: float = 1.0, spinning_friction: float = 0.002,
                max_force: float = 0.3, release_clearance: float = 0.01, t_open: float = 0.3,
                t_snap: float = 0.03,
                release_lift: float = 0.025, t_lift: float = 0.3, correct_carry: bool = True,
                t_carry: float = 1.0, settle: float = 0.4, t_coast: float = 0.8,
                plan: ExecutableGrasp | None = None, max_release_error: float = 0.005,
                min_speed: float = 0.1, camera: dict | None = None) -> TaskOutcome:
    """Grasp a striker, release it at ``target`` on a board and push it with the thumb
    (module docstring).

    Args:
        hand: hand name or ``Hand``.
        seed: planning seeds ``seed .. seed + 23`` (the first rim grasp, module docstring)
            and the scene's seed.
        snapshots, gif, camera: images (see :meth:`experiments.scenes.runner.Scene.run`;
            the default camera looks down on the board).
        striker_radius, striker_height, striker_mass: the disc (m, m, kg; 15 g default).
        target: (2,) release position on the board relative to where the striker is grasped,
            world x, y (m).
        board_clearance: gap between the hand's lowest collision shape and the board (m).
        push_distance: the push stroke beyond the thumb tip's centre meeting the striker's
            rim (m).
        t_push, push_speed: the push's duration (s) or its peak commanded speed (m/s),
            ``push_speed = 1.875 stroke / t_push`` (minimum jerk over the stroke
            ``0.015 + push_distance``); give at most one (default ``t_push = 0.35`` s,
            0.40 m/s).
        board_friction, friction: lateral friction of the board and of the striker (Bullet
            multiplies the two bodies': striker-board ``board_friction * friction``,
            striker-hand ``friction``, the hand's links carrying 1).
        spinning_friction: soft-finger torsional friction of the striker-hand contacts (m).
        max_force: motor force bound (see :class:`~experiments.scenes.runner.Scene`).
        release_clearance: the gap (m) the release posture aims to leave between each
            grasping finger and the striker, where it is held and all the way down.
        t_open, t_snap: duration of the opening (s) and of its last part, the snap open
            after the fingers let go together (s).
        release_lift, t_lift: after the opening the wrist rises at least this much (m) over
            ``t_lift`` (s), so no finger link stays against the striker.
        correct_carry: correct the carry by the striker's offset in the hand at the end of a
            first carry (a look before letting go); False carries by ``target`` blindly.
        t_carry, settle, t_coast: durations of the carry, of the settle after the lift and
            of the final coast (s).
        plan: a ready :class:`~experiments.scenes.tasks.ExecutableGrasp` of the striker.
        max_release_error, min_speed: the thresholds (m, m/s).

    Returns:
        :class:`~experiments.scenes.tasks.TaskOutcome` with the criteria of the module
        docstring; ``result.info`` holds ``"plan"``, ``"target_world"`` (2,), ``"aim"`` (2,)
        and ``"aim_error"`` (m, the full run's settled place against the aiming run's),
        ``"held_offset"`` (2,) (the striker's offset from the target at the end of the
        first, uncorrected carry), ``"carry"`` (2,) (the carry run), ``"release_posture"``
        (A,), ``"release_gaps"`` and ``"let_go"`` (per grasping finger), ``"lift"``,
        ``"push_direction"`` (3,), ``"push_start"`` (2,), ``"push_stroke"``,
        ``"push_speed"``, ``"t_push"``, ``"board_top"``, ``"board_mu"``,
        ``"release_height"`` (the striker's drop), ``"thumb_height"``, ``"settle_step"``,
        ``"first_push_step"``, ``"separation_step"``, ``"push_force"`` (steps, 3) and
        ``"paper_push_force"``.

    Raises:
        ValueError: a non-positive size, mass, duration, speed or distance, a negative
            friction, both ``t_push`` and ``push_speed``, ``t_snap >= t_open``, a target not
            of shape (2,), or no executable rim grasp of the striker among the seeds.
    """
    from hand_models.hand import load_hand

    if t_push is not None and push_speed is not None:
        raise ValueError("give `t_push` or `push_speed`, not both")
    named = [("striker_radius", striker_radius), ("striker_height", striker_height),
             ("striker_mass", striker_mass), ("board_clearance", board_clearance),
             ("push_distance", push_distance), ("t_carry", t_carry),
             ("release_clearance", release_clearance), ("t_open", t_open), ("t_snap", t_snap),
             ("release_lift", release_lift), ("t_lift", t_lift), ("settle", settle),
             ("t_coast", t_coast), ("max_force", max_force),
             ("max_release_error", max_release_error)]
    named += [(n, v) for n, v in (("t_push", t_push), ("push_speed", push_speed))
              if v is not None]
    for name, v in named:
        _positive(v, name)
    for name, v in [("board_friction", board_friction), ("friction", friction),
                    ("spinning_friction", spinning_friction), ("min_speed", min_speed)]:
        if not float(v) >= 0:
            raise ValueError(f"`{name}` must be >= 0, got {v!r}")
    tgt = torch.as_tensor(target, dtype=torch.float64)
    if tgt.shape != (2,) or not bool(torch.isfinite(tgt).all()):
        raise ValueError(f"`target` expected a finite shape (2,), got {tuple(tgt.shape)}")
    if not float(t_snap) < float(t_open):
        raise ValueError(f"`t_snap` ({t_snap}) must be shorter than `t_open` ({t_open})")
    stroke = _STANDOFF + float(push_distance)
    t_push = _PEAK * stroke / float(push_speed) if push_speed is not None else \
        float(_T_PUSH if t_push is None else t_push)
    if isinstance(hand, (str, Path)):
        hand = load_hand(hand)
    disc = Cylinder(float(striker_radius), float(striker_height))

    def make_scene(o):
        return Scene(hand, o, object_mass=float(striker_mass), friction=float(friction),
                     spinning_friction=float(spinning_friction), max_force=float(max_force),
                     movable_base=True, seed=int(seed))

    if plan is None:
        plan = _rim_grasp(hand, disc, make_scene, range(int(seed), int(seed) + _N_SEEDS))
    grasp = plan.grasp
    base = grasp_trajectory(hand, grasp, pre_shape=plan.pre_shape, a_grasp=plan.a_grasp,
                            t_hold=0.3)
    dt = base.t.dtype
    a_grip = base.a[-1]
    n_c, n_e, n_k, n_l, n_p, n_s = 21, 11, 6, 11, 21, 21
    n_o = n_e + n_k - 1
    half = (n_p - 1) // 2

    def profile(n):
        return minimum_jerk(torch.linspace(0.0, 1.0, n, dtype=dt)[1:])

    def span(t_a, t_b, n):
        return t_a + torch.linspace(0.0, 1.0, n, dtype=dt)[1:] * (t_b - t_a)

    s_c, s_l, s_s, s_p = profile(n_c), profile(n_l), profile(n_s), profile(half + 1)
    s_e, s_k = profile(n_e), profile(n_k)
    t0 = base.duration
    t_carry_end = t0 + float(t_carry)
    t_open_end = t_carry_end + float(t_open)
    t_lift_end = t_open_end + float(t_lift)
    t_settle_end = t_lift_end + float(settle)
    t_prep_end = t_settle_end + _T_PREP
    t_push_end = t_prep_end + t_push
    end = t_push_end + float(t_coast)
    t_let_go = t_open_end - float(t_snap)
    t = torch.cat([base.t, span(t0, t_carry_end, n_c), span(t_carry_end, t_let_go, n_e),
                   span(t_let_go, t_open_end, n_k),
                   span(t_open_end, t_lift_end, n_l), torch.tensor([t_settle_end], dtype=dt),
                   span(t_settle_end, t_prep_end, n_p), span(t_prep_end, t_push_end, n_s),
                   torch.tensor([end], dtype=dt)])
    phases = dict(base.phases)
    phases.update({"carry": (t0, t_carry_end), "place": (t_carry_end, t_settle_end),
                   "prepare": (t_settle_end, t_prep_end), "push": (t_prep_end, t_push_end),
                   "coast": (t_push_end, end)})
    # the push: the thumb pointing forward and down, its fingertip nearly its lowest point
    # (the other fingers open out of its way); it pushes where it points
    a_push, push_dir = _push_posture(hand, grasp.fingers[0], make_scene, dt)
    base_dt = 1.0 / 240.0

    def heights(a_pre: Tensor, a_rel: Tensor) -> Tensor:
        """(3,) the fingers' lowest height (hand frame) over the grip and the opening
        ``a_rel``, in the push posture, and over the fingers' extension for the push."""
        sweep = a_pre + s_p[:, None] * (a_push - a_pre)
        z = _lowest(hand, make_scene, torch.cat([a_grip[None], a_rel, a_push[None], sweep]))
        k = 1 + a_rel.shape[0]
        return torch.stack([z[:k].min(), z[k], z[k + 1:].min()])

    def simulate(carry_xy: Tensor, a_pre: Tensor, a_rel: Tensor, lows: Tensor,
                 aim: Tensor | None, duration: float, images: bool):
        """One run: carry by ``carry_xy``, open along ``a_rel`` (n_o - 1, A) to ``a_pre``,
        lift, settle, push the thumb at ``aim`` (2,) (None: at the target)."""
        a = torch.cat([base.a, a_grip.expand(n_c - 1, -1), a_rel, a_pre.expand(n_l, -1),
                       a_pre + s_p[:, None] * (a_push - a_pre), a_push.expand(half, -1),
                       a_push.expand(n_s, -1)])
        with make_scene(grasp.object) as scene:
            B0 = scene.base_pose
            c0 = (B0 @ grasp.object.pose)[:3, 3]
            target_world = c0[:2] + tgt
            # the board lies just below the fingers' lowest point over the grip and the
            # opening: they curl below the striker's rim, so it drops the rest
            z0 = float(B0[2, 3])
            low = z0 + float(lows[0])
            low_push = z0 + float(lows[1])
            top = low - float(board_clearance)
            # the fingers extend for the push while the wrist moves across: lift enough
            # that their sweep clears the striker's top by `board_clearance`
            lift = max(float(release_lift), top + float(striker_height) + float(
                board_clearance) - (z0 + float(lows[2])))
            carry = torch.cat([carry_xy, carry_xy.new_zeros(1)])
            # the thumb tip in the pushing posture, after the carry
            tip = (B0[:3, :3] @ hand.fingertip_positions(hand.joints_from_actuators(a_push))[
                hand.fingertip_links.index(grasp.links[0])] + B0[:3, 3]) + carry
            goal = target_world if aim is None else aim
            # prepare: across (lifted) until the thumb tip stands `standoff` behind the
            # striker's rim on the push line, then down; push where the thumb points
            n_th = B0[:3, :3] @ push_dir
            start = goal - (float(striker_radius) + _STANDOFF) * n_th[:2]
            shift = torch.cat([start - tip[:2], tip.new_zeros(1)])
            up = tip.new_tensor([0.0, 0.0, lift])
            # down until the pushing posture's lowest point is `board_clearance` above the
            # board
            ready = carry + shift - tip.new_tensor([0.0, 0.0, low_push - (top + float(
                board_clearance))])
            above = ready.clone()
            above[2] = (carry + up)[2]
            off = torch.cat([torch.zeros(base.t.shape[0], 3, dtype=dt), s_c[:, None] * carry,
                             carry.expand(n_o - 1, -1), carry + s_l[:, None] * up,
                             (carry + up)[None], carry + up + s_p[:, None] * (above - carry - up),
                             above + s_p[:, None] * (ready - above),
                             ready + s_s[:, None] * stroke * n_th, (ready + stroke * n_th)[None]])
            base_poses = B0.expand(t.shape[0], 4, 4).clone()
            base_poses[:, :3, 3] += off
            _board(scene.client, top, c0[:2].tolist(), _BOARD, board_friction)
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
                  "push_stroke": stroke, "push_start": start, "lift": lift}
        return result, extras

    # 1. carry blindly by `target` with the grip held: where does the striker sit in the hand?
    hold = a_grip.expand(n_o - 1, -1)
    first, ex = simulate(tgt, a_grip, hold, heights(a_grip, hold), None,
                         t_carry_end + 0.5 * base_dt, False)
    i_c = first.step_at(t_carry_end)
    held = first.object_pose[i_c]
    held_offset = first.object_pose_world[i_c, :2, 3] - ex["target_world"]
    carry_xy = tgt - held_offset if correct_carry else tgt
    # 2. the opening, planned against the striker where it is held
    a_pre, gaps = _release_posture(hand, grasp, a_grip, held, make_scene,
                                   float(release_clearance))
    a_let, let_go = _let_go(hand, grasp, a_grip, held, make_scene)
    # ease every finger off along its contact normal to the let-go, then snap open
    a_rel = torch.cat([a_grip + s_e[:, None] * (a_let - a_grip),
                       a_let + s_k[:, None] * (a_pre - a_let)])
    # 3. a run up to the settle finds where the striker lies (the simulation is
    # deterministic, so the full run repeats it); 4. the full run aims the push there
    lows = heights(a_pre, a_rel)
    second, _ = simulate(carry_xy, a_pre, a_rel, lows, None, t_settle_end + 0.5 * base_dt,
                         False)
    aim = second.object_pose_world[second.step_at(t_settle_end), :2, 3]
    result, extras = simulate(carry_xy, a_pre, a_rel, lows, aim, end, True)
    target_world = extras["target_world"]
    criteria, info = _measure(result, target_world, t_settle_end, t_prep_end)
    thresholds = {"release_error": ("<=", float(max_release_error)), "released": ("==", True),
                  "striker_speed": (">=", float(min_speed))}
    result.info.update(info)
    result.info.update(extras)
    result.info.update({"plan": plan, "aim": aim, "paper_push_force": PAPER_PUSH_FORCE,
                        "held_offset": held_offset, "carry": carry_xy,
                        "release_posture": a_pre, "release_gaps": gaps, "let_go_posture": a_let,
                        "let_go": let_go,
                        "push_speed": _PEAK * stroke / t_push, "t_push": t_push,
                        "board_mu": float(board_friction) * float(friction),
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
