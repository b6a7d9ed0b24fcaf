"""Pinhole stereo camera geometry (paper eqs. 1, 2 and the position covariance).

Frames: a camera frame is the rectified KITTI camera frame (x right, y down,
z forward, metres).  ``T_world_cam`` is a 4x4 matrix mapping camera
coordinates to world coordinates (the world is the camera of the first
frame).  ``K`` is a 3x3 intrinsic matrix, ``P`` a 3x4 projection matrix
(KITTI ``P2`` for the left colour camera, ``P3`` for the right one).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .checks import check_positive, common_float, real_array
from .linalg3 import inv_spd3

#: Pixel measurement covariance ``S = diag(0.5, 0.5)`` of the paper (px^2).
PIXEL_VARIANCE = 0.5


def back_project(
    uv: Float[Array, "*points 2"], depth: Float[Array, "*points"], K: Float[Array, "3 3"]
) -> Float[Array, "*points 3"]:
    """Camera-frame points of pixels with depth: ``X = d K^-1 (u, v, 1)`` (eq. 1).

    Args:
        uv: pixel coordinates (column u, row v).
        depth: z-depth in metres of each pixel (not the ray length).
        K: camera intrinsics.
    """
    uv = real_array("uv", uv, (2,))
    depth = real_array("depth", depth)
    K = real_array("K", K, (3, 3), exact_ndim=2)
    if depth.shape != uv.shape[:-1]:
        raise ValueError(
            f"depth must have shape {tuple(uv.shape[:-1])} to match uv, got {tuple(depth.shape)}"
        )
    uv, depth, K = common_float(uv, depth, K)
    return _back_project(uv, depth, K)


@jax.jit
def _back_project(uv, depth, K):
    # K^-1 (u, v, 1) written out per row: elementwise products and sums, which XLA's CPU
    # backend runs several times faster than a (points, 3) x (3, 3) product
    K_inv = jnp.linalg.inv(K)
    u, v = uv[..., 0], uv[..., 1]
    return jnp.stack([(K_inv[r, 0] * u + K_inv[r, 1] * v + K_inv[r, 2]) * depth for r in range(3)], axis=-1)


def transform_points(
    T_b_a: Float[Array, "*batch 4 4"], points_a: Float[Array, "... 3"]
) -> Float[Array, "... 3"]:
    """Map points from frame a to frame b with a 4x4 matrix (eq. 2 for ``T_world_cam``).

    The matrix's batch dimensions align with the leading dimensions of
    ``points_a``: one pose per frame applies to ``(frames, N, 3)`` points.
    """
    T_b_a = real_array("T_b_a", T_b_a, (4, 4))
    points_a = real_array("points_a", points_a, (3,))
    if points_a.ndim - 1 < T_b_a.ndim - 2:
        raise ValueError(
            f"points_a must have at least the batch dimensions {tuple(T_b_a.shape[:-2])} "
            f"of T_b_a, got shape {tuple(points_a.shape)}"
        )
    T_b_a, points_a = common_float(T_b_a, points_a)
    return _transform_points(T_b_a, points_a)


@jax.jit
def _transform_points(T, points):
    extra = points.ndim - 1 - (T.ndim - 2)
    T = T.reshape(T.shape[:-2] + (1,) * extra + (4, 4))
    R, t = T[..., :3, :3], T[..., :3, 3]
    return jnp.einsum("...ij,...j->...i", R, points) + t


def project(
    points: Float[Array, "*points 3"], P: Float[Array, "3 4"]
) -> Float[Array, "*points 2"]:
    """Pixel coordinates ``(u, v)`` of camera-frame points under a 3x4 projection."""
    return _project(*_points_and_projection(points, P))


def _points_and_projection(points, P):
    points = real_array("points", points, (3,))
    P = real_array("P", P, (3, 4), exact_ndim=2)
    return common_float(points, P)


@jax.jit
def _project(points, P):
    h = points @ P[:, :3].T + P[:, 3]
    return h[..., :2] / h[..., 2:3]


def projection_jacobian(
    points: Float[Array, "*points 3"], P: Float[Array, "3 4"]
) -> Float[Array, "*points 2 3"]:
    """The 2x3 Jacobian d(u, v)/d(x, y, z) of `project` at each point."""
    return _projection_jacobian(*_points_and_projection(points, P))


@jax.jit
def _projection_jacobian(points, P):
    h = points @ P[:, :3].T + P[:, 3]
    w = h[..., 2:3, None]  # (..., 1, 1)
    uv = h[..., :2, None] / w  # (..., 2, 1)
    # d(a/w)/dX = (P_row - (a/w) P_2) / w
    return (P[:2, :3] - uv * P[2, :3]) / w


def stereo_position_covariance(
    points: Float[Array, "*points 3"],
    P_left: Float[Array, "3 4"],
    P_right: Float[Array, "3 4"],
    *,
    pixel_variance: float = PIXEL_VARIANCE,
    T_world_cam: Float[Array, "*batch 4 4"] | None = None,
) -> Float[Array, "*points 3 3"]:
    """3D position covariance of stereo-triangulated points.

    ``Sigma = (F_L^T S^-1 F_L + F_R^T S^-1 F_R)^-1`` with ``F_L``, ``F_R`` the
    projection Jacobians of the two cameras at the point and
    ``S = pixel_variance * I`` (paper eq. for the position uncertainty).

    Args:
        points: camera-frame points (or world points if ``T_world_cam`` is given).
        P_left, P_right: projection matrices of the rectified stereo pair.
        pixel_variance: variance of a pixel measurement in px^2 (paper: 0.5).
        T_world_cam: optional camera-to-world pose(s); when given, ``points``
            are world points and the covariance is returned in the world frame.
            Its batch dimensions align with the leading dimensions of points.
    """
    points = real_array("points", points, (3,))
    P_left = real_array("P_left", P_left, (3, 4), exact_ndim=2)
    P_right = real_array("P_right", P_right, (3, 4), exact_ndim=2)
    check_positive("pixel_variance", pixel_variance)
    if T_world_cam is None:
        points, P_left, P_right = common_float(points, P_left, P_right)
        return stereo_cov(points, P_left, P_right, pixel_variance)
    T_world_cam = real_array("T_world_cam", T_world_cam, (4, 4))
    points, P_left, P_right, T_world_cam = common_float(points, P_left, P_right, T_world_cam)
    return _stereo_cov_world(points, P_left, P_right, pixel_variance, T_world_cam)


@jax.jit
def stereo_cov(points, P_left, P_right, pixel_variance):
    fl = _projection_jacobian(points, P_left)
    fr = _projection_jacobian(points, P_right)
    info = (jnp.swapaxes(fl, -1, -2) @ fl + jnp.swapaxes(fr, -1, -2) @ fr) / pixel_variance
    return inv_spd3(info)


def pixels_to_world(
    uv: Float[Array, "*points 2"], depth: Float[Array, "*points"], K: Float[Array, "3 3"],
    T_world_cam: Float[Array, "*poses 4 4"], pose_index: Int[Array, "*points"] | None = None,
) -> Float[Array, "*points 3"]:
    """World points of pixels with depth (`back_project`, then the camera pose, eqs. 1 and 2).

    The stages' one way from a depth map to world points. ``uv`` is (..., 2),
    ``depth`` (...), ``K`` the intrinsics of the camera whose frame the poses
    describe.  Without ``pose_index`` the poses' batch dimensions align with
    the leading dimensions of the points (one pose per point, per frame, or
    one for all); with it, ``T_world_cam`` is a (frames, 4, 4) stack and each
    point takes the pose its index names, gathered on the device (pixels of
    a few frames then send a few poses, not one per point).
    """
    if pose_index is None:
        return _pixels_to_world(uv, depth, K, T_world_cam)
    return _pixels_to_world_indexed(uv, depth, K, T_world_cam, pose_index)


@jax.jit
def _pixels_to_world(uv, depth, K, T_world_cam):
    return _transform_points(T_world_cam, _back_project(uv, depth, K))


@jax.jit
def _pixels_to_world_indexed(uv, depth, K, T_world_cam, pose_index):
    return _transform_points(T_world_cam[pose_index], _back_project(uv, depth, K))


@jax.jit
def world_to_pixels(
    points_world: Float[Array, "*points 3"], T_world_cam: Float[Array, "*poses 4 4"], P: Float[Array, "3 4"]
) -> tuple[Float[Array, "*points 2"], Float[Array, "*points"]]:
    """``(uv, z)``: pixel coordinates of world points under a camera at pose ``T_world_cam`` with the
    3x4 projection ``P`` of its own frame, and their depth in that frame.

    The stages' one way from world points to the image (poses aligned as in
    `pixels_to_world`).  Points at or behind the camera (``z <= 0``) have
    meaningless ``uv``; the caller filters on ``z``.
    """
    cam, _ = to_camera(points_world, aligned_poses(T_world_cam, points_world))
    return _project(cam, P), cam[..., 2]


def aligned_poses(T_world_cam, points_world):
    """The poses reshaped so their batch dimensions align with the leading dimensions of the points."""
    extra = points_world.ndim - 1 - (T_world_cam.ndim - 2)
    return T_world_cam.reshape(T_world_cam.shape[:-2] + (1,) * extra + (4, 4))


def to_camera(points_world, T_world_cam):
    """Camera-frame points and the camera's rotation, for poses aligned with the points."""
    R, t = T_world_cam[..., :3, :3], T_world_cam[..., :3, 3]
    return jnp.einsum("...ji,...j->...i", R, points_world - t), R


def to_world(cov_cam, R):
    """A camera-frame covariance rotated into the world frame."""
    return R @ cov_cam @ jnp.swapaxes(R, -1, -2)


@jax.jit
def _stereo_cov_world(points_world, P_left, P_right, pixel_variance, T_world_cam):
    points_cam, R = to_camera(points_world, aligned_poses(T_world_cam, points_world))
    return to_world(stereo_cov(points_cam, P_left, P_right, pixel_variance), R)
