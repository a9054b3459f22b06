"""Images of scene runs: PNG snapshots at phase boundaries and an animated GIF, rendered
headlessly with PyBullet's TinyRenderer **after** the run by replaying recorded states (the
stepping loop never renders, so images cost nothing in simulation speed and cannot perturb
it).

Replaying teleports the hand joints and the object to a recorded step; the simulation state
is saved before and restored after, so a scene can keep running afterwards.

Convention:
    The default camera orbits the object's first recorded position at ``distance`` 0.24 m,
    yaw 240 deg and pitch +15 deg, i.e. slightly from below, which shows the fingers around
    the object for a palm-down hand (degrees, z up, see
    :func:`hand_models.pybullet_io.render_png`); pass ``camera={...}`` to change any of them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import pybullet as p

from hand_models.pybullet_io import render_png, write_png

__all__ = ["default_camera", "render_states", "render_snapshots", "render_gif", "save_gif"]


def default_camera(result, camera: dict | None = None) -> dict:
    """Camera keyword arguments for ``render_png``: the defaults above, updated by ``camera``."""
    cam = {"target": result.object_pose_world[0, :3, 3].tolist(), "distance": 0.24,
           "yaw": 240.0, "pitch": 15.0, "width": 480, "height": 360}
    cam.update(camera or {})
    return cam


def render_states(scene, result, steps: Sequence[int], camera: dict | None = None
                  ) -> list[np.ndarray]:
    """Render recorded steps of ``result`` in ``scene``'s client.

    Args:
        scene: the :class:`~experiments.scenes.runner.Scene` that produced ``result``.
        result: its :class:`~experiments.scenes.runner.SceneResult`.
        steps: indices of the recorded steps to render.
        camera: ``render_png`` keyword overrides.

    Returns:
        One (H, W, 3) uint8 image per step.
    """
    scene._check_open()
    cam = default_camera(result, camera)
    state = p.saveState(physicsClientId=scene.client)
    try:
        images = []
        for i in steps:
            scene.replay(result, int(i))
            rgb, _ = render_png(scene.client, None, **cam)
            images.append(rgb)
    finally:
        p.restoreState(stateId=state, physicsClientId=scene.client)
        p.removeState(state, physicsClientId=scene.client)
    return images


def render_snapshots(scene, result, directory: str | Path, camera: dict | None = None
                     ) -> dict[str, Path]:
    """A PNG at the start of every phase and one at the end of the run.

    Returns:
        ``{label: path}``, labels ``"<k>_<phase>"`` in time order and ``"end"``; files are
        ``<directory>/<label>.png``.
    """
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    items = sorted(result.phases.items(), key=lambda kv: float(kv[1][0]))
    labels = [f"{k:02d}_{name}" for k, (name, _) in enumerate(items)] + ["end"]
    steps = [result.step_at(float(span[0])) for _, span in items] + [result.n_steps - 1]
    images = render_states(scene, result, steps, camera)
    paths = {}
    for label, img in zip(labels, images):
        paths[label] = write_png(out / f"{label}.png", img)
    return paths


def save_gif(frames: Sequence[np.ndarray], path: str | Path, fps: float = 10.0) -> Path:
    """Write (H, W, 3) uint8 frames as a looping animated GIF (Pillow)."""
    from PIL import Image

    if len(frames) == 0:
        raise ValueError("`frames` is empty: a GIF needs at least one frame")
    if fps <= 0:
        raise ValueError(f"`fps` must be > 0, got {fps}")
    imgs = [Image.fromarray(np.ascontiguousarray(f, dtype=np.uint8)) for f in frames]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(round(1000 / fps)),
                 loop=0, optimize=False)
    return path


def render_gif(scene, result, path: str | Path, fps: float = 10.0,
               camera: dict | None = None, max_frames: int = 120) -> Path:
    """An animated GIF of the run: recorded states every ``1 / fps`` s of simulated time (at
    most ``max_frames``, evenly spread), played at ``fps``."""
    if fps <= 0:
        raise ValueError(f"`fps` must be > 0, got {fps}")
    total = float(result.times[-1])
    n = max(2, min(int(total * fps) + 1, int(max_frames)))
    steps = np.unique(np.linspace(0, result.n_steps - 1, n).round().astype(int))
    return save_gif(render_states(scene, result, steps.tolist(), camera), path, fps)
