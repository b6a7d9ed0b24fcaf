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
  its result does not depend on the rest of its batch), started near the
  optimum (the heading's minimiser with the translation eliminated, a few
  Newton steps on one angle) and differentiated with optimistix's implicit
  adjoint.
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
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from .checks import bool_array, check_positive, real_array
from .compilation import bucket
from .linalg3 import (
    add_damping,
    cholesky_small,
    det2,
    forward_substitute,
    inv_spd3,
    small_matmul,
    small_matvec,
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
            or ``grad`` argument (checked when it is concrete, and by the
            compiled fit, with an error, when it is traced).
        robust_iterations: reweighting rounds after the initial plain fit.
        max_steps: Gauss-Newton step limit for each whitened solve.
        rtol, atol: Gauss-Newton termination tolerances on xi (metres and
            radians) and on the per-point residual scale (metres); default
            1e-5 in float32 (its rounding floor for metre-scale
            coordinates is a few 1e-6) and 1e-11 in float64.  They are
            traced: changing them does not compile again.
        init: Gauss-Newton start of the whitened solves: ``"closed_form"``,
            the relaxed minimiser projected onto a rotation and refined by a
            few Newton steps on the heading (each solve then ends after a step
            or two), or ``"zero"``, the identity, where the released code
            starts.  The plain fit needs no start.

    Returns:
        An `Se2Fit` with the pairs' batch shape.  Pairs with fewer than 3 valid
        points return the identity with ``valid=False``; no output is NaN.

    Called outside a trace, the pairs are padded to the next of 64, 128, 256,
    ... (`FIT_BUCKET`) and the padding cut off again, so batches of every size
    share a few compiled fits; inside a caller's ``jit`` or ``vmap`` the fit
    compiles with the caller's shapes.
    """
    src = real_array("points_src", points_src, (None, None), keep_numpy=True)
    dst = real_array("points_dst", points_dst, (None, None), keep_numpy=True)
    if src.shape[-1] not in (2, 3):
        raise ValueError(
            f"points_src must have shape (..., points, 2) or (..., points, 3), got {tuple(src.shape)}"
        )
    if dst.shape != src.shape:
        raise ValueError(
            f"points_dst must have the shape of points_src {tuple(src.shape)}, got {tuple(dst.shape)}"
        )
    batch_shape, n_points = src.shape[:-2], src.shape[-2]
    if valid is not None:
        valid = bool_array("valid", valid, src.shape[:-1], keep_numpy=True)
    if weights is not None:  # None: every point weighs 1 (made inside the compiled fit)
        weights = real_array("weights", weights, src.shape[-2:-1], keep_numpy=True)
        if weights.shape != src.shape[:-1]:
            raise ValueError(f"weights must have shape {tuple(src.shape[:-1])}, got {tuple(weights.shape)}")
    if information is not None:
        information = real_array("information", information, (2, 2), keep_numpy=True)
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
    n_pairs = int(np.prod(batch_shape, dtype=np.int64))
    # outside a trace the pairs are padded to a bucket (`fit_rows`), so that batches of any size share a
    # few compiled fits; padding has no valid point and is cut off again.  NumPy inputs are padded by
    # NumPy before they are transferred, JAX arrays by JAX (a copy: a batch of a bucket's size has none);
    # (x, z) of 3D points are taken and the default mask and weights made inside the compiled fit: done
    # here, on arrays outside a trace, each would be a program of its own to compile per shape
    traced = any(isinstance(a, jax.core.Tracer) for a in (src, dst, valid, weights, information))
    rows = n_pairs if traced else fit_rows(n_pairs)

    def prepare(a, tail, cast=True):
        if a is None:
            return None
        if isinstance(a, np.ndarray):  # the checks leave NumPy inputs NumPy and make the rest JAX arrays
            a = np.asarray(a, dtype if cast else None).reshape((n_pairs,) + tail)
            if rows != n_pairs:
                a = np.concatenate([a, np.zeros((rows - n_pairs,) + tail, a.dtype)])
            return jax.device_put(a)
        a = (a.astype(dtype) if cast else a).reshape((n_pairs,) + tail)
        return a if rows == n_pairs else jnp.concatenate([a, jnp.zeros((rows - n_pairs,) + tail, a.dtype)])

    if valid is None:  # every point valid (made on the host: no program to compile)
        valid = np.ones((n_pairs, n_points), bool)
    result = _fit_se2_flat(
        prepare(src, (n_points, src.shape[-1])),
        prepare(dst, (n_points, src.shape[-1])),
        prepare(valid, (n_points,), cast=False),
        prepare(weights, (n_points,)),
        prepare(information, (n_points, 2, 2)),
        *(_scalar(v, dtype) for v in (robust_scale, rtol, atol)),
        robust=robust,
        robust_iterations=int(robust_iterations) if robust else 0,
        max_steps=int(max_steps),
        init=init,
    )
    if rows == n_pairs and result.xi.shape[:-1] == batch_shape:
        return result
    return _cut(result, n_pairs=n_pairs, batch_shape=tuple(batch_shape))


@partial(jax.jit, static_argnames=("n_pairs", "batch_shape"))
def _cut(result: Se2Fit, *, n_pairs: int, batch_shape: tuple) -> Se2Fit:
    """The real pairs of a padded fit in the caller's batch shape: one small program per batch size
    (slicing each field outside a program would compile one per field)."""
    return jax.tree_util.tree_map(lambda a: a[:n_pairs].reshape(batch_shape + a.shape[1:]), result)


def fit_rows(n: int) -> int:
    """The number of rows `fit_se2` pads ``n`` pairs to outside a trace.

    Powers of two from `FIT_BUCKET` (64) to 4096 (as `compilation.bucket`), then
    quarter-octave steps (5120, 6144, 7168, 8192, 10240, ...): a large batch is
    padded by at most a quarter of its size, and a few more compiled fits
    serve the sizes above 4096.  Every power of two is a bucket, so the
    tracker's batches (padded to powers of two) are fitted as they are.
    """
    size = bucket(n, FIT_BUCKET)
    if size <= 4096:
        return size
    step = size // 8  # size is the next power of two: steps of a quarter of the octave below it
    return -(-n // step) * step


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
# same Gauss-Newton iterates, and every Gauss-Newton step is O(1) per pair.
#
# Without information matrices, about the weighted centroid G is diagonal,
# diag(W, W, S, S) with S = sum w |a|^2, and h = (W b_mean, alpha, beta) with
# alpha = sum w a.b and beta = sum w (a x b): the objective is
# const + W |t - b_mean|^2 - 2 (alpha cos(theta) + beta sin(theta)), minimised
# exactly by theta = atan2(beta, alpha) and t = b_mean (2D Procrustes).
#
# One pass over the points per solve.  G and h are sums of per-point products,
# so they can be gathered in the same pass as the centre c they are taken about:
# each pair's points are first shifted by one of its own points k (its first
# point marked valid), which keeps them within an object's size of the origin,
# and the sums about k are then moved to c exactly (the shift enters G and h
# through a handful of products of per-pair sums; about k the sums are of
# metre-sized numbers, so nothing cancels at the 60 m scale of the world
# coordinates).  All the sums of a pass are one variadic reduction (`_sums`):
# XLA compiles separate `jnp.sum` calls into separate loops over the points.
# A plain fit reads its points twice (the moments, then the residuals for the
# summary), a robust fit once more per reweighting round.
#
# Every residual function below works on one pair or on a batch of them
# (leading dimensions), so the same code serves the per-pair solves and the
# batched summary.  Small matrix products are written out elementwise: XLA's
# CPU backend runs a batched `dot` of 3x3 or 4x4 matrices one small matrix at a
# time, far slower than the same arithmetic fused over the batch.


@jax.custom_jvp
def _sums(*terms):
    """Each ``(pairs, points)`` term summed over the points, all in one pass (one variadic reduce)."""
    zeros = tuple(jnp.zeros((), t.dtype) for t in terms)
    add = lambda a, b: tuple(x + y for x, y in zip(a, b))
    return tuple(jax.lax.reduce(terms, zeros, add, (terms[0].ndim - 1,)))


@_sums.defjvp
def _sums_jvp(primals, tangents):
    # sums are linear; the tangents use plain sums, which reverse mode can transpose (a variadic reduce cannot)
    return _sums(*primals), tuple(jnp.sum(t, axis=-1) for t in tangents)


def _per_pair(values):
    """Per-pair values computed once, before a pass over the points uses them.

    Left to itself XLA fuses the arithmetic that makes them (a gather, a cosine) into the pass and
    repeats it at every point; the barrier keeps it out.
    """
    return jax.lax.optimization_barrier(values)


def _shift_motion(xi, offset):
    """``Ad(offset) xi``: a motion written about a frame moved by ``offset`` into the unmoved frame."""
    return jnp.stack([xi[..., 0] + offset[..., 1] * xi[..., 2], xi[..., 1] - offset[..., 0] * xi[..., 2], xi[..., 2]], -1)


def _translation_adjoint(offset: Float[Array, "pairs 2"]) -> Float[Array, "pairs 3 3"]:
    """Ad of the pure translation by ``offset`` as a matrix (for the covariance)."""
    return SE2(jnp.zeros_like(offset[..., 0]), offset).adjoint()


class _Points(NamedTuple):
    """Every pair's points, coordinate-major ``(pairs, points)`` arrays, and which of them are valid.

    ``w`` is the weight, zero where not valid; ``sym`` the symmetric part ``(xx, xz, zz)`` of the
    information matrices (None without them); ``shift`` one of each pair's own points.  The passes
    over the points take their coordinates through `shifted` (the moments) or `world` (the
    residuals): written differently, XLA fuses each into its own pass instead of storing a shared
    copy of the points (which costs a write and a read more per point and coordinate).
    """

    sx: Array
    sz: Array
    dx: Array
    dz: Array
    w: Array
    ok: Array
    sym: tuple | None
    shift: Array  # (pairs, 2)

    def shifted(self):
        """``(a_x, a_z, b_x, b_z)``: source and destination minus the shift, zero where not valid."""
        rel = lambda v, k: jnp.where(self.ok, v - self.shift[:, k : k + 1], 0.0)
        return rel(self.sx, 0), rel(self.sz, 1), rel(self.dx, 0), rel(self.dz, 1)

    def world(self):
        """The coordinates as given, zero where not valid (so that nothing non-finite flows on)."""
        keep = lambda v: jnp.where(self.ok, v, 0.0)
        return keep(self.sx), keep(self.sz), keep(self.dx), keep(self.dz)

    def information(self):
        """``(xx, xz, zz)`` of the information matrices, the identity where not valid; None without them."""
        if self.sym is None:
            return None
        return tuple(jnp.where(self.ok, v, float(i != 1)) for i, v in enumerate(self.sym))


def _points(src, dst, valid, weights, information) -> _Points:
    sx, sz, dx, dz = src[..., 0], src[..., -1], dst[..., 0], dst[..., -1]  # (x, z) of 2D or 3D points
    w = jnp.ones_like(sx) if weights is None else weights
    ok = valid & jnp.isfinite(sx) & jnp.isfinite(sz) & jnp.isfinite(dx) & jnp.isfinite(dz) & jnp.isfinite(w) & (w > 0)
    sym = None
    if information is not None:
        # the symmetric part is what the fit uses: that is the matrix that must be positive definite
        full = 0.5 * (information + jnp.swapaxes(information, -1, -2))
        ok = ok & _positive_definite2(full)
        sym = (full[..., 0, 0], full[..., 0, 1], full[..., 1, 1])
    # the first point the caller marks valid (any finite point serves: the sums are moved to the centre
    # exactly); not differentiated, since nothing depends on it
    n_points = valid.shape[-1]
    first = jnp.minimum(jnp.min(jnp.where(valid, jnp.arange(n_points), n_points), axis=-1), n_points - 1)[:, None]
    kx = jnp.take_along_axis(sx, first, axis=-1)[:, 0]
    kz = jnp.take_along_axis(sz, first, axis=-1)[:, 0]
    finite = jnp.isfinite(kx) & jnp.isfinite(kz)
    shift = _per_pair(jax.lax.stop_gradient(jnp.stack([jnp.where(finite, kx, 0.0), jnp.where(finite, kz, 0.0)], -1)))
    return _Points(sx, sz, dx, dz, jnp.where(ok, w, 0.0), ok, sym, shift)


class _Moments(eqx.Module):
    """Sufficient statistics of each pair's weighted residuals, isotropic points."""

    centre: Float[Array, "*pairs 2"]  # weighted centroid of the source points (world)
    offset: Float[Array, "*pairs 2"]  # the same in the pair's shifted frame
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

    centre: Float[Array, "*pairs 2"]  # the centre the pair is expressed about (world)
    offset: Float[Array, "*pairs 2"]  # the same in the pair's shifted frame
    sqrt_total: Float[Array, "*pairs"]  # sqrt(W), W = sum of w times half the information's trace
    factor: Float[Array, "*pairs 4 4"]  # U, upper triangular, U^T U = G / W
    target: Float[Array, "*pairs 4"]  # U^-T h / W
    start_xi: Float[Array, "*pairs 3"]  # the Gauss-Newton start (`_heading_start`), about the centre
    posed: Bool[Array, "*pairs"]  # the pair's own problem (else the identity's stands in: see `_information_moments`)

    def residuals(self, xi_c):
        T = SE2.exp(xi_c)
        u = jnp.concatenate([T.translation, jnp.cos(T.theta)[..., None], jnp.sin(T.theta)[..., None]], -1)
        return small_matvec(self.factor, u) - self.target

    def start(self):
        return jax.lax.stop_gradient(self.start_xi)


def _moments(p: _Points, w) -> _Moments:
    """One pass: each pair's weighted centroid and moments about it (weights ``w``)."""
    ax, az, bx, bz = p.shifted()
    total, sax, saz, sbx, sbz, saa, sab, sxb = _sums(
        w, w * ax, w * az, w * bx, w * bz, w * (ax * ax + az * az), w * (ax * bx + az * bz), w * (ax * bz - az * bx)
    )
    safe_total = jnp.where(total > 0, total, 1.0)
    mx, mz = sax / safe_total, saz / safe_total  # the centroid, shifted frame
    # the same moments about the centroid: sum w (a - m).(b - m) = sum w a.b - m.sum w b, and so on
    spread = jnp.maximum(saa - (sax * mx + saz * mz), 0.0)
    alpha = sab - (mx * sbx + mz * sbz)
    beta = sxb - (mx * sbz - mz * sbx)
    offset = jnp.stack([mx, mz], -1)
    dst_mean = jnp.stack([sbx / safe_total - mx, sbz / safe_total - mz], -1)
    return _Moments(p.shift + offset, offset, _safe_sqrt(total), dst_mean, _safe_sqrt(spread), alpha, beta)


def _information_moments(p: _Points, w) -> _InformationMoments:
    """`_moments` with a 2x2 information matrix per point, one pass as well.

    The centre is the centroid weighted by ``w`` times half the trace of each
    information matrix (any centre is exact; this one keeps G well scaled).
    """
    ax, az, bx, bz = p.shifted()
    lxx, lxz, lzz = (w * v for v in p.information())
    la = (lxx * ax + lxz * az, lxz * ax + lzz * az)  # w Lambda a
    lp = (lxz * ax - lxx * az, lzz * ax - lxz * az)  # w Lambda a_perp, a_perp = (-a_z, a_x)
    lb = (lxx * bx + lxz * bz, lxz * bx + lzz * bz)  # w Lambda b
    omega = 0.5 * (lxx + lzz)
    (count, gxx, gxz, gzz, ox, oz, pa0, pa1, pp0, pp1, saa, sap, spp, pb0, pb1, sab, spb) = _sums(
        p.ok.astype(lxx.dtype), lxx, lxz, lzz, omega * ax, omega * az, *la, *lp,
        ax * la[0] + az * la[1], ax * lp[0] + az * lp[1], ax * lp[1] - az * lp[0], *lb,
        bx * la[0] + bz * la[1], bx * lp[0] + bz * lp[1],
    )
    total = 0.5 * (gxx + gzz)
    has = total > 0
    safe_total = jnp.where(has, total, 1.0)
    d = (ox / safe_total, oz / safe_total)  # the centre, shifted frame
    dp = (-d[1], d[0])
    L = lambda v: (gxx * v[0] + gxz * v[1], gxz * v[0] + gzz * v[1])
    dot = lambda u, v: u[0] * v[0] + u[1] * v[1]
    ld, ldp = L(d), L(dp)
    pa, pp, pb = (pa0, pa1), (pp0, pp1), (pb0, pb1)
    # the sums about the centre: a = a_shifted - d, a_perp = a_perp_shifted - d_perp, b = b_shifted - d
    g02 = (pa[0] - ld[0], pa[1] - ld[1])
    g03 = (pp[0] - ldp[0], pp[1] - ldp[1])
    g22 = saa - 2 * dot(d, pa) + dot(d, ld)
    g23 = sap - dot(pa, dp) - dot(d, pp) + dot(d, ldp)
    g33 = spp - 2 * dot(dp, pp) + dot(dp, ldp)
    rows = (
        (gxx, gxz, g02[0], g03[0]),
        (gxz, gzz, g02[1], g03[1]),
        (g02[0], g02[1], g22, g23),
        (g03[0], g03[1], g23, g33),
    )
    gram = jnp.stack([jnp.stack(r, -1) for r in rows], -2)
    h = jnp.stack([pb[0] - ld[0], pb[1] - ld[1],
                   sab - dot(pa, d) - dot(d, pb) + dot(d, ld),
                   spb - dot(pp, d) - dot(dp, pb) + dot(dp, ld)], -1)
    gram, h = gram / safe_total[:, None, None], h / safe_total[:, None]
    # A pair that cannot be fitted (fewer than 3 points, or a heading the points do not fix: all of them
    # at one place) gets a problem that can: the identity, a strict minimum in every direction.  Its fit
    # is reported invalid either way; a problem without a minimum in the heading would make the implicit
    # adjoint's linear solve singular, and with it every gradient of the batch.
    posed = has & (count >= MIN_POINTS) & _heading_posed(gram)
    gram = jnp.where(posed[:, None, None], gram, jnp.eye(4, dtype=gram.dtype))
    h = jnp.where(posed[:, None], h, jnp.array([0.0, 0.0, 1.0, 0.0], h.dtype))
    lower = cholesky_small(gram)
    target = forward_substitute(lower, h)
    offset = jnp.stack(d, -1)
    return _InformationMoments(p.shift + offset, offset, _safe_sqrt(total), jnp.swapaxes(lower, -1, -2), target,
                               _heading_start(gram, h), posed)


#: Newton steps on the heading in `_heading_start`.
HEADING_NEWTON_STEPS = 4


def _reduced_heading(gram, h):
    """``u^T G u - 2 h^T u`` with the translation eliminated: ``t = k_vec - k_mat v`` and the objective
    ``v^T S v - 2 g^T v`` (up to a constant) in ``v = (cos(theta), sin(theta))``: ``(k_mat, k_vec, S, g)``."""
    g_tt, g_tv, g_vv = gram[..., :2, :2], gram[..., :2, 2:], gram[..., 2:, 2:]
    h_t, h_v = h[..., :2], h[..., 2:]
    det = det2(g_tt)
    inv_tt = jnp.stack([jnp.stack([g_tt[..., 1, 1], -g_tt[..., 0, 1]], -1),
                        jnp.stack([-g_tt[..., 1, 0], g_tt[..., 0, 0]], -1)], -2) / jnp.where(det > 0, det, 1.0)[..., None, None]
    k_mat, k_vec = small_matmul(inv_tt, g_tv), small_matvec(inv_tt, h_t)
    g_vt = jnp.swapaxes(g_tv, -1, -2)
    return k_mat, k_vec, g_vv - small_matmul(g_vt, k_mat), h_v - small_matvec(g_vt, k_vec)


def _heading_posed(gram, rel_tol: float = 1e-6):
    """True where the points fix the heading: the reduced 2x2 ``S`` of `_reduced_heading` is positive
    definite relative to the size of ``G`` (all points at one place make it zero)."""
    _, _, S, _ = _reduced_heading(gram, jnp.zeros(gram.shape[:-1], gram.dtype))
    scale = jnp.trace(gram, axis1=-2, axis2=-1)
    det_s = det2(S)
    return (S[..., 0, 0] > rel_tol * scale) & (det_s > (rel_tol * scale) ** 2)


def _heading_start(gram, h):
    """Near the minimiser of ``u^T G u - 2 h^T u`` over ``u = (t, cos(theta), sin(theta))``, as a motion.

    For a fixed heading the best translation is linear, ``t = G_tt^-1 (h_t - G_tv v)`` with ``v = (cos,
    sin)``; substituted, the objective is ``v^T S v - 2 g^T v`` on the unit circle.  Its heading starts at
    the unconstrained minimiser ``S^-1 g`` projected onto the circle and takes `HEADING_NEWTON_STEPS`
    Newton steps.  Gauss-Newton from the relaxed start alone converges only linearly where the residuals
    are large (a noisy, distant pair: tens of steps, and a vmapped solve runs until its slowest pair
    is done); from here it ends after a step or two.  The result is exact whatever this start is.
    """
    k_mat, k_vec, S, g = _reduced_heading(gram, h)
    det_s = det2(S)
    v0 = jnp.stack([S[..., 1, 1] * g[..., 0] - S[..., 0, 1] * g[..., 1], S[..., 0, 0] * g[..., 1] - S[..., 1, 0] * g[..., 0]], -1)
    v0 = jnp.where((det_s > 0)[..., None], v0, g)  # S^-1 g up to a positive factor
    has = jnp.sum(v0 * v0, -1) > 0
    theta = jnp.arctan2(jnp.where(has, v0[..., 1], 0.0), jnp.where(has, v0[..., 0], 1.0))
    scale = jnp.abs(S[..., 0, 0]) + jnp.abs(S[..., 1, 1]) + jnp.abs(g[..., 0]) + jnp.abs(g[..., 1])
    floor = jnp.finfo(gram.dtype).eps * scale + jnp.finfo(gram.dtype).tiny
    for _ in range(HEADING_NEWTON_STEPS):
        c, s = jnp.cos(theta), jnp.sin(theta)
        v, perp = jnp.stack([c, s], -1), jnp.stack([-s, c], -1)
        r = small_matvec(S, v) - g
        slope = jnp.sum(perp * r, -1)  # half the objective's derivative in theta
        curve = jnp.sum(perp * small_matvec(S, perp), -1) - jnp.sum(v * r, -1)  # half the second derivative
        theta = theta - jnp.clip(slope / jnp.maximum(jnp.abs(curve), floor), -0.5, 0.5)
    v = jnp.stack([jnp.cos(theta), jnp.sin(theta)], -1)
    return SE2(theta, k_vec - small_matvec(k_mat, v)).log()


def _squared_residuals(xi, points, info=None):
    """``|T(src_i) - dst_i|^2`` for every point, ``points = (sx, sz, dx, dz)``; with ``info = (xx, xz, zz)``
    the squared Mahalanobis length ``r^T Lambda r`` instead."""
    sx, sz, dx, dz = points
    T = SE2.exp(xi)
    c, s, t = _per_pair((jnp.cos(T.theta)[:, None], jnp.sin(T.theta)[:, None], T.translation))
    ex = c * sx - s * sz + t[:, :1] - dx
    ez = s * sx + c * sz + t[:, 1:] - dz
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


class _SmallNormal(lx.AbstractLinearSolver):
    """Linear least squares with a 3-column Jacobian by its normal equations, in closed form.

    The Gauss-Newton step of one pair: ``J`` is the 4x3 Jacobian of its compressed residuals.
    ``lx.Normal(lx.Cholesky())`` gives the same step through a LAPACK call per pair, which vmapped
    over thousands of pairs costs more than the rest of the step; here ``J^T J`` and ``J^T r`` are
    written out and the 3x3 system solved by `linalg3.solve_spd3`.  Operators and vectors are single
    1-D arrays; a wide operator (the transpose) gets the minimum-norm solution.
    """

    def init(self, operator, options):
        del options
        matrix = operator.as_matrix()
        if matrix.ndim != 2 or min(matrix.shape) != 3:
            raise ValueError(f"_SmallNormal solves systems with 3 unknowns, got a {matrix.shape} operator")
        return matrix

    def compute(self, state, vector, options):
        del options
        a = state
        if a.shape[0] >= a.shape[1]:  # tall: the least-squares solution (a^T a)^-1 a^T v
            x = solve_spd3(small_matmul(a.T, a), small_matvec(a.T, vector))
        else:  # wide: the minimum-norm solution a^T (a a^T)^-1 v
            x = small_matvec(a.T, solve_spd3(small_matmul(a, a.T), vector))
        return x, lx.RESULTS.successful, {}

    def transpose(self, state, options):
        return state.T, options

    def conj(self, state, options):
        return state, options

    def assume_full_rank(self):
        return True


def _gauss_newton(m: _InformationMoments, init, max_steps, rtol, atol, steps: bool = False):
    """Each pair's whitened least-squares motion about its centre, one optimistix solve per pair.

    ``jax.vmap`` over a per-pair ``optx.least_squares``: each pair runs its
    own termination test (a finished pair is held while others go on), so its
    result does not depend on the other pairs of the batch.  With ``steps`` the number of steps each
    pair took is returned too (`benchmarks/fit_breakdown.py` counts them).
    """
    # The iterates' 3x3 normal equations are solved in closed form (the converged
    # value does not depend on their rounding); the implicit adjoint keeps
    # optimistix's default solver, QR on the Jacobian, for accurate gradients.
    solver = optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=_SmallNormal())

    def one(moments, xi0):
        residuals = lambda xi, mo: mo.residuals(xi)
        sol = optx.least_squares(residuals, solver, xi0, args=moments, max_steps=max_steps, throw=False)
        return (sol.value, sol.stats["num_steps"]) if steps else sol.value

    xi0 = m.start() if init == "closed_form" else jnp.zeros_like(m.start_xi)
    return jax.vmap(one)(m, xi0)


def _solve_weighted(p: _Points, w, init, max_steps, rtol, atol):
    """One weighted least-squares solve (one pass over the points): (centred xi, moments)."""
    if p.sym is None:
        m = _moments(p, w)
        return m.minimiser(), m
    m = _information_moments(p, w)
    return _gauss_newton(m, init, max_steps, rtol, atol), m


@partial(jax.jit, static_argnames=("robust", "robust_iterations", "max_steps", "init"))
def _fit_se2_flat(src, dst, valid, weights, information, robust_scale, rtol, atol, *, robust, robust_iterations, max_steps, init):
    if robust_iterations:  # a traced scale was not checked by `fit_se2`: checked when it has a value
        robust_scale = eqx.error_if(robust_scale, robust_scale <= 0, "fit_se2: robust_scale must be positive")
    p = _points(src, dst, valid, weights, information)
    xi_c, m = _solve_weighted(p, p.w, init, max_steps, rtol, atol)
    reweight = None
    if robust_iterations:
        # Reweighting rounds in a loop, each one pass over the points (the residuals at the last
        # motion, their robust weights and the moments with those weights); gradients flow through
        # every round, so they are the derivative of the returned motion itself.  A round takes the
        # points about the last solve's centre, the frame its motion is written in: that keeps the
        # pass inside the loop (XLA would otherwise store loop-invariant copies of the points).
        def round_(_, carry):
            xi_c_, m_ = carry[2:]
            q = p._replace(shift=m_.centre)
            dist = _safe_sqrt(_squared_residuals(xi_c_, q.shifted(), q.information()))
            return (xi_c_, m_) + _solve_weighted(q, p.w * _robust_weights(dist, robust, robust_scale),
                                                 init, max_steps, rtol, atol)

        prev_c, prev_m, xi_c, m = jax.lax.fori_loop(0, robust_iterations, round_, (xi_c, m, xi_c, m))

        def reweight():  # the weights of the last solve, for the summary's pass (world coordinates)
            dist = _safe_sqrt(_squared_residuals(_shift_motion(prev_c, prev_m.centre), p.world(), p.information()))
            return p.w * _robust_weights(dist, robust, robust_scale)
    return _summarise(xi_c, m, p, reweight, rtol, atol)


def _positive_definite2(a):
    """True where each symmetric 2x2 matrix is finite and positive definite."""
    finite = jnp.all(jnp.isfinite(a), axis=(-2, -1))
    a = jnp.where(finite[..., None, None], a, 0.0)
    det = det2(a)
    return finite & (a[..., 0, 0] > 0) & (det > 0)


def _summarise(xi_c, m, p: _Points, reweight, rtol, atol):
    # one more pass: the residuals at the solution, with the weights of the last solve
    xi = _shift_motion(xi_c, m.centre)
    world = p.world()
    sq = jnp.where(p.ok, _squared_residuals(xi, world), 0.0)
    whitened = sq if p.sym is None else jnp.where(p.ok, _squared_residuals(xi, world, p.information()), 0.0)
    w_eff = p.w if reweight is None else reweight()
    n, sum_w, ss, weighted_ss, plain_ss = _sums(p.ok.astype(sq.dtype), w_eff, w_eff * sq, w_eff * whitened, sq)
    n = n.astype(jnp.int32)
    rms = _safe_sqrt(ss / jnp.where(sum_w > 0, sum_w, 1.0))
    residual_norm = _safe_sqrt(plain_ss)

    # each pair's 4x3 Jacobian of the compressed residuals at the solution
    r, lin = jax.linearize(m.residuals, xi_c)
    unit = jnp.eye(3, dtype=xi_c.dtype)
    jac = jnp.stack([lin(jnp.broadcast_to(unit[k], xi_c.shape)) for k in range(3)], axis=-1)  # (pairs, 4, 3)
    jac_t = jnp.swapaxes(jac, -1, -2)
    gram = small_matmul(jac_t, jac)  # J^T W J / W of the full residual
    step = solve_spd3(add_damping(gram), small_matvec(jac_t, r))

    # sigma^2 (J^T W J)^-1 = (weighted_ss / dof) (W gram)^-1, undamped where well posed
    well_posed = spd_pivots_ok(gram)
    dof = jnp.maximum(2 * n - 3, 1).astype(xi.dtype)
    total = m.sqrt_total**2
    reduced_chi2 = weighted_ss / dof
    variance = weighted_ss / (dof * jnp.where(total > 0, total, 1.0))  # reduced_chi2 / W
    gram_inv = inv_spd3(jnp.where(well_posed[:, None, None], gram, jnp.eye(3, dtype=gram.dtype)))
    ad = _translation_adjoint(m.centre)
    cov = small_matmul(small_matmul(ad, variance[:, None, None] * gram_inv), jnp.swapaxes(ad, -1, -2))

    ok = (n >= MIN_POINTS) & well_posed & getattr(m, "posed", True)
    ok = ok & jnp.all(jnp.isfinite(xi), axis=-1) & jnp.all(jnp.isfinite(cov), axis=(-2, -1))
    tol = atol + rtol * jnp.max(jnp.abs(xi_c), axis=-1)
    converged = ok & (jnp.max(jnp.abs(step), axis=-1) <= 10 * tol)
    zero = lambda a: jnp.where(ok.reshape(ok.shape + (1,) * (a.ndim - 1)), a, 0.0)
    return Se2Fit(
        xi=zero(xi),
        rms=zero(rms),
        residual_norm=zero(residual_norm),
        reduced_chi2=zero(reduced_chi2),
        num_points=n,
        covariance=zero(cov),
        valid=ok,
        converged=converged,
    )
