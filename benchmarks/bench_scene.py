"""Scene runner speed: a 20-joint hand (Dexmart) holding a sphere, 240 Hz, against real time.

Measured side by side in one run, on the same planned tripod grasp and trajectory
(close 0.8 s, release, hold 4 s):

* ``bare stepSimulation``: PyBullet stepping alone (no commands, no queries), the floor;
* ``run, record=False``: the runner's loop (position targets, coupling, poses, joints);
* ``run, record=True``: plus every contact point recorded each step;
* ``run + snapshots + GIF``: the same run followed by the replayed rendering (4 PNGs and a
  10 fps GIF), which happens outside the stepping loop;

each for the hand as one multibody and split into one multibody per finger (the runner's
default for a welded base: the same dynamics at a fraction of the solver's cost).

Each figure is simulated seconds per second, by wall clock and by this process's CPU time
(the machine is shared: the load average is printed; CPU time is the fairer figure then).
Run: ``python benchmarks/bench_scene.py`` (about two minutes).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import pybullet as p  # noqa: E402

from experiments.scenes.runner import Scene  # noqa: E402
from experiments.scenes.tasks import grasp_trajectory, plan_executable_grasp  # noqa: E402
from hand_models.hand import load_hand  # noqa: E402
from hand_models.objects import Sphere  # noqa: E402

REPEATS = 3


def _measure(hand, plan, traj, kw, split: bool) -> tuple[list, dict, int, float, int]:
    """The variants of the module docstring on one scene (whole or split hand)."""
    rows = []
    with Scene(hand, plan.grasp.object, object_mass=0.05, friction=1.0, max_force=0.3,
               split_fingers=split) as scene:
        res = scene.run(traj.t, a=traj.a, **kw)
        n = res.n_steps
        sim = float(res.times[-1])
        best = (1e9, 1e9)
        for _ in range(REPEATS):   # bare stepping from the held state
            w0, c0 = time.perf_counter(), time.process_time()
            for _ in range(n):
                p.stepSimulation(physicsClientId=scene.client)
            best = min(best, (time.perf_counter() - w0, time.process_time() - c0))
        rows.append(("bare stepSimulation", sim, *best, n))
        for record in (False, True):
            best = (1e9, 1e9)
            for _ in range(REPEATS):
                r = scene.run(traj.t, a=traj.a, record=record, **kw)
                best = min(best, (r.wall_time, r.cpu_time))
            rows.append((f"run, record={record}", sim, *best, n))
        contacts = int(r.contact_table.shape[0])
        held = r.summary()
        with tempfile.TemporaryDirectory() as tmp:
            w0, c0 = time.perf_counter(), time.process_time()
            r = scene.run(traj.t, a=traj.a, snapshots=Path(tmp) / "snap",
                          gif=Path(tmp) / "run.gif", **kw)
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            from PIL import Image

            n_frames = len(r.snapshots) + Image.open(r.gif).n_frames
        rows.append(("run + snapshots + GIF (total)", sim, wall, cpu, n))
        rows.append(("  of which stepping loop", sim, r.wall_time, r.cpu_time, n))
    return rows, held, contacts, sim, n_frames


def main() -> None:
    hand = load_hand("dexmart")

    def make(o):
        return Scene(hand, o, object_mass=0.05, friction=1.0, max_force=0.3)

    t0 = time.perf_counter()
    plan = plan_executable_grasp(hand, Sphere(0.025), "tripodal", make)
    t_plan = time.perf_counter() - t0
    traj = grasp_trajectory(hand, plan.grasp, pre_shape=plan.pre_shape, a_grasp=plan.a_grasp,
                            t_hold=4.0)
    kw = dict(phases=traj.phases, release_time=traj.release_time,
              release_duration=traj.release_duration)
    out = {split: _measure(hand, plan, traj, kw, split) for split in (False, True)}
    load = os.getloadavg()
    sim = out[True][3]
    print(f"Dexmart ({hand.n_joints} joints, {hand.n_actuators} actuators) + 25 mm sphere, "
          f"240 Hz, {sim:.2f} s simulated; planning took {t_plan:.1f} s (seed {plan.seed}); "
          f"load average {load[0]:.1f} on {os.cpu_count()} cores")
    for split in (False, True):
        rows, held, contacts, sim, n_frames = out[split]
        print()
        print(("split hand (one multibody per finger, the default for a welded base)" if split
               else "whole hand (one multibody)") +
              f": held {held['grasp_type']} ({held['grasp_kind']}), displacement "
              f"{held['displacement_max'] * 1e3:.2f} mm, dropped {held['drop_dropped']}; "
              f"{contacts} contact points recorded")
        print(f"{'variant':32s} {'wall s':>8s} {'cpu s':>8s} {'x real time (wall)':>19s} "
              f"{'x real time (cpu)':>18s} {'us/step (cpu)':>14s}")
        for name, s, wall, cpu, steps in rows:
            print(f"{name:32s} {wall:8.3f} {cpu:8.3f} {s / wall:19.1f} {s / cpu:18.1f} "
                  f"{cpu / steps * 1e6:14.1f}")
        print(f"recording overhead (cpu): run/bare = {rows[2][3] / rows[0][3]:.2f}x; "
              f"rendering {n_frames} frames after the run adds {rows[3][2] - rows[4][2]:.2f} s "
              f"wall, none inside the loop")
    whole, split = out[False][0][2], out[True][0][2]
    print()
    print(f"split / whole, run with contacts recorded: {whole[3] / split[3]:.2f}x faster (cpu), "
          f"{whole[2] / split[2]:.2f}x (wall)")


if __name__ == "__main__":
    main()
