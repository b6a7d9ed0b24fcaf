"""The core's settings as typed values, importable without JAX (a configuration is read before anything computes).

`FitConfig` is how `fit.fit_se2` fits, `LofConfig` how `lof.lof_inlier_mask` filters; each field's default is
the released code's value and the keyword of the same name's default.  `PROCESS_NOISE` is the motion models'
default uncertainty growth.  `tracking.config.FusionConfig` embeds the first two and `MergeConfig` the third,
so every default is written here once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

RobustLoss = Literal["huber", "cauchy"] | None
Init = Literal["closed_form", "zero"]

#: Metres per extrapolated frame added (in quadrature, on each axis) to a predicted centre's standard deviation.
PROCESS_NOISE = 0.3

#: A 3D detector's box-centre noise per class (car, pedestrian): the standard deviation at 0 m and its growth per
#: metre along the viewing ray, then across it (`box_model.RangeBoxNoise`; fitted to PointRCNN by experiments/box_noise.py).
BOX_NOISE = ((0.0523, 0.00349, 0.0587, 0.00149), (0.0478, 0.00152, 0.0530, 0.00180))

#: Neighbourhood size of the released code's LOF filter.
LOF_NEIGHBOURS = 20
#: The LOF filter only runs on sets with more than this many points.
LOF_MIN_POINTS = 100
#: The LOF filter's result is kept only if more than this many points survive.
LOF_MIN_INLIERS = 10


@dataclass(frozen=True)
class FitConfig:
    """How `fit.fit_se2` fits: its settings as one typed value, each field the `fit_se2` keyword of its name."""

    robust: RobustLoss = None  # None: plain least squares (the paper); "huber" or "cauchy": reweighted
    robust_scale: float = 0.3  # metres of point distance (whitened: standard deviations)
    robust_iterations: int = 4  # reweighting rounds after the first plain fit
    max_steps: int = 20  # Gauss-Newton steps per whitened solve
    rtol: float | None = None  # Gauss-Newton tolerances on xi (None: 1e-5 in float32, 1e-11 in float64)
    atol: float | None = None
    init: Init = "closed_form"  # the whitened solve's start: the plain fit's motion, or "zero"

    def __post_init__(self):
        if self.robust not in (None, "huber", "cauchy"):
            raise ValueError(f"robust must be None (plain least squares; \"none\" in TOML), 'huber' or 'cauchy', got {self.robust!r}")
        if self.init not in ("closed_form", "zero"):
            raise ValueError(f"init must be 'closed_form' or 'zero', got {self.init!r}")
        if isinstance(self.robust_scale, bool) or not isinstance(self.robust_scale, (int, float)) or not self.robust_scale > 0:
            raise ValueError(f"robust_scale must be positive, got {self.robust_scale!r}")
        for name in ("robust_iterations", "max_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a whole number, at least 1, got {value!r}")

    def keywords(self) -> dict:
        """These settings as `fit.fit_se2`'s keywords: ``fit_se2(src, dst, valid, **config.keywords())``."""
        return {"robust": self.robust, "robust_scale": self.robust_scale, "robust_iterations": self.robust_iterations,
                "max_steps": self.max_steps, "rtol": self.rtol, "atol": self.atol, "init": self.init}


@dataclass(frozen=True)
class LofConfig:
    """How `lof.lof_inlier_mask` filters a pair's correspondences (the released code's values)."""

    neighbours: int = LOF_NEIGHBOURS  # k
    min_points: int = LOF_MIN_POINTS  # sets with more valid correspondences than this are filtered
    min_inliers: int = LOF_MIN_INLIERS  # and keep the filter's result when more than this many remain

    def __post_init__(self):
        for name, least in (("neighbours", 1), ("min_points", 0), ("min_inliers", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise ValueError(f"{name} must be a whole number, at least {least}, got {value!r}")

    def keywords(self) -> dict:
        """These settings as `lof.lof_inlier_mask`'s keywords: ``lof_inlier_mask(a, b, valid, **config.keywords())``."""
        return {"k": self.neighbours, "min_points": self.min_points, "min_inliers": self.min_inliers}
