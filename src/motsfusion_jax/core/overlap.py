"""How much two upright 3D boxes overlap: their volume IoU and their bird's-eye IoU, batched.

A box stands on the ground plane (its height along the camera's y axis, which
points down) and is turned only about that axis, as KITTI's 3D boxes are.  Its
footprint is a rectangle in the bird's-eye plane (x, z), so the overlap of two
boxes is the area where their footprints intersect times the length along y
where their heights do.

The footprints' intersection is a convex polygon whose vertices are among 24
candidates: the 4 corners of each rectangle inside the other and the crossings
of its 4 edges with the other's 4.  Each candidate is marked valid or not, the
valid ones are put in order of their angle about their mean (a point inside
the convex polygon) and the shoelace formula gives the area.  Every shape is
fixed, so a batch of pairs is one compiled program; the points are taken about
the first box's centre, so float32 keeps its precision at any distance.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

# A corner counts as inside the other footprint up to this many metres outside it, so that
# coinciding edges (the same box twice) keep their corners.
_INSIDE_TOLERANCE = 1e-5
# Edges closer to parallel than this (the sine of the angle between them times both lengths, m^2)
# do not cross; their shared stretch is found as corners inside the other footprint.
_PARALLEL = 1e-9


def footprint(centre: Float[Array, "*b 2"], heading: Float[Array, "*b"], width: Float[Array, "*b"],
              length: Float[Array, "*b"]) -> Float[Array, "*b 4 2"]:
    """The corners of a box's footprint in the bird's-eye plane (x, z), in order around it.

    ``heading`` is the angle of the length axis, ``atan2(dz, dx)`` (`core.se2`'s convention);
    ``width`` and ``length`` in metres."""
    along = jnp.stack([jnp.cos(heading), jnp.sin(heading)], axis=-1) * (length / 2)[..., None]
    across = jnp.stack([-jnp.sin(heading), jnp.cos(heading)], axis=-1) * (width / 2)[..., None]
    c = centre[..., None, :]
    signs = jnp.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]], centre.dtype)
    return c + signs[:, :1] * along[..., None, :] + signs[:, 1:] * across[..., None, :]


def _inside(points: Float[Array, "*b n 2"], centre, heading, width, length) -> Array:
    """Whether each point lies in the rectangle (within `_INSIDE_TOLERANCE`)."""
    d = points - centre[..., None, :]
    c, s = jnp.cos(heading)[..., None], jnp.sin(heading)[..., None]
    u = d[..., 0] * c + d[..., 1] * s
    v = -d[..., 0] * s + d[..., 1] * c
    return (jnp.abs(u) <= (length / 2)[..., None] + _INSIDE_TOLERANCE) & (jnp.abs(v) <= (width / 2)[..., None] + _INSIDE_TOLERANCE)


def _crossings(a: Float[Array, "*b 4 2"], b: Float[Array, "*b 4 2"]) -> tuple[Array, Array]:
    """The 16 crossings of the edges of polygon ``a`` with those of ``b``, and whether each exists."""
    p, r = a[..., :, None, :], (jnp.roll(a, -1, axis=-2) - a)[..., :, None, :]
    q, s = b[..., None, :, :], (jnp.roll(b, -1, axis=-2) - b)[..., None, :, :]

    def cross(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    denom = cross(r, s)
    ok = jnp.abs(denom) > _PARALLEL
    safe = jnp.where(ok, denom, 1.0)
    t = cross(q - p, s) / safe
    w = cross(q - p, r) / safe
    ok = ok & (t >= 0) & (t <= 1) & (w >= 0) & (w <= 1)
    points = p + t[..., None] * r
    shape = points.shape[:-3] + (16, 2)
    return points.reshape(shape), ok.reshape(shape[:-1])


def intersection_area(centre_a, heading_a, width_a, length_a, centre_b, heading_b, width_b, length_b) -> Float[Array, "*b"]:
    """The area (m^2) where two boxes' footprints overlap (arguments as `footprint`'s, broadcast together)."""
    a = footprint(centre_a, heading_a, width_a, length_a)
    b = footprint(centre_b, heading_b, width_b, length_b)
    crossings, crossed = _crossings(a, b)
    points = jnp.concatenate([a, b, crossings], axis=-2)  # (..., 24, 2)
    valid = jnp.concatenate([_inside(a, centre_b, heading_b, width_b, length_b),
                             _inside(b, centre_a, heading_a, width_a, length_a), crossed], axis=-1)
    count = jnp.sum(valid, axis=-1)
    mean = jnp.sum(jnp.where(valid[..., None], points, 0.0), axis=-2) / jnp.maximum(count, 1)[..., None]
    d = points - mean[..., None, :]
    angle = jnp.where(valid, jnp.arctan2(d[..., 1], d[..., 0]), jnp.inf)
    order = jnp.argsort(angle, axis=-1)
    # the valid points first, in angular order; each invalid place repeats the last valid point
    # (an edge of length zero)
    last = jnp.maximum(count - 1, 0)[..., None]
    order = jnp.take_along_axis(order, jnp.minimum(jnp.arange(24), last), axis=-1)
    ring = jnp.take_along_axis(d, order[..., None], axis=-2)
    following = jnp.roll(ring, -1, axis=-2)
    twice = jnp.sum(ring[..., 0] * following[..., 1] - ring[..., 1] * following[..., 0], axis=-1)
    return jnp.where(count >= 3, jnp.abs(twice) / 2, 0.0)


def box_overlaps(centre_a: Float[Array, "*b 3"], heading_a: Float[Array, "*b"], dims_a: Float[Array, "*b 3"],
                 centre_b: Float[Array, "*b 3"], heading_b: Float[Array, "*b"], dims_b: Float[Array, "*b 3"]
                 ) -> tuple[Float[Array, "*b"], Float[Array, "*b"]]:
    """``(iou_3d, iou_bev)`` of pairs of upright boxes: volume intersection over union, and the same of
    their footprints.

    ``centre``: the middle of each box (x, y, z) in a camera-style frame (y down), metres; ``heading``:
    the bird's-eye angle of its length axis, ``atan2(dz, dx)``; ``dims``: (height, width, length), metres
    (`core.se2.box_corners`' arguments).  Leading dimensions broadcast.  A pair whose union is empty
    (boxes of no size) has IoU 0.
    """
    centre_a, heading_a, dims_a, centre_b, heading_b, dims_b = _broadcast(centre_a, heading_a, dims_a, centre_b, heading_b, dims_b)
    shift = centre_a[..., ::2]
    area = intersection_area(jnp.zeros_like(shift), heading_a, dims_a[..., 1], dims_a[..., 2],
                             centre_b[..., ::2] - shift, heading_b, dims_b[..., 1], dims_b[..., 2])
    half_a, half_b = dims_a[..., 0] / 2, dims_b[..., 0] / 2
    tall = jnp.minimum(centre_a[..., 1] + half_a, centre_b[..., 1] + half_b) - jnp.maximum(centre_a[..., 1] - half_a, centre_b[..., 1] - half_b)
    shared = area * jnp.maximum(tall, 0.0)
    footprint_a, footprint_b = dims_a[..., 1] * dims_a[..., 2], dims_b[..., 1] * dims_b[..., 2]
    volumes = footprint_a * dims_a[..., 0] + footprint_b * dims_b[..., 0] - shared
    ground = footprint_a + footprint_b - area

    def ratio(num, den):
        return jnp.where(den > 0, num / jnp.where(den > 0, den, 1.0), 0.0)

    return ratio(shared, volumes), ratio(area, ground)


def _broadcast(centre_a, heading_a, dims_a, centre_b, heading_b, dims_b):
    """The six arguments with one batch shape."""
    batch = jnp.broadcast_shapes(centre_a.shape[:-1], heading_a.shape, dims_a.shape[:-1], centre_b.shape[:-1],
                                 heading_b.shape, dims_b.shape[:-1])
    return (jnp.broadcast_to(centre_a, batch + (3,)), jnp.broadcast_to(heading_a, batch), jnp.broadcast_to(dims_a, batch + (3,)),
            jnp.broadcast_to(centre_b, batch + (3,)), jnp.broadcast_to(heading_b, batch), jnp.broadcast_to(dims_b, batch + (3,)))


box_overlaps_batched = jax.jit(box_overlaps)
