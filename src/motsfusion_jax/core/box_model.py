"""The box-measurement seam: 3D detections as measurements of an object's centre and heading.

A 3D detector (PointRCNN on LiDAR, say) gives each object a box: its size
``(h, w, l)``, the bottom centre ``(x, y, z)`` in the camera frame (KITTI's
convention: x right, y down, z forward) and ``rotation_y``, the yaw about the
camera's y axis.  `box_measurements` turns a sequence's boxes into world-frame
measurements in one compiled call: the centre of each box (its middle, half a
height above the bottom centre), its bird's-eye heading in this package's
convention (`se2`: the angle ``atan2(dz, dx)`` of the length axis, which is
``-rotation_y`` in the camera's own frame) and the centre's covariance under a
`BoxModel`.

A `BoxModel` has one pure, batched JAX function,
``covariance(centres_cam, class_index) -> (..., 3, 3)``: the camera-frame
covariance of a detected centre.  `RangeBoxNoise`, the default, has a standard
deviation along the viewing ray and one across it, each growing linearly with
the range: a LiDAR detector's error grows slowly with distance (stereo depth's
grows with its square, `depth_model`).  Its defaults are fitted to PointRCNN's
boxes against the KITTI labels of the twelve training sequences
(``python experiments/box_noise.py``, docs/tracking.md); they are equinox
fields, so differentiable parameters.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .camera import aligned_poses, to_world
from .settings import BOX_NOISE

Boxes = Float[Array, "*boxes 7"]  # h, w, l, x, y, z (bottom centre), rotation_y: camera frame, KITTI order
Poses = Float[Array, "*boxes 4 4"]
ClassIndex = Int[Array, "*boxes"]  # 0 car, 1 pedestrian (a KITTI MOTS class id minus one)


@runtime_checkable
class BoxModel(Protocol):
    def covariance(self, centres_cam: Float[Array, "*boxes 3"], class_index: ClassIndex) -> Float[Array, "*boxes 3 3"]: ...


#: `RangeBoxNoise`'s defaults, per class (car, pedestrian): ``(sigma at 0 m, growth per metre)`` along the viewing
#: ray and across it, in metres; fitted to PointRCNN by ``experiments/box_noise.py`` (experiments/results/box_noise.md),
#: the values `tracking.config.FusionConfig` carries as ``box_noise``
RANGE_SIGMA = tuple(row[:2] for row in BOX_NOISE)
LATERAL_SIGMA = tuple(row[2:] for row in BOX_NOISE)


class RangeBoxNoise(eqx.Module):
    """Independent errors along the viewing ray and across it (x, y), each ``a + b * range`` metres.

    Attributes (parameters, one row per class: car, pedestrian):
        range_sigma: ``(a, b)`` of the standard deviation along the ray.
        lateral_sigma: ``(a, b)`` of the standard deviation across it (both axes).
    """

    range_sigma: Float[Array, "2 2"] = eqx.field(default_factory=lambda: jnp.asarray(RANGE_SIGMA))
    lateral_sigma: Float[Array, "2 2"] = eqx.field(default_factory=lambda: jnp.asarray(LATERAL_SIGMA))

    def covariance(self, centres_cam, class_index):
        dtype = centres_cam.dtype
        distance = jnp.sqrt(jnp.sum(centres_cam ** 2, axis=-1) + 1e-12)
        ray = centres_cam / distance[..., None]
        along = jnp.take(self.range_sigma.astype(dtype), class_index, axis=0)
        across = jnp.take(self.lateral_sigma.astype(dtype), class_index, axis=0)
        var_along = (along[..., 0] + along[..., 1] * distance) ** 2
        var_across = (across[..., 0] + across[..., 1] * distance) ** 2
        outer = ray[..., :, None] * ray[..., None, :]
        eye = jnp.eye(3, dtype=dtype)
        return var_along[..., None, None] * outer + var_across[..., None, None] * (eye - outer)


class BoxMeasurements(eqx.Module):
    """World-frame measurements of boxes (leading dimensions: the boxes)."""

    centres: Float[Array, "*boxes 3"]  # the middle of each box, world
    headings: Float[Array, "*boxes"]  # bird's-eye angle of the length axis, world (`se2` convention)
    covariances: Float[Array, "*boxes 3 3"]  # of the centres, world


def box_centres_cam(boxes: Boxes) -> Float[Array, "*boxes 3"]:
    """The middle of each box in its camera's frame: the bottom centre raised by half the height (y points down)."""
    return boxes[..., 3:6].at[..., 1].add(-0.5 * boxes[..., 0])


@eqx.filter_jit
def box_measurements(model: BoxModel, boxes: Boxes, T_world_cam: Poses, class_index: ClassIndex) -> BoxMeasurements:
    """Every box's world centre, heading and centre covariance in one compiled call.

    ``boxes`` are camera-frame KITTI boxes ``(h, w, l, x, y, z, rotation_y)`` seen
    from cameras at ``T_world_cam`` (one pose per box); ``class_index`` picks the
    model's row (0 car, 1 pedestrian).
    """
    T = aligned_poses(T_world_cam, boxes[..., :3])
    R, t = T[..., :3, :3], T[..., :3, 3]
    centres_cam = box_centres_cam(boxes)
    centres = jnp.einsum("...ij,...j->...i", R, centres_cam) + t
    ry = boxes[..., 6]
    axis_cam = jnp.stack([jnp.cos(ry), jnp.zeros_like(ry), -jnp.sin(ry)], axis=-1)  # the length axis
    axis = jnp.einsum("...ij,...j->...i", R, axis_cam)
    headings = jnp.arctan2(axis[..., 2], axis[..., 0])
    return BoxMeasurements(centres, headings, to_world(model.covariance(centres_cam, class_index), R))


@jax.jit
def heading_to_rotation_y(heading: Float[Array, "*boxes"], T_world_cam: Poses) -> Float[Array, "*boxes"]:
    """The camera-frame ``rotation_y`` of a world bird's-eye heading (the inverse of `box_measurements`' heading)."""
    axis = jnp.stack([jnp.cos(heading), jnp.zeros_like(heading), jnp.sin(heading)], axis=-1)
    R = T_world_cam[..., :3, :3]
    axis_cam = jnp.einsum("...ji,...j->...i", R, axis)
    return jnp.arctan2(-axis_cam[..., 2], axis_cam[..., 0])
