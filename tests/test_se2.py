"""Properties of the SE(2) group, the exponential map and the re-centring."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from motsfusion_jax.core import SE2, apply_object_centric, recentre, uncentre, wrap_angle

finite = dict(allow_nan=False, allow_infinity=False)
coord = st.floats(-80, 80, **finite)
angle = st.floats(-3.1, 3.1, **finite)  # inside (-pi, pi), where log inverts exp
xi_strategy = st.tuples(coord, coord, angle).map(lambda t: np.array(t))
points_strategy = arrays(np.float64, (5, 2), elements=coord)


def close(a, b, atol=1e-9):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=atol, rtol=1e-9)


@given(xi_strategy)
def test_log_inverts_exp(xi):
    close(SE2.exp(jnp.asarray(xi)).log(), xi, atol=1e-8)


@given(xi_strategy, points_strategy)
def test_exp_of_log_is_the_same_motion(xi, points):
    T = SE2.exp(jnp.asarray(xi))
    close(SE2.exp(T.log()).apply(points), T.apply(points), atol=1e-8)


@given(xi_strategy, points_strategy)
def test_compose_with_inverse_is_identity(xi, points):
    T = SE2.exp(jnp.asarray(xi))
    close((T @ T.inverse()).apply(points), points, atol=1e-9)
    close((T.inverse() @ T).apply(points), points, atol=1e-9)
    close(wrap_angle((T @ T.inverse()).theta), 0.0)


@given(xi_strategy, xi_strategy, points_strategy)
def test_composition_applies_right_to_left(xi1, xi2, points):
    T1, T2 = SE2.exp(jnp.asarray(xi1)), SE2.exp(jnp.asarray(xi2))
    close((T1 @ T2).apply(points), T1.apply(T2.apply(points)), atol=1e-8)
    close((T1 @ T2).as_matrix(), T1.as_matrix() @ T2.as_matrix(), atol=1e-9)


@given(xi_strategy, st.tuples(coord, coord).map(np.array), points_strategy)
def test_recentring_preserves_the_transform(xi, centre, points):
    xi = jnp.asarray(xi)
    xi_hat = recentre(xi, centre)
    close(apply_object_centric(xi_hat, centre, points), SE2.exp(xi).apply(points), atol=1e-8)
    close(uncentre(xi_hat, centre), xi, atol=1e-7)


@given(xi_strategy, st.tuples(coord, coord).map(np.array))
def test_recentring_is_the_papers_formula(xi, p):
    T = SE2.exp(jnp.asarray(xi))
    (x, z), th = np.asarray(T.translation), float(xi[2])
    expected = [
        (np.cos(th) - 1) * p[0] - np.sin(th) * p[1] + x,
        np.sin(th) * p[0] + (np.cos(th) - 1) * p[1] + z,
        th,
    ]
    close(recentre(jnp.asarray(xi), p), expected, atol=1e-9)


@given(xi_strategy, xi_strategy)
def test_adjoint_conjugates(xi, xi_t):
    T = SE2.exp(jnp.asarray(xi_t))
    lhs = SE2.exp(T.adjoint() @ jnp.asarray(xi))
    rhs = T @ SE2.exp(jnp.asarray(xi)) @ T.inverse()
    close(lhs.as_matrix(), rhs.as_matrix(), atol=1e-8)


def test_apply_leaves_height_alone_and_matches_the_4x4_matrix():
    T = SE2.exp(jnp.array([1.0, -2.0, 0.3]))
    pts = jnp.array([[1.0, 5.0, 2.0], [-3.0, -1.0, 10.0]])
    moved = T.apply(pts)
    close(moved[:, 1], pts[:, 1])
    close(moved[:, ::2], T.apply(pts[:, ::2]))
    homog = jnp.concatenate([pts, jnp.ones((2, 1))], axis=1)
    close((homog @ T.as_matrix_3d().T)[:, :3], moved)


def test_rotation_convention_is_the_papers():
    # +theta turns the x axis towards z: x' = cos x - sin z, z' = sin x + cos z
    T = SE2(jnp.array(np.pi / 2), jnp.zeros(2))
    close(T.apply(jnp.array([1.0, 0.0])), [0.0, 1.0], atol=1e-12)


def test_batched_transforms_align_with_leading_point_dimensions():
    xi = jnp.array([[1.0, 0.0, 0.1], [0.0, 2.0, -0.2]])
    pts = jnp.arange(12.0).reshape(2, 3, 2)
    batched = SE2.exp(xi).apply(pts)
    for b in range(2):
        close(batched[b], SE2.exp(xi[b]).apply(pts[b]))
    vmapped = jax.vmap(lambda x, p: SE2.exp(x).apply(p))(xi, pts)
    close(vmapped, batched)


def test_exp_is_smooth_through_zero_angle():
    xi = jnp.array([0.7, -0.4, 0.0])
    jac = jax.jacfwd(lambda x: SE2.exp(x).translation)(xi)
    assert np.all(np.isfinite(np.asarray(jac)))
    eps = 1e-4
    for th in (eps / 10, 2 * eps, 1e-3 * 0.999, 1e-3 * 1.001):
        direct = SE2.exp(jnp.array([0.7, -0.4, th])).translation
        a, b = np.sin(th) / th, (1 - np.cos(th)) / th
        close(direct, [a * 0.7 + b * 0.4, b * 0.7 - a * 0.4], atol=1e-12)


def test_matrix_round_trip():
    T = SE2.exp(jnp.array([0.3, 4.0, -1.2]))
    back = SE2.from_matrix(T.as_matrix())
    close(back.log(), T.log())
    close(SE2.from_pose(T.pose).as_matrix(), T.as_matrix())


def test_apply_rejects_bad_points():
    T = SE2.exp(jnp.zeros(3))
    with pytest.raises(ValueError, match=r"\(x, z\).*\(x, y, z\)"):
        T.apply(jnp.zeros((4, 5)))


def test_cumulative_poses_compose_each_run_step_by_step():
    from motsfusion_jax.core import cumulative_poses

    rng = np.random.default_rng(3)
    xi = rng.normal(0, [1.0, 1.0, 0.2], size=(7, 3))
    first = np.array([True, False, False, True, False, False, False])  # two runs: 3 and 4 motions
    poses = np.asarray(cumulative_poses(xi, first))
    for start, stop in ((0, 3), (3, 7)):
        total = SE2.identity(dtype=jnp.float64)
        for i in range(start, stop):
            total = SE2.exp(xi[i]) @ total
            close(poses[i, :2], total.translation, atol=1e-9)
            close(poses[i, 2], total.theta, atol=1e-12)


def test_transfer_moves_points_between_frames_of_a_run():
    from motsfusion_jax.core import cumulative_poses, transfer

    rng = np.random.default_rng(4)
    xi = rng.normal(0, [1.0, 1.0, 0.2], size=(5, 3))
    poses = np.concatenate([np.zeros((1, 3)), np.asarray(cumulative_poses(xi, np.arange(5) == 0))])
    points = rng.normal(0, 5, size=(6, 3))
    # frame 4 -> frame 1 is the inverse of motions 1, 2 and 3 (frame 1 -> 4)
    forward = SE2.exp(xi[3]) @ SE2.exp(xi[2]) @ SE2.exp(xi[1])
    close(transfer(poses[4], poses[1], points), forward.inverse().apply(points), atol=1e-9)
    close(transfer(poses[1], poses[4], points), forward.apply(points), atol=1e-9)
    # a pose per point
    per_point = np.asarray(transfer(np.stack([poses[4], poses[1]] * 3), poses[1], points))
    close(per_point[1::2], points[1::2], atol=1e-9)
    close(per_point[::2], forward.inverse().apply(points[::2]), atol=1e-9)


def test_box_corners_span_the_box_along_its_heading():
    from motsfusion_jax.core import box_corners

    centre, heading, (h, w, l) = np.array([2.0, 1.0, 20.0]), 0.4, (1.5, 1.6, 3.9)
    corners = np.asarray(box_corners(centre, heading, np.array([h, w, l])))
    assert corners.shape == (8, 3)
    along, across = np.array([np.cos(heading), np.sin(heading)]), np.array([-np.sin(heading), np.cos(heading)])
    bev = corners[:, ::2] - centre[::2]
    close(np.sort(np.unique(np.round(bev @ along, 9))), [-l / 2, l / 2])
    close(np.sort(np.unique(np.round(bev @ across, 9))), [-w / 2, w / 2])
    close(np.sort(np.unique(np.round(corners[:, 1] - centre[1], 9))), [-h / 2, h / 2])
    close(corners.mean(axis=0), centre)
    batched = np.asarray(box_corners(np.stack([centre, centre + 1]), np.array([heading, 0.0]), np.array([[h, w, l]] * 2)))
    close(batched[0], corners)
