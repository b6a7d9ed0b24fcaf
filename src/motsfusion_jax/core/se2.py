"""The ground-plane motion group SE(2) and its Lie algebra se(2).

Frame convention (used everywhere in this package): points live in a KITTI
camera-style frame, x to the right, y down, z forward.  Objects move on the
ground, so a motion acts on the bird's-eye coordinates (x, z) and leaves the
height y alone.  A rotation by theta maps

    x' = cos(theta) x - sin(theta) z
    z' = sin(theta) x + cos(theta) z

which is the convention of the paper's re-centring formula (MOTSFusion,
Sec. III, 3D tracklet merging).  Because y points down, this is a rotation by
-theta about the camera's y axis, i.e. by +theta about the "up" direction.

Two parametrisations appear:

* ``xi = (rho_x, rho_z, theta)``: exponential coordinates in se(2).  This is
  what `fit_se2` estimates and what its covariance describes.
* ``pose = (x, z, theta)``: translation and angle, ``p -> R(theta) p + (x, z)``,
  the vector the authors' released code optimises.

The object-centric motion of the paper, ``xi_hat = (dx, dz, theta)``, is the
displacement of an object centre ``c`` together with the rotation about it
(`recentre` / `uncentre`).  Unlike global transforms it can be averaged and
extrapolated.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

# Below this |theta| the series expansions of sin(t)/t and (1-cos t)/t are used;
# they are exact to float64 precision there and avoid 0/0.
_SMALL_ANGLE = 1e-3


def rotate(cos: Array, sin: Array, v: Float[Array, "*b 2"]) -> Float[Array, "*b 2"]:
    return jnp.stack(
        [cos * v[..., 0] - sin * v[..., 1], sin * v[..., 0] + cos * v[..., 1]],
        axis=-1,
    )


def _v_coefficients(theta: Array) -> tuple[Array, Array]:
    """(sin t / t, (1 - cos t) / t), smooth and differentiable at t = 0."""
    small = jnp.abs(theta) < _SMALL_ANGLE
    safe = jnp.where(small, 1.0, theta)
    t2 = theta * theta
    a = jnp.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, jnp.sin(safe) / safe)
    b = jnp.where(
        small, theta / 2.0 - theta * t2 / 24.0, (1.0 - jnp.cos(safe)) / safe
    )
    return a, b


def wrap_angle(theta: Array) -> Array:
    """Angle wrapped into [-pi, pi)."""
    return (theta + jnp.pi) % (2.0 * jnp.pi) - jnp.pi


class SE2(eqx.Module):
    """A rigid motion of the ground plane, ``p -> R(theta) p + translation``.

    A tiny immutable value; every operation broadcasts over leading batch
    dimensions, and the value is a pytree, so it passes through ``jit`` and
    ``vmap``.

    Attributes:
        theta: rotation angle in radians, shape ``(*batch,)``.
        translation: (x, z) translation in metres, shape ``(*batch, 2)``.
    """

    theta: Float[Array, "*batch"]
    translation: Float[Array, "*batch 2"]

    # ----------------------------------------------------------- constructors
    @staticmethod
    def identity(batch_shape: tuple[int, ...] = (), dtype=jnp.float32) -> "SE2":
        return SE2(
            jnp.zeros(batch_shape, dtype), jnp.zeros((*batch_shape, 2), dtype)
        )

    @staticmethod
    def exp(xi: Float[Array, "*batch 3"]) -> "SE2":
        """Exponential map se(2) -> SE(2); ``xi = (rho_x, rho_z, theta)``."""
        theta = xi[..., 2]
        a, b = _v_coefficients(theta)
        rho = xi[..., :2]
        # V = [[a, -b], [b, a]]
        t = jnp.stack(
            [a * rho[..., 0] - b * rho[..., 1], b * rho[..., 0] + a * rho[..., 1]],
            axis=-1,
        )
        return SE2(theta, t)

    @staticmethod
    def from_pose(pose: Float[Array, "*batch 3"]) -> "SE2":
        """From the released code's pose vector ``(x, z, theta)``."""
        return SE2(pose[..., 2], pose[..., :2])

    @staticmethod
    def from_matrix(matrix: Float[Array, "*batch 3 3"]) -> "SE2":
        """From a homogeneous 3x3 matrix acting on ``(x, z, 1)``."""
        theta = jnp.arctan2(matrix[..., 1, 0], matrix[..., 0, 0])
        return SE2(theta, matrix[..., :2, 2])

    # ------------------------------------------------------------- operations
    def log(self) -> Float[Array, "*batch 3"]:
        """Logarithm SE(2) -> se(2), angle wrapped into [-pi, pi)."""
        theta = wrap_angle(self.theta)
        a, b = _v_coefficients(theta)
        det = a * a + b * b
        t = self.translation
        # V^-1 = [[a, b], [-b, a]] / (a^2 + b^2)
        rho = jnp.stack(
            [(a * t[..., 0] + b * t[..., 1]) / det, (-b * t[..., 0] + a * t[..., 1]) / det],
            axis=-1,
        )
        return jnp.concatenate([rho, theta[..., None]], axis=-1)

    @property
    def pose(self) -> Float[Array, "*batch 3"]:
        """The pose vector ``(x, z, theta)``, theta wrapped into [-pi, pi)."""
        return jnp.concatenate(
            [self.translation, wrap_angle(self.theta)[..., None]], axis=-1
        )

    def inverse(self) -> "SE2":
        c, s = jnp.cos(self.theta), jnp.sin(self.theta)
        return SE2(-self.theta, -rotate(c, -s, self.translation))

    def __matmul__(self, other: "SE2") -> "SE2":
        """Composition: ``(self @ other).apply(p) == self.apply(other.apply(p))``."""
        c, s = jnp.cos(self.theta), jnp.sin(self.theta)
        return SE2(
            self.theta + other.theta,
            rotate(c, s, other.translation) + self.translation,
        )

    def apply(self, points: Float[Array, "... dim"]) -> Float[Array, "... dim"]:
        """Move points; ``dim`` is 2 for bird's-eye (x, z) or 3 for (x, y, z).

        The transform's batch dimensions align with the *leading* dimensions of
        ``points``: a batch of B transforms applies to points of shape
        ``(B, N, dim)``.  With ``dim == 3`` the height y is left unchanged.
        """
        extra = points.ndim - 1 - self.theta.ndim
        if extra < 0:
            raise ValueError(
                f"points must have at least {self.theta.ndim + 1} dimensions for a "
                f"transform of batch shape {self.theta.shape}, got shape {points.shape}"
            )
        theta = self.theta.reshape(self.theta.shape + (1,) * extra)
        t = self.translation.reshape(self.theta.shape + (1,) * extra + (2,))
        c, s = jnp.cos(theta), jnp.sin(theta)
        if points.shape[-1] == 2:
            return rotate(c, s, points) + t
        if points.shape[-1] == 3:
            bev = rotate(c, s, points[..., ::2]) + t
            return jnp.stack([bev[..., 0], points[..., 1], bev[..., 1]], axis=-1)
        raise ValueError(
            f"points must end in 2 (x, z) or 3 (x, y, z) coordinates, got shape {points.shape}"
        )

    def as_matrix(self) -> Float[Array, "*batch 3 3"]:
        """Homogeneous 3x3 matrix acting on ``(x, z, 1)``."""
        c, s = jnp.cos(self.theta), jnp.sin(self.theta)
        zero, one = jnp.zeros_like(c), jnp.ones_like(c)
        tx, tz = self.translation[..., 0], self.translation[..., 1]
        return jnp.stack(
            [
                jnp.stack([c, -s, tx], axis=-1),
                jnp.stack([s, c, tz], axis=-1),
                jnp.stack([zero, zero, one], axis=-1),
            ],
            axis=-2,
        )

    def as_matrix_3d(self) -> Float[Array, "*batch 4 4"]:
        """Homogeneous 4x4 matrix acting on ``(x, y, z, 1)``, y unchanged."""
        m = self.as_matrix()
        out = jnp.zeros(self.theta.shape + (4, 4), m.dtype)
        idx = jnp.array([0, 2, 3])
        out = out.at[..., idx[:, None], idx[None, :]].set(m)
        return out.at[..., 1, 1].set(1.0)

    def adjoint(self) -> Float[Array, "*batch 3 3"]:
        """Adjoint matrix: ``SE2.exp(T.adjoint() @ xi) == T @ SE2.exp(xi) @ T.inverse()``."""
        m = self.as_matrix()
        tx, tz = self.translation[..., 0], self.translation[..., 1]
        return m.at[..., 0, 2].set(tz).at[..., 1, 2].set(-tx)


@jax.jit
def recentre(
    xi: Float[Array, "*batch 3"], centre: Float[Array, "*batch d"]
) -> Float[Array, "*batch 3"]:
    """Object-centric motion ``xi_hat`` of a motion ``xi`` about a centre.

    ``xi_hat = (T(c) - c, theta)``: the displacement of the object centre ``c``
    (bird's-eye (x, z), or (x, y, z) with y ignored) and the rotation about it.
    This is the paper's equation, ``xi_hat_x = (cos th - 1) c_x - sin th c_z + x``,
    applied to the translation ``(x, z)`` of ``T = SE2.exp(xi)``.
    """
    c = _bev(centre)
    moved = SE2.exp(xi).apply(c)
    return jnp.concatenate([moved - c, xi[..., 2:3]], axis=-1)


@jax.jit
def uncentre(
    xi_hat: Float[Array, "*batch 3"], centre: Float[Array, "*batch d"]
) -> Float[Array, "*batch 3"]:
    """Inverse of `recentre`: the global se(2) motion of an object-centric one."""
    c = _bev(centre)
    theta = xi_hat[..., 2]
    cos, sin = jnp.cos(theta), jnp.sin(theta)
    translation = xi_hat[..., :2] + c - rotate(cos, sin, c)
    return SE2(theta, translation).log()


@jax.jit
def apply_object_centric(
    xi_hat: Float[Array, "*batch 3"],
    centre: Float[Array, "*batch d"],
    points: Float[Array, "... dim"],
) -> Float[Array, "... dim"]:
    """Move points by an object-centric motion: rotate about ``centre``, then shift."""
    c = _bev(centre)
    theta = xi_hat[..., 2]
    cos, sin = jnp.cos(theta), jnp.sin(theta)
    return SE2(theta, xi_hat[..., :2] + c - rotate(cos, sin, c)).apply(points)


@jax.jit
def cumulative_poses(xi: Float[Array, "n 3"], first: Bool[Array, " n"]) -> Float[Array, "n 3"]:
    """Each motion composed with the ones before it in its run: pose vectors ``(x, z, theta)``.

    ``xi`` holds consecutive se(2) motions (row i moves frame i to i + 1 of
    a run); ``first`` (bool, ``(n,)``) marks the first motion of each run, so
    many tracklets are composed in one call.  Row i is the motion from the
    run's first frame to the frame after motion i, composed step by step
    (never by inverting a step); theta is not wrapped.
    """
    steps = SE2.exp(xi)

    def compose(carry, step_and_first):
        step, is_first = step_and_first
        prev = SE2(jnp.where(is_first, 0.0, carry.theta), jnp.where(is_first, 0.0, carry.translation))
        new = step @ prev
        return new, jnp.concatenate([new.translation, new.theta[None]])

    _, poses = jax.lax.scan(compose, SE2.identity((), xi.dtype), (steps, first))
    return poses


@jax.jit
def transfer(pose_from: Float[Array, "*batch 3"], pose_to: Float[Array, "*batch 3"],
             points: Float[Array, "... dim"]) -> Float[Array, "... dim"]:
    """Points moved from one frame of a run to another, given both frames' `cumulative_poses`.

    ``T_to @ T_from^-1`` applied to the points (batch dimensions align with
    the points' leading dimensions, as in `SE2.apply`); the height y is kept.
    """
    return (SE2.from_pose(pose_to) @ SE2.from_pose(pose_from).inverse()).apply(points)


@jax.jit
def box_corners(centre: Float[Array, "*batch 3"], heading: Float[Array, "*batch"],
                dims: Float[Array, "*batch 3"]) -> Float[Array, "*batch 8 3"]:
    """The 8 corners of boxes standing upright (along y) at ``centre`` (x, y, z).

    ``heading`` is the bird's-eye angle of the length axis, ``atan2(dz, dx)``
    (the rotation convention of this module); ``dims`` is (height, width,
    length) in metres.  Corner order: length side, width side, height side,
    each - then +.
    """
    signs = jnp.array([[a, dy, b] for a in (-0.5, 0.5) for b in (-0.5, 0.5) for dy in (-0.5, 0.5)], centre.dtype)
    h, w, l = dims[..., 0], dims[..., 1], dims[..., 2]
    local = signs * jnp.stack([l, h, w], axis=-1)[..., None, :]  # (..., 8, 3): along the length, height, width
    pose = SE2(heading, centre[..., ::2])
    moved = pose.apply(local)
    return moved.at[..., 1].add(centre[..., 1:2])


def _bev(points: Float[Array, "*b d"]) -> Float[Array, "*b 2"]:
    if points.shape[-1] == 2:
        return points
    if points.shape[-1] == 3:
        return points[..., ::2]
    raise ValueError(f"expected (x, z) or (x, y, z) coordinates, got shape {points.shape}")
