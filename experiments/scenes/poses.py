"""Pose and trajectory helpers of the scene runner: PyBullet's ``(position, quaternion)``
pairs to and from 4x4 poses, batched, and interpolation of joint and pose trajectories onto
the simulation's time grid.

Convention:
    Poses are (..., 4, 4) float64 homogeneous transforms; quaternions are PyBullet's
    ``(x, y, z, w)``; times in seconds.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

__all__ = ["interpolate_trajectory", "interpolate_poses", "matrices_to_quaternions",
           "matrix_to_pos_quat", "pos_quat_to_matrices"]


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


def matrices_to_quaternions(R: Tensor) -> Tensor:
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


def matrix_to_pos_quat(T: Tensor) -> tuple[list[float], list[float]]:
    """(4, 4) pose -> PyBullet's ``(position, quaternion (x, y, z, w))`` as lists."""
    return T[:3, 3].tolist(), matrices_to_quaternions(T[:3, :3]).tolist()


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


def pos_quat_to_matrices(poses: np.ndarray) -> Tensor:
    """(T, 7) positions and (x, y, z, w) quaternions, as PyBullet reports them ->
    (T, 4, 4) float64 poses (the quaternions are normalised first)."""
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
