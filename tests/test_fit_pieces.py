"""The pieces that make `fit_se2` fast: one-pass sums, the bucket rule, the closed-form GN step, the heading start."""

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import pytest

from motsfusion_jax.core import fit as F
from motsfusion_jax.core.se2 import SE2


def test_sums_are_sums_and_differentiate_like_them():
    rng = np.random.default_rng(0)
    a, b = (jnp.asarray(rng.normal(size=(5, 7))) for _ in range(2))
    for got, want in zip(F._sums(a, a * b), (jnp.sum(a, -1), jnp.sum(a * b, -1))):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-6)
    loss = lambda f: lambda x: jnp.sum(f(x, x * b)[1] ** 2) + jnp.sum(f(x, x * b)[0])
    plain = lambda *t: tuple(jnp.sum(v, -1) for v in t)
    np.testing.assert_allclose(np.asarray(jax.grad(loss(F._sums))(a)), np.asarray(jax.grad(loss(plain))(a)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(jax.jacfwd(lambda x: F._sums(x)[0])(a)),
                               np.asarray(jax.jacfwd(lambda x: jnp.sum(x, -1))(a)), rtol=1e-6)


@pytest.mark.parametrize("n, rows", [(1, 64), (64, 64), (65, 128), (4096, 4096), (4097, 5120), (5000, 5120),
                                     (5121, 6144), (7169, 8192), (8192, 8192), (50000, 57344), (65536, 65536)])
def test_fit_rows_are_powers_of_two_then_quarter_octaves(n, rows):
    assert F.fit_rows(n) == rows


def test_every_power_of_two_is_a_bucket():
    # the tracker pads its batches to powers of two: they must be fitted as they are
    assert all(F.fit_rows(1 << k) == 1 << k for k in range(6, 20))


def test_small_normal_solves_like_qr_both_ways():
    rng = np.random.default_rng(1)
    a = jnp.asarray(rng.normal(size=(4, 3)))
    tall = lx.MatrixLinearOperator(a)
    v4, v3 = jnp.asarray(rng.normal(size=4)), jnp.asarray(rng.normal(size=3))
    ours = lx.linear_solve(tall, v4, F._SmallNormal()).value
    np.testing.assert_allclose(np.asarray(ours), np.asarray(lx.linear_solve(tall, v4, lx.QR()).value), rtol=1e-5, atol=1e-6)
    wide = lx.MatrixLinearOperator(a.T)  # the transpose: the minimum-norm solution
    ours = lx.linear_solve(wide, v3, F._SmallNormal()).value
    np.testing.assert_allclose(np.asarray(ours), np.asarray(lx.linear_solve(wide, v3, lx.QR()).value), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="3 unknowns"):
        lx.linear_solve(lx.MatrixLinearOperator(jnp.eye(4)), v4, F._SmallNormal())


def test_the_heading_start_is_the_constrained_minimiser():
    # u^T G u - 2 h^T u over u = (t, cos, sin): the start beats every heading of a fine grid (t at its best)
    rng = np.random.default_rng(2)
    m = rng.normal(size=(16, 4, 4))
    gram = m @ np.swapaxes(m, -1, -2) + 0.1 * np.eye(4)
    h = rng.normal(size=(16, 4)) * 2.0
    xi = np.asarray(F._heading_start(jnp.asarray(gram), jnp.asarray(h)))
    T = SE2.exp(jnp.asarray(xi))
    u = np.concatenate([np.asarray(T.translation), np.cos(np.asarray(T.theta))[:, None], np.sin(np.asarray(T.theta))[:, None]], 1)
    objective = np.einsum("bi,bij,bj->b", u, gram, u) - 2 * np.einsum("bi,bi->b", h, u)
    theta = np.linspace(-np.pi, np.pi, 20001)
    v = np.stack([np.cos(theta), np.sin(theta)], -1)
    for b in range(16):
        g_tt, g_tv, g_vv, h_t, h_v = gram[b, :2, :2], gram[b, :2, 2:], gram[b, 2:, 2:], h[b, :2], h[b, 2:]
        t = np.linalg.solve(g_tt, h_t[:, None] - g_tv @ v.T).T  # the best translation for each heading
        grid = (np.einsum("ni,ij,nj->n", t, g_tt, t) + 2 * np.einsum("ni,ij,nj->n", t, g_tv, v)
                + np.einsum("ni,ij,nj->n", v, g_vv, v) - 2 * (t @ h_t + v @ h_v))
        assert objective[b] <= grid.min() + 1e-6 * (1 + abs(grid.min())), b


@pytest.mark.parametrize("robust", [None, "huber"])
def test_whitened_gradients_survive_pairs_without_points(robust):
    # padding and a caller's empty pair used to have no minimum in the heading: the implicit adjoint's
    # solve was singular and lineax refused every gradient of the batch
    rng = np.random.default_rng(3)
    src = rng.normal(size=(5, 12, 2)) * 2.0
    dst = src + np.array([0.3, -0.1])
    info = np.tile(np.eye(2) * 4.0, (5, 12, 1, 1))
    valid = np.ones((5, 12), bool)
    valid[0] = False  # no points
    valid[1, 2:] = False  # two points
    src[2] = src[2, :1]  # every point at one place: no heading
    loss = lambda s, scale: jnp.sum(fit_pieces_fit(s, dst, valid, info, robust, scale).xi ** 2)
    g_src, g_scale = jax.grad(loss, argnums=(0, 1))(jnp.asarray(src), 0.5)
    assert np.all(np.isfinite(np.asarray(g_src))) and np.isfinite(float(g_scale))
    np.testing.assert_array_equal(np.asarray(g_src)[:3], 0.0)  # the pairs that cannot be fitted take no gradient
    fit = fit_pieces_fit(src, dst, valid, info, robust, 0.5)
    np.testing.assert_array_equal(np.asarray(fit.valid), [False, False, False, True, True])


def fit_pieces_fit(src, dst, valid, info, robust, scale):
    from motsfusion_jax.core import fit_se2

    return fit_se2(src, dst, valid, information=info, robust=robust, robust_scale=scale)


def test_a_traced_robust_scale_that_is_not_positive_is_refused():
    from motsfusion_jax.core import fit_se2

    src = np.random.default_rng(4).normal(size=(8, 10, 2))
    fit = jax.jit(lambda scale: fit_se2(src, src + 0.1, robust="huber", robust_scale=scale).xi)
    assert np.all(np.isfinite(np.asarray(fit(0.3))))
    with pytest.raises(Exception, match="robust_scale must be positive"):
        jax.block_until_ready(fit(-1.0))


def test_a_new_batch_size_compiles_one_small_program():
    from test_fit import compiled_programs

    from motsfusion_jax.core import fit_se2

    rng = np.random.default_rng(5)
    for size, expected in ((37, None), (38, ["jit(_cut)"]), (64, [])):  # 37 and 38 share the 64-pair fit
        src = rng.normal(size=(size, 17, 3)).astype(np.float32)  # 17 points: a shape no other test uses
        names = compiled_programs(lambda s=src: jax.block_until_ready(fit_se2(s, s + np.float32(0.5)).xi))
        if expected is not None:
            assert names == expected, (size, names)
