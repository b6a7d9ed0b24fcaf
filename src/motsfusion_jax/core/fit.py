"""Batched bird's-eye rigid-motion fitting: every frame pair of a sequence in one call.

For each pair b, find ``xi_b`` in se(2) minimising

    sum_i w_bi || SE2.exp(xi_b).apply(src_bi) - dst_bi ||^2

over the valid points i (MOTSFusion stage 3, step 4), or, given a 2x2
information matrix per point, the whitened ``sum_i w_bi r_bi^T Lambda_bi r_bi``
of the same residuals.  What does the work depends on the objective:

* plain (the paper's fit): the exact minimiser in closed form, the weighted 2D
  Procrustes solution, vmapped over the pairs and differentiated by plain
  autodiff.  No iteration is needed: it *is* the least-squares optimum.
* whitened (``information``): no closed form exists.  optimistix's
  Gauss-Newton solves each pair on its own (``jax.vmap`` over a per-pair
  ``optx.least_squares``, so each pair stops on its own convergence test and
  its result does not depend on the rest of its batch), started from the
  relaxed closed form and differentiated with optimistix's implicit adjoint.
* robust (``robust="huber"`` / ``"cauchy"``): iteratively reweighted rounds in
  a ``lax.fori_loop``, each round the plain closed form or the whitened
  Gauss-Newton solve with the new weights.

Numerics: each pair is expressed about the weighted centroid ``c`` of its
source points before fitting, which decouples rotation from translation
(points may be 60 m from the world origin while the object is 4 m long).  The
result is mapped back exactly with the adjoint of the translation by ``c``,
which is linear, so the covariance maps back exactly too.
"""

from __future__ import annotations

from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from .checks import bool_array, check_positive, finite_rows, real_array
from .compilation import bucket
from .linalg3 import (
    add_damping,
    backward_substitute_transposed,
    cholesky_small,
    forward_substitute,
    inv_spd3,
    solve_spd3,
    spd_pivots_ok,
)
from .se2 import SE2
from .settings import FitConfig, Init, RobustLoss

#: A pair needs at least this many valid points to be fitted.
MIN_POINTS = 3
#: `fit_se2` called outside a trace pads its pairs to a power of two, at least this many (64, 128, 256, ...):
#: a user's batches of every size share a few compiled fits (each costs seconds to compile on a CPU).
FIT_BUCKET = 64



class Se2Fit(eqx.Module):
    """Per-pair result of `fit_se2` (leading dimensions = the pairs' batch shape).

    Attributes:
        xi: se(2) motion ``(rho_x, rho_z, theta)`` mapping source to destination
            points; the identity (zeros) where ``valid`` is False.
        rms: weighted root-mean-square point distance after the fit (metres).
        residual_norm: unweighted ``sqrt(sum_i |r_i|^2)`` over the valid points,
            the quantity the released code thresholds (its fit objective).
        reduced_chi2: ``sum_i w_i r_i^T Lambda_i r_i / (2 n - 3)``, the fit's
            objective per degree of freedom (``Lambda_i = I`` without
            ``information``: squared metres); about 1 when the information
            matrices are the true inverse covariances of the residuals.
        num_points: number of valid points used.
        covariance: 3x3 covariance of ``xi``, ``sigma^2 (J^T W J)^-1`` with
            ``sigma^2`` = ``reduced_chi2`` and ``W`` the weights times the
            information matrices; zeros where not valid.
        valid: at least 3 valid points and a well-posed normal matrix.
        converged: valid, and the final Gauss-Newton step is below tolerance.
    """

    xi: Float[Array, "*pairs 3"]
    rms: Float[Array, "*pairs"]
    residual_norm: Float[Array, "*pairs"]
    reduced_chi2: Float[Array, "*pairs"]
    num_points: Int[Array, "*pairs"]
    covariance: Float[Array, "*pairs 3 3"]
    valid: Bool[Array, "*pairs"]
    converged: Bool[Array, "*pairs"]

    @property
    def transform(self) -> SE2:
        return SE2.exp(self.xi)


def fit_se2(
    points_src: Float[Array, "*pairs points dim"],
    points_dst: Float[Array, "*pairs points dim"],
    valid: Bool[Array, "*pairs points"] | None = None,
    weights: Float[Array, "*pairs points"] | None = None,
    information: Float[Array, "*pairs points 2 2"] | None = None,
    *,
    robust: RobustLoss = FitConfig.robust,
    robust_scale: float = FitConfig.robust_scale,
    robust_iterations: int = FitConfig.robust_iterations,
    max_steps: int = FitConfig.max_steps,
    rtol: float | None = FitConfig.rtol,
    atol: float | None = FitConfig.atol,
    init: Init = FitConfig.init,
) -> Se2Fit:
    """Fit the bird's-eye rigid motion of every pair in one jit-compiled call.

    Args:
        points_src: points at frame t, padded to a common length; ``dim`` is 2
            for (x, z) or 3 for (x, y, z), whose height y is ignored.  Metres.
        points_dst: the corresponding points at frame t+1, same shape.
        valid: which entries are real correspondences (default: all).  Points
            with NaN or inf coordinates or non-positive weight are invalid.
        weights: non-negative per-point weights (default: 1).
        information: optional per-point 2x2 information matrix (inverse
            covariance) of the bird's-eye residual in (x, z), 1/m^2: the fit
            then minimises ``sum_i w_i r_i^T Lambda_i r_i``.  Stereo points
            are far less certain along the viewing ray than across it, so
            whitening stops the noisy depth direction from dominating the
            turn of a distant object.  Points whose matrix is not finite and
            positive definite are invalid.
        robust: ``None`` for plain least squares (the paper), or ``"huber"`` /
            ``"cauchy"`` for iteratively reweighted least squares
            (``robust_iterations`` rounds; differentiated through every round).
        robust_scale: scale of the robust loss, metres of point distance
            (with ``information``: standard deviations, the Mahalanobis length);
            traced like ``rtol`` and ``atol``, so it may be a ``jit``, ``vmap``
            or ``grad`` argument (checked positive only when concrete).
        robust_iterations: reweighting rounds after the initial plain fit.
        max_steps: Gauss-Newton step limit for each whitened solve.
        rtol, atol: Gauss-Newton termination tolerances on xi (metres and
            radians) and on the per-point residual scale (metres); default
            1e-5 in float32 (its rounding floor for metre-scale
            coordinates is a few 1e-6) and 1e-11 in float64.  They are
            traced: changing them does not compile again.
        init: Gauss-Newton start of the whitened solves: ``"closed_form"``,
            the relaxed minimiser projected onto a rotation (each solve then
            ends after a few steps), or ``"zero"``, the identity, where the
            released code starts.  The plain fit needs no start.

    Returns:
        An `Se2Fit` with the pairs' batch shape.  Pairs with fewer than 3 valid
        points return the identity with ``valid=False``; no output is NaN.

    Called outside a trace, the pairs are padded to the next of 64, 128, 256,
    ... (`FIT_BUCKET`) and the padding cut off again, so batches of every size
    share a few compiled fits; inside a caller's ``jit`` or ``vmap`` the fit
    compiles with the caller's shapes.
    """
    src = real_array("points_src", points_src, (None, None))
    dst = real_array("points_dst", points_dst, (None, None))
    if src.shape[-1] not in (2, 3):
        raise ValueError(
            f"points_src must have shape (..., points, 2) or (..., points, 3), got {tuple(src.shape)}"
        )
    if dst.shape != src.shape:
        raise ValueError(
            f"points_dst must have the shape of points_src {tuple(src.shape)}, got {tuple(dst.shape)}"
        )
    batch_shape, n_points = src.shape[:-2], src.shape[-2]
    valid = (
        jnp.ones(src.shape[:-1], bool) if valid is None else bool_array("valid", valid, src.shape[:-1])
    )
    if weights is not None:  # None: every point weighs 1 (made inside the compiled fit)
        weights = real_array("weights", weights, src.shape[-2:-1])
        if weights.shape != src.shape[:-1]:
            raise ValueError(f"weights must have shape {tuple(src.shape[:-1])}, got {tuple(weights.shape)}")
    if information is not None:
        information = real_array("information", information, (2, 2))
        if information.shape != src.shape[:-1] + (2, 2):
            raise ValueError(
                f"information must have shape {tuple(src.shape[:-1]) + (2, 2)}, got {tuple(information.shape)}"
            )
    if robust not in (None, "huber", "cauchy"):
        raise ValueError(f"robust must be None, 'huber' or 'cauchy', got {robust!r}")
    if init not in ("closed_form", "zero"):
        raise ValueError(f"init must be 'closed_form' or 'zero', got {init!r}")
    check_positive("robust_scale", robust_scale)
    dtype = jnp.result_type(src, dst, *(() if weights is None else (weights,)), *(() if information is None else (information,)))
    default_tol = 1e-11 if dtype == jnp.float64 else 1e-5
    rtol = default_tol if rtol is None else rtol
    atol = default_tol if atol is None else atol
    # (x, z) of 3D points are taken and the default weights made inside the compiled fit: done
    # here, on arrays outside a trace, each would be a program of its own to compile per shape
    flat = lambda a, tail: a.astype(dtype).reshape((-1,) + tail)
    n_pairs = int(np.prod(batch_shape, dtype=np.int64))
    # outside a trace the pairs are padded to a power of two (`FIT_BUCKET`), so that batches of any size
    # share a few compiled fits; padding has no valid point and is cut off again
    traced = any(isinstance(a, jax.core.Tracer) for a in (src, dst, valid, weights, information))
    rows = n_pairs if traced else bucket(n_pairs, FIT_BUCKET)
    grow = lambda a: a if a is None or rows == n_pairs else jnp.concatenate([a, jnp.zeros((rows - n_pairs,) + a.shape[1:], a.dtype)])
    result = _fit_se2_flat(
        grow(flat(src, (n_points, src.shape[-1]))),
        grow(flat(dst, (n_points, src.shape[-1]))),
        grow(valid.reshape(-1, n_points)),
        grow(None if weights is None else flat(weights, (n_points,))),
        grow(None if information is None else flat(information, (n_points, 2, 2))),
        *(_scalar(v, dtype) for v in (robust_scale, rtol, atol)),
        robust=robust,
        robust_iterations=int(robust_iterations) if robust else 0,
        max_steps=int(max_steps),
        init=init,
    )
    cut = (lambda a: a) if rows == n_pairs else (lambda a: a[:n_pairs])
    return jax.tree_util.tree_map(lambda a: cut(a).reshape(batch_shape + a.shape[1:]), result)


def _scalar(value, dtype):
    """A traced parameter of the fit as a 0-d array of ``dtype``: JAX values converted by JAX, other
    numbers by NumPy (``jnp.asarray`` would compile a conversion program in every process)."""
    if isinstance(value, (jax.Array, jax.core.Tracer)):
        return jnp.asarray(value, dtype)
    return np.asarray(value, dtype)


# --------------------------------------------------------------------------- core
#
# Exact compression of a pair's residuals.  About a centre c, with a_i = src_i - c
# and b_i = dst_i - c, the residual R a_i + t - b_i is linear in
# u = (t_x, t_z, cos(theta), sin(theta)):  A_i u - b_i  with  A_i = [I | a_i | a_i_perp],
# because R a = cos(theta) a + sin(theta) a_perp.  The weighted objective
#
#     sum_i w_i (A_i u - b_i)^T Lambda_i (A_i u - b_i) = u^T G u - 2 h^T u + const
#
# (Lambda_i = I unless a per-point information matrix is given) is therefore
# fixed by the 4x4 matrix G = sum w A^T Lambda A and the 4-vector h = sum w A^T Lambda b.
# With G / W = U^T U (W the total weight), the four numbers  U u - U^-T h / W
# have the same sum of squares (up to a constant and the factor 1 / W), the
# same J^T J and the same J^T r as the full residual for every xi, hence the
# same Gauss-Newton iterates.  Each solve costs one pass over the points for
# these moments, and every Gauss-Newton step is O(1) per pair.
#
# Without information matrices, about the weighted centroid G is diagonal,
# diag(W, W, S, S) with S = sum w |a|^2, and h = (W b_mean, alpha, beta) with
# alpha = sum w a.b and beta = sum w (a x b): the objective is
# const + W |t - b_mean|^2 - 2 (alpha cos(theta) + beta sin(theta)), minimised
# exactly by theta = atan2(beta, alpha) and t = b_mean (2D Procrustes).
#
# Every residual function below works on one pair or on a batch of them
# (leading dimensions), so the same code serves the per-pair solves and the
# batched summary.


class _Moments(eqx.Module):
    """Sufficient statistics of each pair's weighted residuals, isotropic points."""

    centre: Float[Array, "*pairs 2"]  # weighted centroid of the source points
    sqrt_total: Float[Array, "*pairs"]  # sqrt(W)
    dst_mean: Float[Array, "*pairs 2"]  # weighted mean of b = dst - centre
    sqrt_spread: Float[Array, "*pairs"]  # sqrt(S)
    alpha: Float[Array, "*pairs"]
    beta: Float[Array, "*pairs"]

    def residuals(self, xi_c):
        """The compressed residuals divided by sqrt(W): metres whatever the number of points."""
        T = SE2.exp(xi_c)
        scale = self.sqrt_spread * self.sqrt_total
        safe_scale = jnp.where(scale > 0, scale, 1.0)
        spread = self.sqrt_spread**2
        rot_c = (spread * jnp.cos(T.theta) - self.alpha) / safe_scale
        rot_s = (spread * jnp.sin(T.theta) - self.beta) / safe_scale
        trans = jnp.where(self.sqrt_total[..., None] > 0, T.translation - self.dst_mean, 0.0)
        return jnp.concatenate([trans, rot_c[..., None], rot_s[..., None]], axis=-1)

    def minimiser(self):
        """The exact weighted least-squares motion about the centre (differentiable; the identity without points)."""
        has = self.alpha**2 + self.beta**2 > 0
        theta = jnp.arctan2(jnp.where(has, self.beta, 0.0), jnp.where(has, self.alpha, 1.0))
        return SE2(theta, self.dst_mean).log()


class _InformationMoments(eqx.Module):
    """The same with a 2x2 information matrix per point: the general 4x4 form."""

    centre: Float[Array, "*pairs 2"]  # the centre the pair is expressed about
    sqrt_total: Float[Array, "*pairs"]  # sqrt(W), W = sum of w times half the information's trace
    factor: Float[Array, "*pairs 4 4"]  # U, upper triangular, U^T U = G / W
    target: Float[Array, "*pairs 4"]  # U^-T h / W
    relaxed: Float[Array, "*pairs 4"]  # G^-1 h: the minimiser over u without cos^2 + sin^2 = 1

    def residuals(self, xi_c):
        T = SE2.exp(xi_c)
        u = jnp.concatenate([T.translation, jnp.cos(T.theta)[..., None], jnp.sin(T.theta)[..., None]], -1)
        return jnp.einsum("...ij,...j->...i", self.factor, u) - self.target

    def start(self):
        """The relaxed minimiser projected onto the unit circle: the Gauss-Newton start."""
        theta = jnp.arctan2(self.relaxed[..., 3], self.relaxed[..., 2])
        return jax.lax.stop_gradient(SE2(theta, self.relaxed[..., :2]).log())


def _moments(src, dst, w) -> _Moments:
    """Sufficient statistics of each pair's weighted residuals.

    ``src`` and ``dst`` are ``(x, z)`` tuples of ``(pairs, points)`` arrays:
    coordinate-major layout keeps every pass over the points contiguous.
    """
    (sx, sz), (dx, dz) = src, dst
    total = jnp.sum(w, axis=-1)
    safe_total = jnp.where(total > 0, total, 1.0)
    centre = jnp.stack([jnp.sum(w * sx, -1), jnp.sum(w * sz, -1)], -1) / safe_total[:, None]
    ax, az = sx - centre[:, :1], sz - centre[:, 1:]
    bx, bz = dx - centre[:, :1], dz - centre[:, 1:]
    spread = jnp.sum(w * (ax * ax + az * az), axis=-1)
    alpha = jnp.sum(w * (ax * bx + az * bz), axis=-1)
    beta = jnp.sum(w * (ax * bz - az * bx), axis=-1)
    dst_mean = jnp.stack([jnp.sum(w * bx, -1), jnp.sum(w * bz, -1)], -1) / safe_total[:, None]
    return _Moments(centre, _safe_sqrt(total), dst_mean, _safe_sqrt(spread), alpha, beta)


def _information_moments(src, dst, w, info) -> _InformationMoments:
    """`_moments` with a 2x2 information matrix per point: ``info`` is ``(xx, xz, zz)``.

    The centre is the centroid weighted by ``w`` times half the trace of each
    information matrix (any centre is exact; this one keeps G well scaled).
    """
    (sx, sz), (dx, dz) = src, dst
    lxx, lxz, lzz = info
    omega = w * 0.5 * (lxx + lzz)
    total = jnp.sum(omega, axis=-1)
    safe_total = jnp.where(total > 0, total, 1.0)
    centre = jnp.stack([jnp.sum(omega * sx, -1), jnp.sum(omega * sz, -1)], -1) / safe_total[:, None]
    ax, az = sx - centre[:, :1], sz - centre[:, 1:]
    bx, bz = dx - centre[:, :1], dz - centre[:, 1:]
    # the columns of A_i (each a 2-vector per point): e_x, e_z, a, a_perp; and b
    cols = ((1.0, 0.0), (0.0, 1.0), (ax, az), (-az, ax))
    lam = lambda v: (lxx * v[0] + lxz * v[1], lxz * v[0] + lzz * v[1])
    dot = lambda u, v: jnp.sum(w * (u[0] * v[0] + u[1] * v[1]), axis=-1)
    lam_cols = [lam(c) for c in cols]
    gram = jnp.stack([jnp.stack([dot(lam_cols[i], cols[j]) for j in range(4)], -1) for i in range(4)], -2)
    h = jnp.stack([dot(lam_cols[i], (bx, bz)) for i in range(4)], -1)
    has = total > 0
    gram = jnp.where(has[:, None, None], gram / safe_total[:, None, None], jnp.eye(4, dtype=gram.dtype))
    h = jnp.where(has[:, None], h / safe_total[:, None], 0.0)
    lower = cholesky_small(gram)
    target = forward_substitute(lower, h)
    relaxed = backward_substitute_transposed(lower, target)
    return _InformationMoments(centre, _safe_sqrt(total), jnp.swapaxes(lower, -1, -2), target, relaxed)


def _squared_distances(xi, src, dst, info=None):
    """``|T(src_i) - dst_i|^2`` for every point, coordinate-major inputs; with
    ``info = (xx, xz, zz)`` the squared Mahalanobis length ``r^T Lambda r`` instead."""
    (sx, sz), (dx, dz) = src, dst
    T = SE2.exp(xi)
    c, s = jnp.cos(T.theta)[:, None], jnp.sin(T.theta)[:, None]
    ex = c * sx - s * sz + T.translation[:, :1] - dx
    ez = s * sx + c * sz + T.translation[:, 1:] - dz
    if info is None:
        return ex * ex + ez * ez
    lxx, lxz, lzz = info
    return lxx * ex * ex + 2 * lxz * ex * ez + lzz * ez * ez


def _robust_weights(dist, robust, scale):
    if robust == "huber":
        return jnp.where(dist <= scale, 1.0, scale / jnp.maximum(dist, scale))
    return 1.0 / (1.0 + (dist / scale) ** 2)  # cauchy


def _safe_sqrt(x):
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def _translation_adjoint(offset: Float[Array, "pairs 2"]) -> Float[Array, "pairs 3 3"]:
    """Ad of the pure translation by ``offset``: conjugates a motion into a shifted frame."""
    return SE2(jnp.zeros_like(offset[:, 0]), offset).adjoint()


def _gauss_newton(m: _InformationMoments, init, max_steps, rtol, atol):
    """Each pair's whitened least-squares motion about its centre, one optimistix solve per pair.

    ``jax.vmap`` over a per-pair ``optx.least_squares``: each pair runs its
    own termination test (a finished pair is held while others go on), so its
    result does not depend on the other pairs of the batch.
    """
    # The iterates' 3x3 normal equations are solved by Cholesky (the converged
    # value does not depend on their rounding); the implicit adjoint keeps
    # optimistix's default solver, QR on the Jacobian, for accurate gradients.
    solver = optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=lx.Normal(lx.Cholesky()))

    def one(moments, xi0):
        residuals = lambda xi, mo: mo.residuals(xi)
        sol = optx.least_squares(residuals, solver, xi0, args=moments, max_steps=max_steps, throw=False)
        return sol.value

    xi0 = m.start() if init == "closed_form" else jnp.zeros_like(m.relaxed[..., :3])
    return jax.vmap(one)(m, xi0)


def _solve_weighted(src, dst, w, info, init, max_steps, rtol, atol):
    """One weighted least-squares solve; returns (world xi, centred xi, moments)."""
    if info is None:
        m = _moments(src, dst, w)
        xi_c = m.minimiser()
    else:
        m = _information_moments(src, dst, w, info)
        xi_c = _gauss_newton(m, init, max_steps, rtol, atol)
    return jnp.einsum("bij,bj->bi", _translation_adjoint(m.centre), xi_c), xi_c, m


@partial(jax.jit, static_argnames=("robust", "robust_iterations", "max_steps", "init"))
def _fit_se2_flat(src, dst, valid, weights, information, robust_scale, rtol, atol, *, robust, robust_iterations, max_steps, init):
    if src.shape[-1] == 3:  # 3D points: their (x, z)
        src, dst = src[..., ::2], dst[..., ::2]
    if weights is None:
        weights = jnp.ones(src.shape[:-1], src.dtype)
    valid = valid & finite_rows(src) & finite_rows(dst) & jnp.isfinite(weights) & (weights > 0)
    info = None
    if information is not None:
        # the symmetric part is what the fit uses: that is the matrix that must be positive definite
        sym = 0.5 * (information + jnp.swapaxes(information, -1, -2))
        valid = valid & _positive_definite2(sym)
        # (xx, xz, zz), the identity at invalid points
        info = tuple(jnp.where(valid, sym[..., i, j], float(i == j)) for i, j in ((0, 0), (0, 1), (1, 1)))
    w = jnp.where(valid, weights, 0.0)
    # coordinate-major (x, z) tuples, zero at invalid points so nothing non-finite flows on
    src = tuple(jnp.where(valid, src[..., k], 0.0) for k in range(2))
    dst = tuple(jnp.where(valid, dst[..., k], 0.0) for k in range(2))
    solve = lambda weights_: _solve_weighted(src, dst, weights_, info, init, max_steps, rtol, atol)

    xi, xi_c, m = solve(w)
    w_eff = w
    if robust_iterations:
        # Reweighting rounds in a loop; gradients flow through every round, so
        # they are the derivative of the returned motion itself.
        reweight = lambda xi_: w * _robust_weights(_safe_sqrt(_squared_distances(xi_, src, dst, info)), robust, robust_scale)
        xi_prev = jax.lax.fori_loop(0, robust_iterations - 1, lambda _, x: solve(reweight(x))[0], xi)
        w_eff = reweight(xi_prev)
        xi, xi_c, m = solve(w_eff)

    return _summarise(xi, xi_c, m, src, dst, valid, w_eff, info, rtol, atol)


def _positive_definite2(a):
    """True where each symmetric 2x2 matrix is finite and positive definite."""
    finite = jnp.all(jnp.isfinite(a), axis=(-2, -1))
    a = jnp.where(finite[..., None, None], a, 0.0)
    det = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    return finite & (a[..., 0, 0] > 0) & (det > 0)


def _summarise(xi, xi_c, m, src, dst, valid, w_eff, info, rtol, atol):
    sq = jnp.where(valid, _squared_distances(xi, src, dst), 0.0)
    n = jnp.sum(valid, axis=-1)
    sum_w = jnp.sum(w_eff, axis=-1)
    rms = _safe_sqrt(jnp.sum(w_eff * sq, axis=-1) / jnp.where(sum_w > 0, sum_w, 1.0))
    whitened = sq if info is None else jnp.where(valid, _squared_distances(xi, src, dst, info), 0.0)
    weighted_ss = jnp.sum(w_eff * whitened, axis=-1)
    residual_norm = _safe_sqrt(jnp.sum(sq, axis=-1))

    # each pair's 4x3 Jacobian of the compressed residuals at the solution
    r, lin = jax.linearize(m.residuals, xi_c)
    unit = jnp.eye(3, dtype=xi_c.dtype)
    jac = jnp.stack([lin(jnp.broadcast_to(unit[k], xi_c.shape)) for k in range(3)], axis=-1)  # (pairs, 4, 3)
    gram = jnp.einsum("bmi,bmj->bij", jac, jac)  # J^T W J / W of the full residual
    step = solve_spd3(add_damping(gram), jnp.einsum("bmi,bm->bi", jac, r))

    # sigma^2 (J^T W J)^-1 = (weighted_ss / dof) (W gram)^-1, undamped where well posed
    well_posed = spd_pivots_ok(gram)
    dof = jnp.maximum(2 * n - 3, 1).astype(xi.dtype)
    total = m.sqrt_total**2
    reduced_chi2 = weighted_ss / dof
    variance = weighted_ss / (dof * jnp.where(total > 0, total, 1.0))  # reduced_chi2 / W
    gram_inv = inv_spd3(jnp.where(well_posed[:, None, None], gram, jnp.eye(3, dtype=gram.dtype)))
    ad = _translation_adjoint(m.centre)
    cov = ad @ (variance[:, None, None] * gram_inv) @ jnp.swapaxes(ad, -1, -2)

    ok = (n >= MIN_POINTS) & well_posed
    ok = ok & jnp.all(jnp.isfinite(xi), axis=-1) & jnp.all(jnp.isfinite(cov), axis=(-2, -1))
    tol = atol + rtol * jnp.max(jnp.abs(xi_c), axis=-1)
    converged = ok & (jnp.max(jnp.abs(step), axis=-1) <= 10 * tol)
    zero = lambda a: jnp.where(ok.reshape(ok.shape + (1,) * (a.ndim - 1)), a, 0.0)
    return Se2Fit(
        xi=zero(xi),
        rms=zero(rms),
        residual_norm=zero(residual_norm),
        reduced_chi2=zero(reduced_chi2),
        num_points=n.astype(jnp.int32),
        covariance=zero(cov),
        valid=ok,
        converged=converged,
    )
