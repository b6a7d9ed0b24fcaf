"""The core's jaxtyping shape annotations hold: each public function checked at run time (jaxtyping with beartype).

Every annotated function of the core is called with arrays of the shapes its
annotations name, through `jaxtyped(typechecker=beartype)`, so an annotation
that disagrees with what the function takes or returns fails here; and a
wrong shape is refused by the checker, so the check can fail at all.
The jit-compiled functions are checked unjitted (``__wrapped__``), where the
checker sees their Python arguments.
"""

import inspect

import jax.numpy as jnp
import numpy as np
import pytest
from beartype import beartype
from jaxtyping import TypeCheckError, jaxtyped

from motsfusion_jax.core import (
    SE2,
    apply_object_centric,
    back_project,
    box_corners,
    cumulative_poses,
    extrapolate,
    fit_se2,
    local_outlier_factor,
    lof_inlier_mask,
    mahalanobis,
    pixels_to_world,
    project,
    projection_jacobian,
    recentre,
    stereo_position_covariance,
    transfer,
    transform_points,
    uncentre,
    world_to_pixels,
)
from motsfusion_jax.core.depth_model import LidarDepth, MonoDepth, StereoDepth
from motsfusion_jax.core.linalg3 import cholesky3, inv_spd3, solve_spd3
from motsfusion_jax.core.motion import constant_turn_path, inverse_quadratic
from motsfusion_jax.core.motion_model import ConstantTurn, Stationary

rng = np.random.default_rng(0)
f32 = lambda *shape, scale=1.0: jnp.asarray(rng.normal(0, scale, size=shape), jnp.float32)
K = jnp.asarray([[720.0, 0, 610], [0, 720, 173], [0, 0, 1]], jnp.float32)
P = jnp.concatenate([K, jnp.zeros((3, 1), jnp.float32)], axis=1)
P_right = P.at[0, 3].set(-388.8)
POSE = jnp.eye(4, dtype=jnp.float32)
POSES = jnp.tile(POSE, (5, 1, 1))
AHEAD = f32(5, 3) + jnp.asarray([0.0, 0.0, 20.0], jnp.float32)
SPD = jnp.tile(jnp.eye(3, dtype=jnp.float32) * 2.0, (4, 1, 1))
COV2 = jnp.tile(jnp.eye(2, dtype=jnp.float32), (4, 1, 1))


def checked(fn):
    return jaxtyped(typechecker=beartype)(getattr(fn, "__wrapped__", fn))


CASES = {
    "back_project": (back_project, (f32(5, 2, scale=100), jnp.abs(f32(5)) + 1, K), {}),
    "transform_points": (transform_points, (POSES, f32(5, 7, 3)), {}),
    "pixels_to_world": (pixels_to_world, (f32(5, 2, scale=100), jnp.abs(f32(5)) + 1, K, POSES), {}),
    "world_to_pixels": (world_to_pixels, (AHEAD, POSES, P), {}),
    "project": (project, (AHEAD, P), {}),
    "projection_jacobian": (projection_jacobian, (AHEAD, P), {}),
    "stereo_position_covariance": (stereo_position_covariance, (AHEAD, P, P_right), {"T_world_cam": POSE}),
    "SE2.exp": (SE2.exp, (f32(4, 3),), {}),
    "recentre": (recentre, (f32(4, 3), f32(4, 3)), {}),
    "uncentre": (uncentre, (f32(4, 3), f32(4, 2)), {}),
    "apply_object_centric": (apply_object_centric, (f32(4, 3), f32(4, 3), f32(4, 6, 3)), {}),
    "cumulative_poses": (cumulative_poses, (f32(5, 3), jnp.arange(5) % 2 == 0), {}),
    "transfer": (transfer, (f32(5, 3), f32(5, 3), f32(5, 3)), {}),
    "box_corners": (box_corners, (f32(2, 3), f32(2), jnp.abs(f32(2, 3)) + 1), {}),
    "constant_turn_path": (constant_turn_path, (f32(4, 3), f32(4, 2), jnp.arange(3), False), {}),
    "extrapolate": (extrapolate, (f32(4, 3), f32(4, 2), 3), {}),
    "inverse_quadratic": (inverse_quadratic, (f32(4, 2), COV2), {}),
    "mahalanobis": (mahalanobis, (f32(4, 2), COV2, f32(4, 2), COV2), {}),
    "cholesky3": (cholesky3, (SPD,), {}),
    "inv_spd3": (inv_spd3, (SPD,), {}),
    "solve_spd3": (solve_spd3, (SPD, f32(4, 3)), {}),
    "fit_se2": (fit_se2, (f32(3, 12, 3), f32(3, 12, 3), jnp.ones((3, 12), bool)), {}),
    "local_outlier_factor": (local_outlier_factor, (f32(2, 30, 3), jnp.ones((2, 30), bool)), {"selection": "top_k"}),
    "lof_inlier_mask": (lof_inlier_mask, (f32(2, 30, 3), f32(2, 30, 3), jnp.ones((2, 30), bool)), {"selection": "top_k"}),
    "StereoDepth.covariance": (StereoDepth().covariance, (AHEAD, P, P_right, POSES), {}),
    "LidarDepth.covariance": (LidarDepth().covariance, (AHEAD, P, P_right, POSES), {}),
    "MonoDepth.covariance": (MonoDepth().covariance, (AHEAD, P, P_right, POSES), {}),
    "ConstantTurn.summarise": (ConstantTurn().summarise, (f32(4, 6, 3), jnp.ones((4, 6), bool), f32(4, 2), COV2, jnp.ones(4, jnp.int32)), {}),
    "Stationary.summarise": (Stationary().summarise, (f32(4, 6, 3), jnp.ones((4, 6), bool), f32(4, 2), COV2, jnp.ones(4, jnp.int32)), {}),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", CASES)
def test_annotations_hold_at_run_time(name):
    fn, args, kwargs = CASES[name]
    annotations = inspect.get_annotations(getattr(fn, "__wrapped__", fn))
    assert "return" in annotations and len(annotations) > 1, f"{name} is not annotated, so nothing would be checked"
    checked(fn)(*args, **kwargs)


@pytest.mark.parametrize("model", [ConstantTurn(), Stationary()], ids=["ConstantTurn", "Stationary"])
def test_motion_model_predictions_have_their_annotated_shapes(model):
    state = checked(model.summarise)(f32(4, 6, 3), jnp.ones((4, 6), bool), f32(4, 2), COV2, jnp.ones(4, jnp.int32))
    checked(model.predict)(state, jnp.arange(3), False)


@pytest.mark.parametrize("name, bad", [
    ("transfer", (f32(5, 2), f32(5, 3), f32(5, 3))),  # a pose needs (x, z, theta)
    ("mahalanobis", (f32(4, 2), COV2, f32(3, 2), COV2[:3])),  # the batch dimensions disagree
    ("box_corners", (f32(2, 3), f32(3), jnp.abs(f32(2, 3)))),  # one heading too many
])
def test_a_wrong_shape_is_refused_by_the_checker(name, bad):
    with pytest.raises(TypeCheckError):
        checked(CASES[name][0])(*bad)
