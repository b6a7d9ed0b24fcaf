"""The batched se(2) fit: recovery, padding, masking, covariance, gradients, bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from motsfusion_jax.core import SE2, fit_se2

PAD = 40  # all tests pad to this length: one compilation per option set


def make_pair(rng, n, xi, noise=0.0, centre=(5.0, 30.0)):
    src = rng.normal(size=(n, 2)) * [2.0, 0.8] + centre
    dst = np.asarray(SE2.exp(jnp.asarray(xi)).apply(jnp.asarray(src)))
    return src, dst + rng.normal(scale=noise, size=dst.shape)


def pad(pairs):
    src = np.zeros((len(pairs), PAD, 2))
    dst = np.zeros_like(src)
    valid = np.zeros((len(pairs), PAD), bool)
    for i, (s, d) in enumerate(pairs):
        src[i, : len(s)], dst[i, : len(s)], valid[i, : len(s)] = s, d, True
    return src, dst, valid


def full_residual_covariance(src, dst, xi):
    """sigma^2 (J^T J)^-1 from the full residual vector, by autodiff (no compression)."""
    res = lambda x: (SE2.exp(x).apply(jnp.asarray(src)) - dst).ravel()
    J = np.asarray(jax.jacfwd(res)(jnp.asarray(xi)))
    r = np.asarray(res(jnp.asarray(xi)))
    return r @ r / (2 * len(src) - 3) * np.linalg.inv(J.T @ J)


@given(
    st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-0.5, 0.5), st.integers(3, PAD), st.integers(0, 2**32 - 1)
)
def test_recovers_a_known_motion_exactly_in_float64(x, z, theta, n, seed):
    rng = np.random.default_rng(seed)
    xi = np.array([x, z, theta])
    src, dst, valid = pad([make_pair(rng, n, xi)])
    fit = fit_se2(src, dst, valid)
    assert fit.xi.dtype == jnp.float64
    moved = np.asarray(fit.transform.apply(jnp.asarray(src)))[0, :n]
    assert np.max(np.linalg.norm(moved - dst[0, :n], axis=1)) < 1e-4
    np.testing.assert_allclose(np.asarray(fit.xi[0]), xi, atol=1e-6)
    assert bool(fit.valid[0]) and bool(fit.converged[0])
    assert int(fit.num_points[0]) == n


def test_padded_batch_equals_each_pair_alone():
    rng = np.random.default_rng(1)
    motions = [np.array([0.8, -0.3, 0.05]), np.array([-1.2, 1.5, -0.12]), np.array([0.0, 0.0, 0.0]), np.array([0.1, 0.9, 0.3])]
    pairs = [make_pair(rng, n, xi, noise=0.1) for n, xi in zip((3, 17, PAD, 25), motions)]
    src, dst, valid = pad(pairs)
    batch = fit_se2(src, dst, valid)
    for i, (s, d) in enumerate(pairs):
        alone = fit_se2(s[None], d[None])
        for field in ("xi", "rms", "residual_norm", "covariance"):
            np.testing.assert_allclose(
                np.asarray(getattr(batch, field)[i]), np.asarray(getattr(alone, field)[0]), rtol=1e-7, atol=1e-10
            )
        np.testing.assert_allclose(np.asarray(batch.covariance[i]), full_residual_covariance(s, d, batch.xi[i]), rtol=1e-6, atol=1e-12)
        # the least-squares optimum: rms agrees with the full residual too
        moved = np.asarray(SE2.exp(batch.xi[i]).apply(jnp.asarray(s)))
        np.testing.assert_allclose(float(batch.rms[i]), np.sqrt(np.mean(np.sum((moved - d) ** 2, 1))), rtol=1e-9)


def test_whitened_starts_reach_the_same_optimum():
    rng = np.random.default_rng(2)
    pairs, info = ray_noise_pairs(rng, 6, 30, np.array([0.6, -0.3, 0.08]))
    src, dst, valid = pad(pairs)
    a = fit_se2(src, dst, valid, information=info)
    b = fit_se2(src, dst, valid, information=info, init="zero", max_steps=200)
    np.testing.assert_allclose(np.asarray(a.xi), np.asarray(b.xi), atol=1e-8)
    assert np.all(np.asarray(a.converged)) and np.all(np.asarray(b.converged))


def test_a_whitened_pair_alone_equals_that_pair_in_a_batch_of_1000_in_float32():
    # each pair runs its own Gauss-Newton test: its neighbours in the batch cannot change it
    rng = np.random.default_rng(21)
    pairs, info = ray_noise_pairs(rng, 8, 30, np.array([0.6, -0.3, 0.04]))
    src, dst, valid = (a.astype(np.float32) if a.dtype != bool else a for a in pad(pairs))
    info = info.astype(np.float32)
    many = 1000
    big = lambda a: np.concatenate([a, np.repeat(a[1:], -(-many // (len(a) - 1)), axis=0)[: many - len(a)]])
    hard = dst.copy()
    hard[1:] += rng.normal(scale=1.0, size=hard[1:].shape).astype(np.float32)  # neighbours that take more steps
    with_hard = fit_se2(big(src), big(hard), big(valid), information=big(info))
    with_easy = fit_se2(big(src), big(dst), big(valid), information=big(info))
    alone = fit_se2(src[:1], dst[:1], valid[:1], information=info[:1])
    assert with_hard.xi.shape == (many, 3) and with_hard.xi.dtype == jnp.float32
    # the same batch shape: bit for bit whatever the neighbours
    np.testing.assert_array_equal(np.asarray(with_hard.xi[0]), np.asarray(with_easy.xi[0]))
    # alone: the sums over points round differently in another shape; float32 rounding of 30 m coordinates
    np.testing.assert_allclose(np.asarray(with_hard.xi[0]), np.asarray(alone.xi[0]), rtol=0, atol=30 * 4 * np.finfo(np.float32).eps)


def test_pairs_with_fewer_than_three_points_return_identity_and_no_nan():
    rng = np.random.default_rng(3)
    pairs = [make_pair(rng, n, np.array([1.0, 1.0, 0.1])) for n in (0, 1, 2, 3)]
    src, dst, valid = pad(pairs)
    fit = fit_se2(src, dst, valid)
    for leaf in jax.tree_util.tree_leaves(fit):
        assert not np.any(np.isnan(np.asarray(leaf)))
    np.testing.assert_array_equal(np.asarray(fit.valid), [False, False, False, True])
    np.testing.assert_array_equal(np.asarray(fit.xi[:3]), 0.0)
    np.testing.assert_array_equal(np.asarray(fit.num_points), [0, 1, 2, 3])
    assert not np.any(np.asarray(fit.converged[:3]))


def test_coincident_points_are_not_a_valid_fit():
    src = np.zeros((1, PAD, 2)) + [3.0, 20.0]
    fit = fit_se2(src, src + 1.0)
    assert not bool(fit.valid[0])
    assert np.all(np.isfinite(np.asarray(fit.covariance)))


def test_nan_and_inf_points_are_masked_never_propagated():
    rng = np.random.default_rng(4)
    s, d = make_pair(rng, 30, np.array([0.5, -0.5, 0.08]), noise=0.05)
    src, dst, valid = pad([(s, d)])
    clean = fit_se2(src, dst, valid)
    dirty_src, dirty_dst, dirty_valid = src.copy(), dst.copy(), valid.copy()
    dirty_src[0, 30:34] = [[np.nan, 1.0], [np.inf, 0.0], [1.0, -np.inf], [2.0, 2.0]]
    dirty_dst[0, 33] = [np.nan, np.nan]
    dirty_valid[0, 30:34] = True
    dirty = fit_se2(dirty_src, dirty_dst, dirty_valid)
    np.testing.assert_allclose(np.asarray(dirty.xi), np.asarray(clean.xi), atol=1e-12)
    assert int(dirty.num_points[0]) == 30
    grad = jax.grad(lambda p: jnp.sum(fit_se2(p, dirty_dst, dirty_valid).xi))(jnp.asarray(dirty_src))
    assert np.all(np.isfinite(np.asarray(grad)))


def test_weights_act_as_repeated_points():
    rng = np.random.default_rng(5)
    s, d = make_pair(rng, 12, np.array([0.3, 0.2, -0.05]), noise=0.3)
    w = rng.integers(1, 4, size=12).astype(float)
    weighted = fit_se2(s[None], d[None], weights=w[None])
    repeated = fit_se2(np.repeat(s, w.astype(int), 0)[None], np.repeat(d, w.astype(int), 0)[None])
    np.testing.assert_allclose(np.asarray(weighted.xi), np.asarray(repeated.xi), atol=1e-10)


def test_three_dimensional_points_ignore_height():
    rng = np.random.default_rng(6)
    s, d = make_pair(rng, 20, np.array([0.3, 0.2, -0.05]), noise=0.1)
    s3 = np.stack([s[:, 0], rng.normal(size=20), s[:, 1]], 1)
    d3 = np.stack([d[:, 0], rng.normal(size=20), d[:, 1]], 1)
    np.testing.assert_allclose(np.asarray(fit_se2(s3[None], d3[None]).xi), np.asarray(fit_se2(s[None], d[None]).xi), atol=1e-12)


def test_float32_is_the_default_and_accurate():
    rng = np.random.default_rng(7)
    s, d = make_pair(rng, PAD, np.array([1.1, -0.4, 0.07]), centre=(-12.0, 55.0))
    fit = fit_se2(s[None].astype(np.float32), d[None].astype(np.float32))
    assert fit.xi.dtype == jnp.float32
    assert bool(fit.converged[0])
    centre = jnp.asarray([-12.0, 55.0])
    err = np.linalg.norm(np.asarray(fit.transform.apply(centre[None]) - SE2.exp(jnp.array([1.1, -0.4, 0.07])).apply(centre)))
    assert err < 1e-3


@pytest.mark.parametrize("robust", ["huber", "cauchy"])
def test_robust_losses_resist_gross_outliers(robust):
    rng = np.random.default_rng(8)
    xi = np.array([0.9, 0.4, 0.06])
    pairs = []
    for _ in range(8):
        s, d = make_pair(rng, PAD, xi, noise=0.05)
        d[:6] += rng.normal(scale=4.0, size=(6, 2))  # 15 % gross outliers
        pairs.append((s, d))
    src, dst, valid = pad(pairs)
    centre = jnp.asarray([5.0, 30.0])
    truth = SE2.exp(jnp.asarray(xi)).apply(centre)

    def centre_error(fit):
        return np.linalg.norm(np.asarray(fit.transform.apply(jnp.broadcast_to(centre, (8, 2))) - truth), axis=1)

    plain = centre_error(fit_se2(src, dst, valid))
    robust_err = centre_error(fit_se2(src, dst, valid, robust=robust))
    assert np.median(robust_err) < 0.5 * np.median(plain)


def central_difference(f, x, idx, eps=1e-5):
    up, down = x.copy(), x.copy()
    up[idx] += eps
    down[idx] -= eps
    return (f(up) - f(down)) / (2 * eps)


OBJECTIVES = ["plain", "whitened", "huber"]  # the whitened robust fit is the same pieces composed


def objective_options(objective, shape):
    """fit_se2 keywords of one objective; the information matrices are fixed ray-like ones."""
    options = {}
    if "whitened" in objective:
        rng = np.random.default_rng(99)
        a = rng.normal(size=shape + (2, 2)) * 0.5
        options["information"] = np.einsum("...ij,...kj->...ik", a, a) + 0.5 * np.eye(2)
    for loss in ("huber", "cauchy"):
        if loss in objective:
            options["robust"] = loss
    return options


@pytest.mark.slow
@pytest.mark.parametrize("objective", OBJECTIVES)
def test_gradients_match_finite_differences(objective):
    rng = np.random.default_rng(9)
    pairs = [make_pair(rng, n, rng.normal(size=3) * [1, 1, 0.1], noise=0.15) for n in (25, 12)]
    src, dst, valid = pad(pairs)
    weights = rng.uniform(0.5, 2.0, size=valid.shape)
    probe = np.array([[0.3, -1.0, 2.0], [1.0, 0.5, -0.7]])  # a scalar from each pair's xi
    options = objective_options(objective, valid.shape)

    def scalar(s, d, w):
        return jnp.sum(fit_se2(s, d, valid, w, **options).xi * probe)

    grads = jax.grad(scalar, argnums=(0, 1, 2))(jnp.asarray(src), jnp.asarray(dst), jnp.asarray(weights))
    for arg, (value, grad) in enumerate(zip((src, dst, weights), grads)):
        grad = np.asarray(grad)
        assert np.all(np.isfinite(grad))
        for idx in [(0, 3, 0), (0, 7, 1), (1, 11, 0), (1, 2, 1)] if arg < 2 else [(0, 3), (1, 11), (0, 24)]:
            f = lambda v: float(scalar(*[jnp.asarray(v) if k == arg else jnp.asarray(a) for k, a in enumerate((src, dst, weights))]))
            fd = central_difference(f, value, idx)
            np.testing.assert_allclose(grad[idx], fd, rtol=1e-4, atol=1e-9)
        # padding contributes nothing
        if arg < 2:
            np.testing.assert_array_equal(grad[1, 12:], 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("objective", OBJECTIVES)
def test_float32_gradients_agree_with_float64(objective):
    rng = np.random.default_rng(19)
    pairs = [make_pair(rng, n, rng.normal(size=3) * [1, 1, 0.1], noise=0.15, centre=(-8.0, 40.0)) for n in (PAD, 30)]
    src, dst, valid = pad(pairs)
    probe = np.array([[0.3, -1.0, 2.0], [1.0, 0.5, -0.7]])
    options = objective_options(objective, valid.shape)

    def grads(dtype):
        cast = lambda a: jnp.asarray(a, dtype)
        opts = {k: cast(v) if isinstance(v, np.ndarray) else v for k, v in options.items()}
        f = lambda s, d: jnp.sum(fit_se2(s, d, valid, **opts).xi * probe)
        return [np.asarray(g, np.float64) for g in jax.grad(f, argnums=(0, 1))(cast(src), cast(dst))]

    for g32, g64 in zip(grads(jnp.float32), grads(jnp.float64)):
        assert np.all(np.isfinite(g32))
        np.testing.assert_allclose(g32, g64, rtol=1e-5, atol=1e-5 * np.max(np.abs(g64)))


def test_works_under_jit_and_vmap():
    rng = np.random.default_rng(10)
    pairs = [make_pair(rng, PAD, rng.normal(size=3) * [1, 1, 0.1], noise=0.1) for _ in range(4)]
    src, dst, _ = pad(pairs)
    direct = fit_se2(src, dst).xi
    jitted = jax.jit(lambda s, d: fit_se2(s, d).xi)(src, dst)
    vmapped = jax.vmap(lambda s, d: fit_se2(s, d).xi)(src.reshape(2, 2, PAD, 2), dst.reshape(2, 2, PAD, 2))
    np.testing.assert_allclose(np.asarray(jitted), np.asarray(direct), atol=1e-10)
    np.testing.assert_allclose(np.asarray(vmapped).reshape(4, 3), np.asarray(direct), atol=1e-10)


def test_batch_shape_is_kept():
    src = np.random.default_rng(11).normal(size=(2, 3, PAD, 2))
    fit = fit_se2(src, src + 0.5)
    assert fit.xi.shape == (2, 3, 3) and fit.covariance.shape == (2, 3, 3, 3) and fit.valid.shape == (2, 3)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(points_src=np.zeros((2, 5, 4)), points_dst=np.zeros((2, 5, 4))), r"^points_src must have shape \(\.\.\., points, 2\)"),
        (dict(points_src=np.zeros(5), points_dst=np.zeros(5)), r"^points_src must have shape"),
        (dict(points_src=np.zeros((2, 5, 2)), points_dst=np.zeros((2, 6, 2))), r"^points_dst must have the shape of points_src \(2, 5, 2\)"),
        (dict(points_src=np.zeros((2, 5, 2)), points_dst=np.zeros((2, 5, 2)), valid=np.ones((2, 5))), r"^valid must be a boolean array"),
        (dict(points_src=np.zeros((2, 5, 2)), points_dst=np.zeros((2, 5, 2)), valid=np.ones((2, 4), bool)), r"^valid must have shape \(2, 5\)"),
        (dict(points_src=np.zeros((2, 5, 2)), points_dst=np.zeros((2, 5, 2)), weights=np.ones((3, 5))), r"^weights must have shape \(2, 5\)"),
        (dict(points_src=np.zeros((2, 5, 2), complex), points_dst=np.zeros((2, 5, 2))), r"^points_src must be a real numeric array"),
        (dict(points_src=np.zeros((2, 5, 2), bool), points_dst=np.zeros((2, 5, 2))), r"^points_src must be a real numeric array"),
        (dict(points_src=np.zeros((2, 5, 2)), points_dst=np.zeros((2, 5, 2)), robust="tukey"), r"^robust must be"),
        (dict(points_src=np.zeros((2, 5, 2)), points_dst=np.zeros((2, 5, 2)), init="random"), r"^init must be"),
        (dict(points_src=np.zeros((2, 5, 2)), points_dst=np.zeros((2, 5, 2)), information=np.zeros((2, 5, 2))), r"^information must have shape \(\.\.\., 2, 2\)"),
        (dict(points_src=np.zeros((2, 5, 2)), points_dst=np.zeros((2, 5, 2)), information=np.zeros((2, 4, 2, 2))), r"^information must have shape \(2, 5, 2, 2\)"),
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(kwargs, message):
    with pytest.raises(ValueError, match=message):
        fit_se2(**kwargs)


# ------------------------------------------------------------- information matrices


def ray_noise_pairs(rng, count, n, xi, along=1.0, across=0.05):
    """Pairs whose destination points are noisy mostly along one direction each (a stereo ray),
    with the information matrices (inverse covariances) of that noise."""
    pairs, infos = [], np.tile(np.eye(2), (count, PAD, 1, 1))
    for k in range(count):
        s, d = make_pair(rng, n, xi)
        ray = s / np.linalg.norm(s, axis=1, keepdims=True)  # from a camera at the origin
        cov = across**2 * np.eye(2) + (along**2 - across**2) * ray[:, :, None] * ray[:, None, :]
        d = d + np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.normal(size=(n, 2)))
        pairs.append((s, d))
        infos[k, :n] = np.linalg.inv(cov)
    return pairs, infos


def test_identity_information_is_the_plain_fit():
    rng = np.random.default_rng(12)
    pairs = [make_pair(rng, n, rng.normal(size=3) * [1, 1, 0.1], noise=0.2) for n in (3, 17, PAD)]
    src, dst, valid = pad(pairs)
    plain = fit_se2(src, dst, valid)
    same = fit_se2(src, dst, valid, information=np.tile(np.eye(2), (3, PAD, 1, 1)))
    for field in ("xi", "rms", "reduced_chi2", "covariance"):
        np.testing.assert_allclose(np.asarray(getattr(same, field)), np.asarray(getattr(plain, field)), rtol=1e-9, atol=1e-12)


def test_information_fit_is_the_whitened_least_squares_optimum():
    from scipy.optimize import least_squares

    rng = np.random.default_rng(13)
    pairs, info = ray_noise_pairs(rng, 4, 30, np.array([0.6, -0.3, 0.04]))
    src, dst, valid = pad(pairs)
    fit = fit_se2(src, dst, valid, information=info)
    for k, (s, d) in enumerate(pairs):
        whiten = np.linalg.cholesky(info[k, : len(s)]).transpose(0, 2, 1)
        res = lambda x: np.einsum("nij,nj->ni", whiten, np.asarray(SE2.exp(jnp.asarray(x)).apply(jnp.asarray(s))) - d).ravel()
        best = least_squares(res, np.zeros(3), xtol=1e-15, ftol=1e-15, gtol=1e-15)
        np.testing.assert_allclose(np.asarray(fit.xi[k]), best.x, atol=1e-6)
        r = res(np.asarray(fit.xi[k]))
        dof = 2 * len(s) - 3
        assert float(fit.reduced_chi2[k]) == pytest.approx(r @ r / dof, rel=1e-9)
        J = np.asarray(jax.jacfwd(lambda x: jnp.einsum("nij,nj->ni", whiten, SE2.exp(x).apply(jnp.asarray(s)) - d).ravel())(fit.xi[k]))
        np.testing.assert_allclose(np.asarray(fit.covariance[k]), r @ r / dof * np.linalg.inv(J.T @ J), rtol=1e-5, atol=1e-12)
        assert bool(fit.converged[k])


def test_whitening_recovers_the_turn_that_ray_noise_hides_from_the_plain_fit():
    rng = np.random.default_rng(14)
    xi = np.array([0.2, 1.0, 0.03])
    pairs, info = ray_noise_pairs(rng, 16, PAD, xi, along=1.5)
    src, dst, valid = pad(pairs)
    plain = np.abs(np.asarray(fit_se2(src, dst, valid).xi[:, 2]) - xi[2])
    whitened = np.abs(np.asarray(fit_se2(src, dst, valid, information=info).xi[:, 2]) - xi[2])
    assert np.median(whitened) < 0.2 * np.median(plain)


@pytest.mark.slow
def test_points_with_a_bad_information_matrix_are_not_used():
    rng = np.random.default_rng(15)
    pairs, info = ray_noise_pairs(rng, 1, 30, np.array([0.3, 0.1, 0.02]))
    src, dst, valid = pad(pairs)
    clean = fit_se2(src, dst, valid, information=info)
    dirty_src, dirty_valid, dirty_info = src.copy(), valid.copy(), info.copy()
    dirty_valid[0, 30:34] = True
    dirty_src[0, 30:34] = [[9.0, 40.0], [1.0, 20.0], [2.0, 25.0], [3.0, 30.0]]
    dirty_info[0, 30] = np.nan
    dirty_info[0, 31] = [[1.0, 2.0], [2.0, 1.0]]  # indefinite
    dirty_info[0, 32] = -np.eye(2)
    dirty_info[0, 33] = [[1.0, 2.0], [0.0, 1.0]]  # determinant 1, but its symmetric part is singular
    dirty = fit_se2(dirty_src, dst, dirty_valid, information=dirty_info)
    assert int(dirty.num_points[0]) == 30
    np.testing.assert_allclose(np.asarray(dirty.xi), np.asarray(clean.xi), atol=1e-12)
    grad = jax.grad(lambda i: jnp.sum(fit_se2(dirty_src, dst, dirty_valid, information=i).xi))(jnp.asarray(dirty_info))
    assert np.all(np.isfinite(np.asarray(grad)))
    np.testing.assert_array_equal(np.asarray(grad)[0, 30:], 0.0)


def compiled_programs(call):
    """The names of the programs ``call()`` compiles (or loads from the persistent cache)."""
    import logging

    names = []

    class Catch(logging.Handler):
        def emit(self, record):
            message = record.getMessage()
            if message.startswith("Compiling "):
                names.append(message.split()[1])

    logger = logging.getLogger("jax._src.interpreters.pxla")
    handler, level = Catch(), logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.WARNING)
    try:
        with jax.log_compiles(True):
            call()
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
    return names


def test_numpy_points_compile_only_the_fit_itself():
    # every program is compiled (or loaded from the persistent cache) again by each process: converting,
    # slicing or defaulting arrays outside the fit would each add one per shape (the tracker's batches are
    # a bucket's size already, so nothing is padded)
    rng = np.random.default_rng(21)
    src = rng.normal(size=(64, 23, 3)).astype(np.float32)  # a shape no other test uses
    valid = np.ones((64, 23), bool)
    names = compiled_programs(lambda: jax.block_until_ready(fit_se2(src, src + np.float32(0.5), valid).xi))
    assert names == ["jit(_fit_se2_flat)"]


def test_batches_of_any_size_share_one_compiled_fit():
    rng = np.random.default_rng(22)
    fits = []
    for size in (5, 9, 17, 64):  # all padded to 64 pairs
        src = rng.normal(size=(size, 19, 3)).astype(np.float32)  # 19 points: a shape no other test uses
        names = compiled_programs(lambda: fits.append(jax.block_until_ready(fit_se2(src, src + np.float32(0.25)))))
        assert names.count("jit(_fit_se2_flat)") == (1 if size == 5 else 0), (size, names)
        assert fits[-1].xi.shape == (size, 3)
        np.testing.assert_allclose(np.asarray(fits[-1].xi), np.tile([0.25, 0.25, 0.0], (size, 1)), atol=1e-5)
    # a pair's fit does not depend on the padding around it
    one = fit_se2(src[:1], src[:1] + np.float32(0.25))
    np.testing.assert_array_equal(np.asarray(one.xi)[0], np.asarray(fits[-1].xi)[0])


@pytest.mark.slow
def test_the_robust_scale_traces_under_jit_vmap_and_grad():
    rng = np.random.default_rng(23)
    src = rng.normal(size=(64, PAD, 2)) * 2.0
    dst = src + np.array([0.5, -0.2]) + rng.normal(size=src.shape) * 0.05
    dst[:, :4] += 3.0  # gross outliers, so the scale matters
    loss = lambda scale: jnp.sum(fit_se2(src, dst, robust="huber", robust_scale=scale).xi ** 2)
    eager = loss(0.3)
    np.testing.assert_allclose(jax.jit(loss)(0.3), eager, rtol=1e-9)
    np.testing.assert_allclose(jax.vmap(loss)(jnp.array([0.3, 0.6]))[0], eager, rtol=1e-9)
    g = jax.grad(loss)(0.3)
    assert np.isfinite(float(g)) and float(g) == pytest.approx(float(loss(0.3 + 1e-6) - loss(0.3 - 1e-6)) / 2e-6, rel=1e-4)
    with pytest.raises(ValueError, match="robust_scale must be positive"):
        fit_se2(src, dst, robust="huber", robust_scale=0.0)
