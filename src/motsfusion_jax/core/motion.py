"""Object-centric extrapolation and 3D motion consistency (MOTSFusion stage 4).

A tracklet's motion near one of its ends is summarised by one object-centric
step ``xi_hat = (d_x, d_z, theta)``: the displacement ``d`` of the object
centre over one frame and the turn ``theta`` about it (`se2.recentre`).
Extrapolation repeats that step in the object's own frame, always re-centred
on the current predicted centre, so the displacement turns with the object:
a constant-turn-rate path (a straight line when ``theta = 0``).

Forward from the centre ``c_0`` of a tracklet's last frame, step ``k`` moves
the centre by ``R(k theta) d``; backward from the centre of a tracklet's first
frame (``d`` the step leaving it), step ``k`` moves it by ``-R(-k theta) d``.
The object's rotation since step 0 is ``k theta`` (times the direction's
sign), returned beside the centres.

Everything is batched over leading axes, jit-compiled and differentiable in
``xi_hat``, the centre and the covariances.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .linalg3 import det2
from .se2 import rotate


def constant_turn_path(step: Float[Array, "*ends 3"], centre: Float[Array, "*ends 2"], k: Int[Array, " k"],
                       backward: bool) -> tuple[Float[Array, "*ends k 2"], Float[Array, "*ends k"]]:
    """Centres and turns after k repetitions of an object-centric step, always re-centred.

    Forward, step j moves the centre by ``R(j theta) d``; backward (``d`` the
    step leaving the end) by ``-R(-j theta) d``: step k's centre is the sum of
    the first k moves, in closed form per k (no cumulative sum, so any k).
    """
    sign = -1.0 if backward else 1.0
    theta = step[..., None, 2]  # (*ends, 1)
    kf = k.astype(step.dtype)
    turn = sign * kf * theta  # (*ends, K)
    # sum_{j=1..k} R(sign j theta) d = R(sign (k+1) theta / 2) d * sin(k theta / 2) / sin(theta / 2)
    half = 0.5 * theta
    small = jnp.abs(half) < 1e-4
    safe = jnp.where(small, 1.0, jnp.sin(half))
    gain = jnp.where(small, kf * (1.0 - (kf**2 - 1.0) * half**2 / 6.0), jnp.sin(kf * half) / safe)
    mid = sign * (kf + 1.0) * half
    d = jnp.broadcast_to(step[..., None, :2], turn.shape + (2,))
    moved = sign * gain[..., None] * rotate(jnp.cos(mid), jnp.sin(mid), d)
    return centre[..., None, :] + moved, turn


@partial(jax.jit, static_argnames=("steps", "backward"))
def extrapolate(
    xi_hat: Float[Array, "*b 3"], centre: Float[Array, "*b 2"], steps: int, backward: bool = False
) -> tuple[Float[Array, "*b k 2"], Float[Array, "*b k"]]:
    """Predicted bird's-eye centres and headings for steps ``0 .. steps``.

    Returns ``(centres, turns)``: ``centres[..., k, :]`` is the centre after k
    steps (``k = 0`` is ``centre`` itself) and ``turns[..., k]`` the object's
    rotation since step 0 (``k theta``, negated backward): `constant_turn_path`
    at ``k = 0 .. steps``, the path of `motion_model.ConstantTurn`.
    """
    return constant_turn_path(xi_hat, centre, jnp.arange(steps + 1), backward)


def inverse_quadratic(d: Float[Array, "*b 2"], s: Float[Array, "*b 2 2"]) -> tuple[Float[Array, "*b"], Float[Array, "*b"]]:
    """``(d^T S^-1 d, det S)`` for 2x2 ``S``, the inverse in closed form: ``d^T adj(S) d / det(S)``."""
    det = det2(s)
    q = (s[..., 1, 1] * d[..., 0] ** 2 - (s[..., 0, 1] + s[..., 1, 0]) * d[..., 0] * d[..., 1] + s[..., 0, 0] * d[..., 1] ** 2) / det
    return q, det


@jax.jit
def mahalanobis(
    a: Float[Array, "*b 2"], cov_a: Float[Array, "*b 2 2"], b: Float[Array, "*b 2"], cov_b: Float[Array, "*b 2 2"]
) -> Float[Array, "*b"]:
    """Mahalanobis distance of two uncertain positions: ``sqrt(d^T (S_a + S_b)^-1 d)``.

    Differentiable everywhere: at (or numerically at) zero distance the square root's derivative is
    infinite, so there the distance is 0 with gradient 0 (a subgradient), never NaN; ``q`` under the
    smallest normal number of its dtype counts as zero.  Where ``S_a + S_b`` is not positive definite
    (no uncertainty at all, say) the positions are at distance 0 if they coincide and infinitely far
    apart otherwise, with gradient 0."""
    d, s = a - b, cov_a + cov_b
    det = det2(s)
    posed = (det > 0) & (s[..., 0, 0] > 0)
    q, _ = inverse_quadratic(d, jnp.where(posed[..., None, None], s, jnp.eye(2, dtype=s.dtype)))
    positive = q > jnp.finfo(q.dtype).tiny
    dist = jnp.where(positive, jnp.sqrt(jnp.where(positive, q, 1.0)), 0.0)
    apart = jnp.any(d != 0, axis=-1)
    return jnp.where(posed, dist, jnp.where(apart, jnp.inf, 0.0))
