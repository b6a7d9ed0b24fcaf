"""Closed-form small symmetric positive-definite linear algebra (3x3, and n x n for the 4x4 fit).

Every pair fit and every stereo covariance need a
solve or an inverse of a 3x3 SPD matrix, thousands at a time.  Written out as
elementwise arithmetic these vectorise over any batch shape and run the same on
CPU and GPU, where a batched LAPACK call would loop over tiny matrices.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float


def cholesky3(a: Float[Array, "*batch 3 3"]) -> Float[Array, "*batch 3 3"]:
    """Lower-triangular L with L L^T = a for symmetric positive-definite a.

    Non-positive pivots are clamped to a tiny positive value so that the result
    stays finite; callers that must know about rank deficiency check the
    pivots themselves (see `spd_pivots_ok`).
    """
    return cholesky_small(a)


def spd_pivots_ok(a: Float[Array, "*batch 3 3"], rel_tol: float = 1e-7) -> Array:
    """True where a is numerically positive definite.

    Uses the Schur-complement pivots of the Cholesky factorisation relative to
    the matrix's trace, so the test is scale-free.
    """
    scale = jnp.trace(a, axis1=-2, axis2=-1)
    p0 = a[..., 0, 0]
    l10 = a[..., 1, 0] / jnp.where(p0 > 0, p0, 1.0)
    p1 = a[..., 1, 1] - l10 * a[..., 1, 0]
    p2 = _det3(a) / jnp.where(p0 * p1 != 0, p0 * p1, 1.0)
    thresh = rel_tol * scale
    return (scale > 0) & (p0 > thresh) & (p1 > thresh) & (p2 > thresh)


def det2(a: Float[Array, "*batch 2 2"]) -> Float[Array, "*batch"]:
    """The determinant of 2x2 matrices (batched), written out."""
    return a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]


def small_matvec(a: Float[Array, "*batch n k"], x: Float[Array, "*batch k"]) -> Float[Array, "*batch n"]:
    """``a @ x`` for batches of small matrices, written out (a reduction over a 3- or 4-long axis is slow)."""
    out = a[..., :, 0] * x[..., None, 0]
    for k in range(1, a.shape[-1]):
        out = out + a[..., :, k] * x[..., None, k]
    return out


def small_matmul(a: Float[Array, "*batch n k"], b: Float[Array, "*batch k m"]) -> Float[Array, "*batch n m"]:
    """``a @ b`` for batches of small matrices, written out."""
    out = a[..., :, 0, None] * b[..., None, 0, :]
    for k in range(1, a.shape[-1]):
        out = out + a[..., :, k, None] * b[..., None, k, :]
    return out


def _det3(a: Float[Array, "*batch 3 3"]) -> Float[Array, "*batch"]:
    return (
        a[..., 0, 0] * (a[..., 1, 1] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 1])
        - a[..., 0, 1] * (a[..., 1, 0] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 0])
        + a[..., 0, 2] * (a[..., 1, 0] * a[..., 2, 1] - a[..., 1, 1] * a[..., 2, 0])
    )


def solve_spd3(
    a: Float[Array, "*batch 3 3"], b: Float[Array, "*batch 3"]
) -> Float[Array, "*batch 3"]:
    """Solve a x = b for symmetric positive-definite 3x3 a (batched)."""
    l = cholesky3(a)
    return backward_substitute_transposed(l, forward_substitute(l, b))


def inv_spd3(a: Float[Array, "*batch 3 3"]) -> Float[Array, "*batch 3 3"]:
    """Inverse of symmetric positive-definite 3x3 a (batched), symmetrised."""
    eye = jnp.broadcast_to(jnp.eye(3, dtype=a.dtype), a.shape)
    cols = solve_spd3(a[..., None, :, :], jnp.swapaxes(eye, -1, -2))
    inv = jnp.swapaxes(cols, -1, -2)
    return 0.5 * (inv + jnp.swapaxes(inv, -1, -2))


def cholesky_small(a: Float[Array, "*batch n n"]) -> Float[Array, "*batch n n"]:
    """`cholesky3` for any small static n: unrolled elementwise arithmetic, pivots clamped alike."""
    n = a.shape[-1]
    tiny = jnp.finfo(a.dtype).tiny
    l = [[None] * n for _ in range(n)]
    for j in range(n):
        diag = a[..., j, j]
        for k in range(j):
            diag = diag - l[j][k] ** 2
        l[j][j] = jnp.sqrt(jnp.maximum(diag, tiny))
        for i in range(j + 1, n):
            off = a[..., i, j]
            for k in range(j):
                off = off - l[i][k] * l[j][k]
            l[i][j] = off / l[j][j]
    zero = jnp.zeros_like(l[0][0])
    return jnp.stack([jnp.stack([l[i][j] if j <= i else zero for j in range(n)], -1) for i in range(n)], -2)


def forward_substitute(l: Float[Array, "*batch n n"], b: Float[Array, "*batch n"]) -> Float[Array, "*batch n"]:
    """``l^-1 b`` for lower-triangular l (unrolled)."""
    y = []
    for i in range(l.shape[-1]):
        v = b[..., i]
        for k in range(i):
            v = v - l[..., i, k] * y[k]
        y.append(v / l[..., i, i])
    return jnp.stack(y, -1)


def backward_substitute_transposed(l: Float[Array, "*batch n n"], y: Float[Array, "*batch n"]) -> Float[Array, "*batch n"]:
    """``l^-T y`` for lower-triangular l (unrolled)."""
    n = l.shape[-1]
    x = [None] * n
    for i in range(n - 1, -1, -1):
        v = y[..., i]
        for k in range(i + 1, n):
            v = v - l[..., k, i] * x[k]
        x[i] = v / l[..., i, i]
    return jnp.stack(x, -1)


# Relative Levenberg damping of a 3x3 normal matrix, in units of the dtype's
# machine epsilon.  It keeps empty blocks (pairs without points: an all-zero
# Jacobian) and rank-deficient ones finite, with a zero step, while changing
# well-posed solves only at rounding level (1e-6 in float32, 2e-15 in float64).
_DAMPING_EPS = 10.0


def add_damping(sym: Float[Array, "*batch 3 3"]) -> Float[Array, "*batch 3 3"]:
    """``sym + lambda I`` per matrix, lambda relative to the matrix's scale."""
    scale = jnp.abs(jnp.trace(sym, axis1=-2, axis2=-1)) / 3.0
    info = jnp.finfo(sym.dtype)
    lam = _DAMPING_EPS * info.eps * scale + 1e3 * info.tiny
    return sym + lam[..., None, None] * jnp.eye(3, dtype=sym.dtype)
