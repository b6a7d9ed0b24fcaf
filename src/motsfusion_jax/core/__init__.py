"""The JAX geometry core (pure, jit-compiled, batched, differentiable); it imports no other part of the package.

Nothing here does I/O or Python loops over pairs; the host layer gathers work
into padded arrays and makes one call per stage and sequence.

Importing it configures nothing: the tracker's entry points (`tracking.track_sequence`,
`OnlineTracker`, `train-prior`) turn on the persistent compilation cache (`enable_compilation_cache`)
when they are called; a program using the core alone calls it first, if it wants the cache.
"""

from .camera import (
    PIXEL_VARIANCE,
    back_project,
    pixels_to_world,
    project,
    projection_jacobian,
    stereo_position_covariance,
    transform_points,
    world_to_pixels,
)
from .compilation import bucket, cache_folder, enable_compilation_cache
from .fit import MIN_POINTS, FitConfig, Se2Fit, fit_se2
from .lof import local_outlier_factor, lof_inlier_mask
from .motion import extrapolate, mahalanobis
from .se2 import SE2, apply_object_centric, box_corners, cumulative_poses, recentre, transfer, uncentre, wrap_angle

__all__ = [
    "MIN_POINTS",
    "PIXEL_VARIANCE",
    "SE2",
    "FitConfig",
    "Se2Fit",
    "apply_object_centric",
    "back_project",
    "box_corners",
    "bucket",
    "cache_folder",
    "cumulative_poses",
    "enable_compilation_cache",
    "extrapolate",
    "fit_se2",
    "local_outlier_factor",
    "lof_inlier_mask",
    "mahalanobis",
    "pixels_to_world",
    "project",
    "projection_jacobian",
    "recentre",
    "stereo_position_covariance",
    "transfer",
    "transform_points",
    "uncentre",
    "world_to_pixels",
    "wrap_angle",
]
