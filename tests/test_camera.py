"""Camera geometry: back-projection, projection, Jacobians, stereo covariance."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from motsfusion_jax.core import back_project, project, projection_jacobian, stereo_position_covariance, transform_points

# A KITTI-like stereo pair (made-up numbers of the usual size): f = 720 px, baseline 0.54 m,
# both cameras offset from the reference frame as KITTI's colour cameras are.
P2 = np.array([[720.0, 0.0, 610.0, 45.0], [0.0, 720.0, 173.0, 0.2], [0.0, 0.0, 1.0, 0.003]])
P3 = np.array([[720.0, 0.0, 610.0, -343.8], [0.0, 720.0, 173.0, 2.2], [0.0, 0.0, 1.0, 0.003]])
K = P2[:, :3]
P_K = np.concatenate([K, np.zeros((3, 1))], axis=1)  # the camera whose frame K back-projects into

finite = dict(allow_nan=False, allow_infinity=False)
pixels = arrays(np.float64, (6, 2), elements=st.floats(0, 1242, **finite))
depths = arrays(np.float64, (6,), elements=st.floats(0.5, 80, **finite))


@given(pixels, depths)
def test_project_inverts_back_project(uv, depth):
    points = back_project(uv, depth, K)
    np.testing.assert_allclose(np.asarray(points)[:, 2], depth, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(project(points, P_K)), uv, atol=1e-8)


def test_transform_points_with_a_pose_and_its_inverse():
    rng = np.random.default_rng(0)
    angle = 0.3
    T = np.eye(4)
    T[:3, :3] = [[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]]
    T[:3, 3] = [1.0, -0.2, 5.0]
    pts = rng.normal(size=(7, 3))
    world = transform_points(T, pts)
    np.testing.assert_allclose(np.asarray(world), pts @ T[:3, :3].T + T[:3, 3], atol=1e-12)
    back = transform_points(np.linalg.inv(T), world)
    np.testing.assert_allclose(np.asarray(back), pts, atol=1e-12)
    # one pose per frame, aligned with the leading dimension
    poses = np.stack([np.eye(4), T])
    both = transform_points(poses, np.stack([pts, pts]))
    np.testing.assert_allclose(np.asarray(both[1]), np.asarray(world), atol=1e-12)
    np.testing.assert_allclose(np.asarray(both[0]), pts, atol=1e-12)


def test_projection_jacobian_matches_autodiff():
    pts = jnp.array([[1.0, 0.5, 10.0], [-4.0, 1.5, 35.0], [0.1, -0.3, 6.0]])
    jac = projection_jacobian(pts, P2)
    auto = jax.vmap(jax.jacfwd(lambda p: project(p, P2)))(pts)
    np.testing.assert_allclose(np.asarray(jac), np.asarray(auto), rtol=1e-10, atol=1e-12)


@given(arrays(np.float64, (4, 3), elements=st.floats(-10, 10, **finite)))
def test_covariance_is_symmetric_positive_definite(offsets):
    pts = offsets + np.array([0.0, 0.0, 30.0])  # in front of the cameras, 20-40 m
    cov = np.asarray(stereo_position_covariance(pts, P2, P3))
    np.testing.assert_allclose(cov, np.swapaxes(cov, -1, -2), rtol=1e-12, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_covariance_grows_with_depth_about_quadratically():
    depth = np.array([5.0, 10.0, 20.0, 40.0])
    pts = np.stack([np.full(4, 1.0), np.full(4, 0.5), depth], axis=1)
    cov = np.asarray(stereo_position_covariance(pts, P2, P3))
    sigma_z = np.sqrt(cov[:, 2, 2])
    sigma_x = np.sqrt(cov[:, 0, 0])
    # stereo depth error grows like z^2 / (f b); the lateral error like z
    np.testing.assert_allclose(sigma_z[1:] / sigma_z[:-1], 4.0, rtol=0.05)
    np.testing.assert_allclose(sigma_x[1:] / sigma_x[:-1], 2.0, rtol=0.2)
    # closed form of a rectified pair: z = f b / d, var(d) = var(u_L) + var(u_R) = 2 * 0.5 px^2
    f, b = 720.0, (P2[0, 3] - P3[0, 3]) / 720.0
    expected = depth**2 / (f * b) * np.sqrt(2 * 0.5)
    np.testing.assert_allclose(sigma_z, expected, rtol=0.05)


def test_world_covariance_is_the_rotated_camera_covariance():
    angle = 0.4
    R = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [3.0, 0.0, -7.0]
    cam = np.array([[2.0, 1.0, 25.0]])
    world = cam @ R.T + T[:3, 3]
    cov_cam = np.asarray(stereo_position_covariance(cam, P2, P3))
    cov_world = np.asarray(stereo_position_covariance(world, P2, P3, T_world_cam=T))
    np.testing.assert_allclose(cov_world, R @ cov_cam @ R.T, rtol=1e-9)


def test_float32_stays_float32():
    pts = np.array([[1.0, 0.5, 12.0]], np.float32)
    assert stereo_position_covariance(pts, P2.astype(np.float32), P3.astype(np.float32)).dtype == jnp.float32


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: back_project(np.zeros((3, 3)), np.ones(3), K), "uv"),
        (lambda: back_project(np.zeros((3, 2)), np.ones(4), K), "depth"),
        (lambda: back_project(np.zeros((3, 2)), np.ones(3), np.eye(4)), "K"),
        (lambda: project(np.zeros((3, 2)), P2), "points"),
        (lambda: project(np.zeros((3, 3)), P2[:2]), "P"),
        (lambda: stereo_position_covariance(np.zeros((2, 3)), P2, np.eye(3)), "P_right"),
        (lambda: transform_points(np.eye(3), np.zeros((2, 3))), "T_b_a"),
        (lambda: project(np.zeros((3, 3), complex), P2), "points"),
    ],
)
def test_bad_shapes_name_the_argument(call, name):
    with pytest.raises(ValueError, match=rf"^{name} must"):
        call()


# ------------------------------------------------------------------ depth models


def _rotation_y(angle):
    c, s = np.cos(angle), np.sin(angle)
    T = np.eye(4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    T[:3, 3] = [3.0, 0.2, -7.0]
    return T


def test_the_stereo_depth_model_is_the_stereo_covariance():
    from motsfusion_jax.core.depth_model import StereoDepth, point_covariances

    rng = np.random.default_rng(3)
    T = np.stack([_rotation_y(a) for a in (0.0, 0.3, -1.1)])
    cam = np.stack([rng.uniform(-5, 5, 4), rng.uniform(-1, 1, 4), rng.uniform(5, 60, 4)], -1)
    world = np.einsum("tij,nj->tni", T[:, :3, :3], cam) + T[:, None, :3, 3]  # (3 poses, 4 points, 3)
    ours = np.asarray(point_covariances(StereoDepth(), world, P2, P3, T))
    np.testing.assert_allclose(ours, np.asarray(stereo_position_covariance(world, P2, P3, T_world_cam=T)), rtol=1e-12)


@pytest.mark.parametrize("name", ["lidar", "mono"])
def test_ray_depth_models_grow_with_distance_as_their_sensor(name):
    import jax.numpy as jnp

    from motsfusion_jax.core.depth_model import depth_model, point_covariances

    model = depth_model(name)
    z = np.array([10.0, 20.0, 40.0])
    cam = np.stack([np.zeros(3), np.zeros(3), z], -1)  # on the optical axis: depth is z
    T = np.tile(_rotation_y(0.4), (3, 1, 1))
    world = np.einsum("ij,nj->ni", T[0, :3, :3], cam) + T[0, :3, 3]
    cov = np.asarray(point_covariances(model, world, P2, P3, T))
    R = T[0, :3, :3]
    cov_cam = np.einsum("ji,njk,kl->nil", R, cov, R)  # back into the camera frame
    along, across = np.sqrt(cov_cam[:, 2, 2]), np.sqrt(cov_cam[:, 0, 0])
    if name == "lidar":
        np.testing.assert_allclose(along, float(model.range_sigma), rtol=1e-9)  # the same at every range
    else:
        np.testing.assert_allclose(along, float(model.relative_sigma) * z, rtol=1e-9)  # linear in depth
    np.testing.assert_allclose(across[1:] / across[:-1], 2.0, rtol=1e-9)  # a pixel's footprint
    # differentiable in its parameters
    field = "range_sigma" if name == "lidar" else "relative_sigma"
    grad = jax.grad(lambda v: jnp.sum(point_covariances(type(model)(**{field: v}), world, P2, P3, T)))(jnp.asarray(0.1))
    assert np.isfinite(float(grad)) and float(grad) > 0


def test_an_unknown_depth_model_is_refused_when_the_config_is_built():
    from motsfusion_jax.tracking import FusionConfig

    with pytest.raises(ValueError, match="depth_model must be one of 'stereo', 'lidar', 'mono', got 'radar'"):
        FusionConfig(depth_model="radar")


def test_pixels_to_world_and_back_with_a_pose_per_point():
    from motsfusion_jax.core import pixels_to_world, world_to_pixels

    rng = np.random.default_rng(5)
    uv = rng.uniform([0, 0], [1242, 375], size=(4, 2))
    depth = rng.uniform(2, 60, size=4)
    poses = np.tile(np.eye(4), (4, 1, 1))
    for k, angle in enumerate((0.0, 0.2, -0.5, 1.0)):
        c, s = np.cos(angle), np.sin(angle)
        poses[k, :3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        poses[k, :3, 3] = [k, 0.1 * k, 3.0 * k]
    world = np.asarray(pixels_to_world(uv, depth, K, poses))
    expected = np.asarray(transform_points(poses, back_project(uv, depth, K)))
    np.testing.assert_allclose(world, expected, rtol=1e-12)
    back, z = world_to_pixels(world, poses, P_K)
    np.testing.assert_allclose(np.asarray(back), uv, atol=1e-8)
    np.testing.assert_allclose(np.asarray(z), depth, rtol=1e-12)
    # the same poses named by index into a stack of frames (two frames, points out of frame order)
    frames, index = poses[[2, 0]], np.array([1, 0, 0, 1])
    indexed = np.asarray(pixels_to_world(uv, depth, K, frames, index))
    np.testing.assert_array_equal(indexed, np.asarray(pixels_to_world(uv, depth, K, frames[index])))
    np.testing.assert_allclose(indexed, np.asarray(transform_points(frames[index], back_project(uv, depth, K))), rtol=1e-12)


def test_the_calibrations_own_frame_projections_agree_with_p2_and_p3():
    from motsfusion_jax.host.formats.kitti import Calibration

    calib = Calibration(P2, P3)
    offset = np.linalg.solve(K, P2[:, 3])  # the left colour camera's centre in the reference frame
    reference = np.array([[1.0, -0.5, 12.0], [-4.0, 1.2, 30.0]])
    own = reference + offset  # the same points in the left colour camera's frame
    np.testing.assert_allclose(np.asarray(project(own, calib.left_projection)), np.asarray(project(reference, P2)), atol=1e-9)
    np.testing.assert_allclose(np.asarray(project(own, calib.right_projection)), np.asarray(project(reference, P3)), atol=1e-9)


def test_residual_information_inverts_the_two_points_bird_s_eye_covariances():
    from motsfusion_jax.core.depth_model import depth_model, point_covariances, residual_information

    model = depth_model("stereo")
    points = np.stack([np.array([[1.0, 0.5, 12.0], [-3.0, 1.0, 35.0]]), np.array([[1.2, 0.5, 11.5], [-3.1, 1.0, 34.0]])])
    poses = np.tile(np.eye(4), (2, 2, 1, 1))
    poses[1, :, 2, 3] = 0.8  # the camera moved forward
    info = np.asarray(residual_information(model, points, P_K, P3, poses, 0.1))
    cov = np.asarray(point_covariances(model, points, P_K, P3, poses))[..., ::2, ::2].sum(axis=0) + 0.01 * np.eye(2)
    np.testing.assert_allclose(info, np.linalg.inv(cov), rtol=1e-10)


@pytest.mark.slow
def test_the_pixel_variance_traces_under_jit_vmap_and_grad():
    from motsfusion_jax.core import stereo_position_covariance
    from motsfusion_jax.scenes.synth import SYNTH_CALIB

    points = np.array([[1.0, 0.5, 12.0], [-3.0, 1.0, 40.0]])
    P2, P3 = SYNTH_CALIB.left_projection, SYNTH_CALIB.right_projection
    trace = lambda s: jnp.trace(stereo_position_covariance(points, P2, P3, pixel_variance=s), axis1=-2, axis2=-1).sum()
    eager = trace(0.5)
    np.testing.assert_allclose(jax.jit(trace)(0.5), eager, rtol=1e-12)
    np.testing.assert_allclose(jax.vmap(trace)(jnp.array([0.5, 1.0])), [eager, 2 * eager], rtol=1e-12)
    # the covariance is linear in the pixel variance: d trace / d s = trace / s
    np.testing.assert_allclose(jax.grad(trace)(0.5), eager / 0.5, rtol=1e-10)
    with pytest.raises(ValueError, match="pixel_variance must be positive"):
        stereo_position_covariance(points, P2, P3, pixel_variance=-1.0)
