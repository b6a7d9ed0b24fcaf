"""Local Outlier Factor: scores against scikit-learn, padding, the released filter."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from sklearn.neighbors import LocalOutlierFactor

from motsfusion_jax.core import local_outlier_factor, lof_inlier_mask
from motsfusion_jax.core import lof as lof_module

PAD = 48  # every test set is padded to this length, so the kernel compiles once per k


def sklearn_lof(points, k=20):
    clf = LocalOutlierFactor(n_neighbors=min(k, len(points) - 1))  # what sklearn falls back to
    clf.fit(points)
    return -clf.negative_outlier_factor_


def padded(sets, dim):
    pts = np.zeros((len(sets), PAD, dim))
    valid = np.zeros((len(sets), PAD), bool)
    for i, s in enumerate(sets):
        pts[i, : len(s)] = s
        valid[i, : len(s)] = True
    return pts, valid


@given(
    st.integers(2, PAD),
    st.integers(0, 2**32 - 1),
    st.sampled_from([2, 3]),
)
def test_scores_match_scikit_learn(n, seed, dim):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, dim)) * rng.uniform(0.1, 3.0, size=dim)
    pts[: max(1, n // 10)] += rng.normal(scale=8.0, size=(max(1, n // 10), dim))  # a few outliers
    padded_pts, valid = padded([pts], dim)
    ours = np.asarray(local_outlier_factor(padded_pts, valid))[0]
    np.testing.assert_allclose(ours[:n], sklearn_lof(pts), rtol=1e-6)
    assert np.all(np.isinf(ours[n:]))


def test_batch_of_sets_equals_each_set_alone():
    rng = np.random.default_rng(3)
    sets = [rng.normal(size=(n, 3)) for n in (5, 21, 22, 48, 30)]
    pts, valid = padded(sets, 3)
    batch = np.asarray(local_outlier_factor(pts, valid))
    for i, s in enumerate(sets):
        np.testing.assert_allclose(batch[i, : len(s)], sklearn_lof(s), rtol=1e-6)


def test_invalid_and_non_finite_points_are_ignored():
    rng = np.random.default_rng(4)
    s = rng.normal(size=(30, 2))
    pts, valid = padded([s], 2)
    pts[0, 30:35] = np.nan
    pts[0, 35] = np.inf
    valid[0, 30:36] = True  # marked valid, but not finite: must not count
    ours = np.asarray(local_outlier_factor(pts, valid))[0]
    np.testing.assert_allclose(ours[:30], sklearn_lof(s), rtol=1e-6)
    assert np.all(np.isinf(ours[30:]))


def test_tiny_sets_do_not_produce_nan():
    pts, valid = padded([np.zeros((1, 2)), np.zeros((0, 2))], 2)
    out = np.asarray(local_outlier_factor(pts, valid))
    assert not np.any(np.isnan(out))
    assert np.all(np.isinf(out))


def test_released_filter_drops_outliers_of_large_sets_only():
    rng = np.random.default_rng(5)
    n = 150
    t0 = rng.normal(scale=0.5, size=(n, 3))
    t1 = t0 + [0.5, 0.0, 0.2] + rng.normal(scale=0.02, size=(n, 3))
    t1[:8] += rng.normal(scale=6.0, size=(8, 3))  # gross outliers at t+1
    pts0 = np.zeros((2, 160, 3))
    pts1 = np.zeros((2, 160, 3))
    valid = np.zeros((2, 160), bool)
    pts0[0, :n], pts1[0, :n], valid[0, :n] = t0, t1, True
    pts0[1, :60], pts1[1, :60], valid[1, :60] = t0[:60], t1[:60], True  # small set: untouched
    keep = np.asarray(lof_inlier_mask(pts0, pts1, valid))
    assert not keep[0, :8].any(), "every gross outlier is dropped"
    assert 0.3 * n <= keep[0].sum() <= 0.5 * n + 1, "about half survive the two median cuts"
    np.testing.assert_array_equal(keep[1], valid[1])
    assert not keep[:, n:].any()


def test_filter_falls_back_when_too_few_points_survive():
    pts = np.zeros((1, 110, 2))
    pts[0, :, 0] = np.arange(110) ** 3 * 1e-3  # spreading points: scores rise along the line
    valid = np.ones((1, 110), bool)
    keep = np.asarray(lof_inlier_mask(pts, pts, valid, min_inliers=105))
    np.testing.assert_array_equal(keep, valid)


def stable_nearest(rows, k):
    """Each row's k smallest entries and their indices, ties to the lower index (what lax.top_k does)."""
    idx = np.argsort(rows, axis=-1, kind="stable")[:, :k]
    return np.take_along_axis(rows, idx, -1), idx


def stable_lof(points, k=20):
    """Brute-force LOF whose ties go to the lower index (what lax.top_k does)."""
    n = len(points)
    k = min(k, n - 1)
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    near, nbrs = stable_nearest(d, k)
    reach = np.maximum(near[:, -1][nbrs], near)
    lrd = 1.0 / (reach.mean(1) + 1e-10)
    return lrd[nbrs].mean(1) / lrd


@pytest.mark.parametrize("selection", ["host", "top_k"])
def test_both_selections_match_scikit_learn(selection):
    rng = np.random.default_rng(6)
    sets = [rng.normal(size=(n, 3)) * [2.0, 0.5, 1.0] for n in (3, 25, 48)]
    pts, valid = padded(sets, 3)
    out = np.asarray(local_outlier_factor(pts, valid, selection=selection))
    for i, s in enumerate(sets):
        np.testing.assert_allclose(out[i, : len(s)], sklearn_lof(s), rtol=1e-6)


def test_tied_distances_take_the_lower_index_with_either_selection():
    grid = np.stack(np.meshgrid(np.arange(6.0), np.arange(8.0)), -1).reshape(-1, 2)  # 48 points, many ties
    grid[::7] += 0.25  # and some points off the grid
    pts, valid = padded([grid], 2)
    want = stable_lof(grid)
    for selection in ("host", "top_k"):
        np.testing.assert_allclose(np.asarray(local_outlier_factor(pts, valid, selection=selection))[0], want, rtol=1e-9)


def test_the_two_selections_find_the_same_neighbours_and_scores_in_float32():
    rng = np.random.default_rng(7)
    sets = [np.round(rng.normal(size=(n, 3)) * 4) / 4 for n in (1, 2, 21, 40, 48)]  # a coarse grid: ties
    pts, valid = padded(sets, 3)
    pts = pts.astype(np.float32)
    valid[3, 5] = False  # a hole inside a set
    a = np.asarray(local_outlier_factor(pts, valid, selection="host"))
    b = np.asarray(local_outlier_factor(pts, valid, selection="top_k"))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.asarray(lof_inlier_mask(pts, pts[:, ::-1], valid, min_points=20, selection="host")),
                                  np.asarray(lof_inlier_mask(pts, pts[:, ::-1], valid, min_points=20, selection="top_k")))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_host_search_is_a_stable_sort_in_threads(monkeypatch, dtype):
    rng = np.random.default_rng(8)
    rows = np.round(rng.uniform(0, 3, size=(lof_module._HOST_MIN_ROWS + 37, 30)), 1).astype(dtype)  # ties in every row
    rows[5] = np.inf  # a padded point: every entry infinite
    rows[9, 20:] = np.inf
    rows[11, :] = 0.0
    monkeypatch.setattr(lof_module, "HOST_THREADS", 3)  # uneven pieces
    want_d, want_i = stable_nearest(rows, 7)
    got_d, got_i = lof_module._nearest_host(rows.reshape(-1, 1, 30), k=7)
    assert got_d.shape == got_i.shape == (len(rows), 1, 7) and got_d.dtype == dtype and got_i.dtype == np.int32
    np.testing.assert_array_equal(got_i[:, 0], want_i)
    np.testing.assert_array_equal(got_d[:, 0], want_d)


def test_host_search_sorts_near_ties_exactly():
    # distances a few units in the last place apart: equal in the 32-bit keys' truncated part
    rng = np.random.default_rng(10)
    near = np.float32(1.5) + np.arange(12, dtype=np.float32) * np.spacing(np.float32(1.5))
    rows = rng.uniform(2, 3, size=(400, 40)).astype(np.float32)
    for row in rows[:300]:
        cols = rng.choice(40, size=12, replace=False)
        row[cols] = rng.permutation(near)  # a group straddling the k-th place, out of index order
    rows[300:350, :5] = near[rng.integers(0, 3, size=(50, 5))]  # exact and near ties inside the first k
    rows[350:, :6] = np.linspace(0.5, 1.0, 6)  # the k-th place: a tie in the first k + 1, a nearer one after them
    rows[350:, [20, 21, 30]] = near[[1, 1, 0]]
    want_d, want_i = stable_nearest(rows, 7)
    got_d, got_i = lof_module._nearest_host(rows, k=7)
    np.testing.assert_array_equal(got_i, want_i)
    np.testing.assert_array_equal(got_d, want_d)


def test_host_search_orders_ties_of_inf_by_index():
    # the rows of a set's invalid points (and of a padded set) are +inf but for the diagonal; a valid point's row
    # ends in the invalid points' +inf; both tie across the k-th place, and index order is the exact answer
    rng = np.random.default_rng(11)
    rows = np.full((60, 40), np.inf, np.float32)
    rows[:30, :5] = rng.uniform(0, 1, size=(30, 5))  # fewer finite entries than k + 1
    rows[30:40, :10] = np.float32(2.0)  # a finite tie across the k-th place, then +inf
    rows[np.arange(60), np.arange(60) % 40] = 0.0
    want_d, want_i = stable_nearest(rows, 7)
    got_d, got_i = lof_module._nearest_host(rows, k=7)
    np.testing.assert_array_equal(got_i, want_i)
    np.testing.assert_array_equal(got_d, want_d)


def test_distances_per_coordinate_equal_the_plain_reduction():
    pts = jnp.asarray(np.random.default_rng(9).normal(size=(4, 60, 3)) * [3.0, 1.0, 20.0], jnp.float32)
    diff = np.asarray(pts, np.float64)[:, :, None] - np.asarray(pts, np.float64)[:, None]
    want = np.sum(diff * diff, axis=-1)
    got = np.asarray(jax.jit(lof_module._squared_distances)(pts))
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-4)
    # and the neighbour sets they give are those of the exact distances
    exact = np.where(np.eye(60, dtype=bool), np.inf, want)
    np.testing.assert_array_equal(np.sort(np.argsort(np.where(np.eye(60, dtype=bool), np.inf, got), -1)[..., :20], -1),
                                  np.sort(np.argsort(exact, -1)[..., :20], -1))


@pytest.mark.slow
@pytest.mark.parametrize("selection", ["host", "top_k"])
def test_scores_are_differentiable_with_either_selection(selection):
    rng = np.random.default_rng(12)
    sets = [rng.normal(size=(n, 3)) for n in (30, 12, 1)]
    pts, valid = padded(sets, 3)
    pts[0, 4] = pts[0, 3]  # a duplicated point: distance 0
    scored = valid.copy()
    scored[2] = False  # a one-point set has an infinite score: left out of the sum

    def f(p):
        return jnp.sum(jnp.where(scored, local_outlier_factor(p, valid, k=5, selection=selection), 0.0))

    grad = np.asarray(jax.grad(f)(jnp.asarray(pts)))
    assert np.all(np.isfinite(grad)) and np.any(grad[0] != 0)
    np.testing.assert_array_equal(grad[~valid], 0.0)
    # the neighbour sets are constants: the derivative is that of the scores with those neighbours
    eps, idx = 1e-6, (1, 3, 0)
    up, down = pts.copy(), pts.copy()
    up[idx] += eps
    down[idx] -= eps
    fd = (float(f(jnp.asarray(up))) - float(f(jnp.asarray(down)))) / (2 * eps)
    assert grad[idx] == pytest.approx(fd, rel=1e-4, abs=1e-7)


def test_bad_input():
    with pytest.raises(ValueError, match="^valid must have shape"):
        local_outlier_factor(np.zeros((2, 5, 3)), np.ones((2, 4), bool))
    with pytest.raises(ValueError, match="^points must"):
        local_outlier_factor(np.zeros(5))
    with pytest.raises(ValueError, match="^points_t1 must have the shape"):
        lof_inlier_mask(np.zeros((5, 3)), np.zeros((4, 3)), np.ones(5, bool))
    with pytest.raises(ValueError, match="^selection must be"):
        local_outlier_factor(np.zeros((2, 5, 3)), selection="sort")


def test_outside_a_trace_the_host_search_runs_between_two_cacheable_programs():
    # JAX's persistent cache does not keep a program holding a host callback; the eager host path
    # compiles none, and gives what the callback inside a trace gives
    rng = np.random.default_rng(13)
    sets = [np.round(rng.normal(size=(n, 3)) * 4) / 4 for n in (40, 48, 2)]
    pts, valid = padded(sets, 3)
    pts = pts.astype(np.float32)
    moved = pts[:, ::-1] + np.float32(0.1)
    eager = np.asarray(lof_inlier_mask(pts, moved, valid, min_points=20, selection="host"))
    traced = np.asarray(jax.jit(lambda a, b, v: lof_inlier_mask(a, b, v, min_points=20, selection="host"))(pts, moved, valid))
    np.testing.assert_array_equal(eager, traced)
    np.testing.assert_array_equal(np.asarray(local_outlier_factor(pts, valid, selection="host")),
                                  np.asarray(jax.jit(lambda a, v: local_outlier_factor(a, v, selection="host"))(pts, valid)))
    d_t, d_t1, flat = lof_module._pair_distances(pts, moved, valid)
    near = lof_module._nearest_host(np.asarray(d_t), k=20)
    programs = [lof_module._pair_distances.lower(pts, moved, valid),
                lof_module._mask_from_neighbours.lower(*near, *near, flat, k=20, min_points=20, min_inliers=10, shape=valid.shape)]
    assert all("callback" not in p.as_text() for p in programs)
    assert "callback" in jax.jit(lambda a, b, v: lof_inlier_mask(a, b, v, selection="host")).lower(pts, moved, valid).as_text()


def test_numpy_point_sets_compile_only_the_two_programs():
    from test_fit import compiled_programs

    rng = np.random.default_rng(14)
    pts = rng.normal(size=(3, 37, 3)).astype(np.float32)  # a shape no other test uses
    names = compiled_programs(lambda: np.asarray(lof_inlier_mask(pts, pts + np.float32(0.1), np.ones((3, 37), bool), min_points=20)))
    assert sorted(names) == ["jit(_mask_from_neighbours)", "jit(_pair_distances)"]
