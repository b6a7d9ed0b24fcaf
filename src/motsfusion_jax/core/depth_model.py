"""The depth-model seam: how certain a point measured from a depth map is, per depth source.

A `DepthModel` has one pure, batched JAX function,
``covariance(points_world, P_left, P_right, T_world_cam) -> (..., 3, 3)``: the
world-frame position covariance of points seen by the camera at
``T_world_cam``.  Fusion whitens the fit's residuals with it
(``FusionConfig(point_weighting="stereo")``) and merging takes each end
centre's covariance from it.

* `StereoDepth`: triangulation from a rectified pair,
  ``(F_L^T S^-1 F_L + F_R^T S^-1 F_R)^-1`` (`camera.stereo_position_covariance`);
  the depth standard deviation grows as ``z^2 / (f b)``.
* `LidarDepth`: a range error of ``range_sigma`` along the viewing ray, whatever
  the distance, and the pixel's footprint across it.
* `MonoDepth`: a relative depth error ``relative_sigma * z`` along the ray (a
  monocular network's error grows linearly with depth), and the pixel's
  footprint across it.  A mono depth map's scale error is shared by all its
  pixels; a per-point model cannot express that, so centres of many points
  are more certain here than they are.

For the ray models, a point ``X = z r`` with ``r = (x / z, y / z, 1)`` measured
with depth error ``dz`` moves by ``r dz``; a pixel error of variance ``s``
moves it by ``z / f`` per pixel across the ray:
``Sigma_cam = var(z) r r^T + s (z / f)^2 (e_x e_x^T + e_y e_y^T)``.
Models are equinox modules: their fields are differentiable parameters.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Protocol, runtime_checkable

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .camera import PIXEL_VARIANCE, aligned_poses, stereo_cov, to_camera, to_world
from .checks import as_jax
from .linalg3 import det2


Points = Float[Array, "*points 3"]
Projection = Float[Array, "3 4"]
Poses = Float[Array, "*points 4 4"]
Covariances = Float[Array, "*points 3 3"]


@runtime_checkable
class DepthModel(Protocol):
    def covariance(self, points_world: Points, P_left: Projection, P_right: Projection, T_world_cam: Poses) -> Covariances: ...


def _ray_covariance(points_cam, depth_variance, focal, pixel_variance):
    z = points_cam[..., 2]
    safe_z = jnp.where(jnp.abs(z) > 1e-6, z, 1e-6)
    ray = points_cam / safe_z[..., None]  # (x/z, y/z, 1)
    along = depth_variance[..., None, None] * ray[..., :, None] * ray[..., None, :]
    lateral = pixel_variance * (z / focal) ** 2
    across = lateral[..., None, None] * jnp.diag(jnp.array([1.0, 1.0, 0.0], points_cam.dtype))
    return along + across


class StereoDepth(eqx.Module):
    """Stereo triangulation (the paper's model): pixel noise in both images."""

    pixel_variance: Float[Array, ""] | float = PIXEL_VARIANCE

    def covariance(self, points_world: Points, P_left: Projection, P_right: Projection, T_world_cam: Poses) -> Covariances:
        points_cam, R = to_camera(points_world, T_world_cam)
        return to_world(stereo_cov(points_cam, P_left, P_right, self.pixel_variance), R)


class LidarDepth(eqx.Module):
    """A LiDAR return projected into the image: ``range_sigma`` metres along the ray."""

    range_sigma: Float[Array, ""] | float = 0.05
    pixel_variance: Float[Array, ""] | float = PIXEL_VARIANCE

    def covariance(self, points_world: Points, P_left: Projection, P_right: Projection, T_world_cam: Poses) -> Covariances:
        points_cam, R = to_camera(points_world, T_world_cam)
        var = jnp.broadcast_to(jnp.asarray(self.range_sigma, points_cam.dtype) ** 2, points_cam.shape[:-1])
        return to_world(_ray_covariance(points_cam, var, P_left[0, 0], self.pixel_variance), R)


class MonoDepth(eqx.Module):
    """Monocular depth: a relative error ``relative_sigma`` of the depth along the ray."""

    relative_sigma: Float[Array, ""] | float = 0.13  # the replay's mono sensor: log-normal 0.1 scale x 8 % per pixel
    pixel_variance: Float[Array, ""] | float = PIXEL_VARIANCE

    def covariance(self, points_world: Points, P_left: Projection, P_right: Projection, T_world_cam: Poses) -> Covariances:
        points_cam, R = to_camera(points_world, T_world_cam)
        var = (self.relative_sigma * points_cam[..., 2]) ** 2
        return to_world(_ray_covariance(points_cam, var, P_left[0, 0], self.pixel_variance), R)


DEPTH_MODELS = {"stereo": StereoDepth, "lidar": LidarDepth, "mono": MonoDepth}


@eqx.filter_jit
def point_covariances(model: DepthModel, points_world, P_left, P_right, T_world_cam):
    """`DepthModel.covariance` of many points in one compiled call (poses broadcast over extra point axes)."""
    T = jnp.broadcast_to(aligned_poses(T_world_cam, points_world), points_world.shape[:-1] + (4, 4))
    return model.covariance(points_world, P_left, P_right, T)


@eqx.filter_jit
def residual_information(model: DepthModel, points_world, P_left, P_right, T_world_cam, point_noise):
    """The (x, z) information matrices of residuals between corresponding points at two frames.

    ``points_world`` and ``T_world_cam`` stack the two frames on their first axis, ``(2, ...)``:
    the inverse of the sum of the two points' bird's-eye covariances under ``model``, plus
    ``point_noise^2`` on each axis, in closed form (2x2).
    """
    cov = point_covariances(model, points_world, P_left, P_right, T_world_cam)
    s = cov[..., ::2, ::2].sum(axis=0) + point_noise ** 2 * jnp.eye(2, dtype=cov.dtype)
    det = det2(s)
    adjugate = jnp.stack([jnp.stack([s[..., 1, 1], -s[..., 0, 1]], -1), jnp.stack([-s[..., 1, 0], s[..., 0, 0]], -1)], -2)
    return adjugate / det[..., None, None]


@lru_cache(maxsize=None)
def depth_model(name: str) -> DepthModel:
    """The depth model of a name (``stereo``, ``lidar`` or ``mono``) with its default parameters.

    One instance per name, made once: a module is immutable, and putting its parameters on the device
    costs more than the small batched calls (a streaming tracker's frame) that use it."""
    try:
        cls = DEPTH_MODELS[name]
    except KeyError:
        raise ValueError(f"unknown depth model {name!r} (known: {', '.join(DEPTH_MODELS)})") from None
    # the parameters as (weakly typed) arrays: traced, so one compiled program serves any value
    defaults = cls()
    return cls(**{f: as_jax(getattr(defaults, f)) for f in defaults.__dataclass_fields__})


