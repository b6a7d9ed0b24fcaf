"""The JAX geometry core (pure, jit-compiled, batched, differentiable); it imports no other part of the package.

Nothing here does I/O or Python loops over pairs; the host layer gathers work
into padded arrays and makes one call per stage and sequence.

Importing it configures nothing and imports no JAX (each name comes from its module on first use,
and `settings` needs no JAX at all): the tracker's entry points (`tracking.track_sequence`,
`OnlineTracker`, `train-prior`) turn on the persistent compilation cache (`enable_compilation_cache`)
when they are called; a program using the core alone calls it first, if it wants the cache.
"""

from .exports import lazy_exports

# where each public name lives; imported on first use, so that reading a configuration (`settings`)
# does not pay for importing JAX
_HOME = {
    "apply_object_centric": "se2",
    "back_project": "camera",
    "box_corners": "se2",
    "box_overlaps": "overlap",
    "bucket": "compilation",
    "cache_folder": "compilation",
    "cumulative_poses": "se2",
    "enable_compilation_cache": "compilation",
    "extrapolate": "motion",
    "fit_se2": "fit",
    "FitConfig": "settings",
    "local_outlier_factor": "lof",
    "lof_inlier_mask": "lof",
    "LofConfig": "settings",
    "mahalanobis": "motion",
    "MIN_POINTS": "fit",
    "PIXEL_VARIANCE": "camera",
    "pixels_to_world": "camera",
    "project": "camera",
    "projection_jacobian": "camera",
    "recentre": "se2",
    "SE2": "se2",
    "Se2Fit": "fit",
    "stereo_position_covariance": "camera",
    "transfer": "se2",
    "transform_points": "camera",
    "uncentre": "se2",
    "world_to_pixels": "camera",
    "wrap_angle": "se2",
}


__getattr__, __all__ = lazy_exports(__name__, _HOME)
