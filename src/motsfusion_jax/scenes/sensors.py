"""Seeded sensor models: what a depth network, a flow network and a detector would report.

Each model takes the exact rendering and a NumPy generator and returns what
the tracker reads.  Defaults are documented beside each model; all are
plain keyword arguments of frozen dataclasses, so an experiment can vary them.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..host.formats.mots import CAR, PEDESTRIAN
from ..host.rle import encode_mask
from .render import FrameRender

DEPTH_MODELS = ("stereo", "lidar", "mono", "none")


def _edge_map(instance: np.ndarray, width: int) -> np.ndarray:
    """Pixels within ``width`` px of a change of instance (object boundaries)."""
    inst = instance.astype(np.int32)
    edge = np.zeros(inst.shape, bool)
    edge[:, 1:] |= inst[:, 1:] != inst[:, :-1]
    edge[:, :-1] |= inst[:, 1:] != inst[:, :-1]
    edge[1:, :] |= inst[1:, :] != inst[:-1, :]
    edge[:-1, :] |= inst[1:, :] != inst[:-1, :]
    if width > 1:
        edge = cv2.dilate(edge.astype(np.uint8), np.ones((2 * width - 1, 2 * width - 1), np.uint8)) > 0
    return edge


def _neighbour_values(values: np.ndarray, mask: np.ndarray, rng, reach: int) -> np.ndarray:
    """For masked pixels, the value of a random pixel up to ``reach`` px away (edge mixing)."""
    rows, cols = np.nonzero(mask)
    dr = rng.integers(-reach, reach + 1, size=rows.size)
    dc = rng.integers(-reach, reach + 1, size=rows.size)
    r = np.clip(rows + dr, 0, values.shape[0] - 1)
    c = np.clip(cols + dc, 0, values.shape[1] - 1)
    out = values.copy()
    out[rows, cols] = values[r, c]
    return out


@dataclass(frozen=True)
class DepthModel:
    """Depth sensors, after the paper's depth table (Table II).

    * ``stereo``: disparity ``f b / z`` with Gaussian noise (``disparity_noise_px``),
      ``outlier_fraction`` of pixels replaced by random disparities, and depths
      mixed across object edges (``edge_px``); dense.
    * ``lidar``: exact depth on ``lidar_density`` of the pixels, chosen at random
      below the horizon rows a roof scanner covers; sparse.
    * ``mono``: per-frame scale error (log-normal, ``mono_scale_sigma``) times
      per-pixel relative noise (``mono_relative_noise``); dense.
    * ``none``: no depth.
    """

    kind: str = "stereo"
    disparity_noise_px: float = 0.5
    outlier_fraction: float = 0.03
    edge_px: int = 2
    lidar_density: float = 0.041
    mono_scale_sigma: float = 0.1
    mono_relative_noise: float = 0.08

    def __post_init__(self):
        if self.kind not in DEPTH_MODELS:
            raise ValueError(f"depth model must be one of {', '.join(DEPTH_MODELS)}, got {self.kind!r}")

    def measure(self, render: FrameRender, focal: float, baseline: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray] | None:
        """``(depth, valid)`` as this sensor reports it, or None for ``none``."""
        exact = render.depth.astype(np.float64)
        if self.kind == "none":
            return None
        if self.kind == "lidar":
            h = exact.shape[0]
            eligible = np.zeros(exact.shape, bool)
            eligible[int(0.4 * h):] = True  # a roof LiDAR sees the lower 60 % of the image ...
            eligible &= exact < 80.0  # ... out to 80 m
            share = min(1.0, self.lidar_density * exact.size / max(eligible.sum(), 1))
            valid = eligible & (rng.uniform(size=exact.shape) < share)
            return np.where(valid, exact, 0.0).astype(np.float32), valid
        if self.kind == "mono":
            scale = np.exp(rng.normal(scale=self.mono_scale_sigma))
            noisy = exact * scale * (1.0 + rng.normal(scale=self.mono_relative_noise, size=exact.shape))
            noisy = np.clip(noisy, 0.5, None)
            return noisy.astype(np.float32), np.ones(exact.shape, bool)
        disparity = focal * baseline / exact
        disparity = disparity + rng.normal(scale=self.disparity_noise_px, size=exact.shape)
        edges = _edge_map(render.instance, self.edge_px)
        disparity = np.where(edges, _neighbour_values(disparity, edges, rng, self.edge_px), disparity)
        outliers = rng.uniform(size=exact.shape) < self.outlier_fraction
        disparity = np.where(outliers, rng.uniform(0.5, 100.0, size=exact.shape), disparity)
        disparity = np.clip(disparity, focal * baseline / 150.0, None)
        return (focal * baseline / disparity).astype(np.float32), np.ones(exact.shape, bool)


#: Depth errors are measured where a LiDAR would measure (as the paper's table does): up to 80 m.
EPE_MAX_DEPTH = 80.0


def depth_error(exact: np.ndarray, measured: np.ndarray, valid: np.ndarray) -> tuple[float, float]:
    """(mean absolute depth error in metres over valid pixels closer than 80 m, density)."""
    scored = valid & (exact < EPE_MAX_DEPTH)
    if not scored.any():
        return float("nan"), float(valid.mean())
    return float(np.mean(np.abs(measured[scored] - exact[scored]))), float(valid.mean())


@dataclass(frozen=True)
class FlowModel:
    """Flow network stand-in: Gaussian ``noise_px`` everywhere, and near occlusion boundaries
    (``edge_px``) a fraction ``edge_outlier_fraction`` of the vectors taken from a neighbour."""

    noise_px: float = 0.3
    edge_px: int = 2
    edge_outlier_fraction: float = 0.3
    exact: bool = False

    def measure(self, flow: np.ndarray, valid: np.ndarray, instance: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
        if self.exact:
            return flow, valid
        noisy = flow + rng.normal(scale=self.noise_px, size=flow.shape)
        edges = _edge_map(instance, self.edge_px) & (rng.uniform(size=instance.shape) < self.edge_outlier_fraction)
        for c in range(2):
            noisy[..., c] = np.where(edges, _neighbour_values(noisy[..., c], edges, rng, 3 * self.edge_px), noisy[..., c])
        return np.where(valid[..., None], noisy, 0.0).astype(np.float32), valid


@dataclass(frozen=True)
class SimulatedDetector:
    """Detections from the ground truth, with the failure modes of a real detector.

    A visible car or pedestrian is missed with probability
    ``base_miss + occlusion_miss * (max(0, occlusion - occlusion_knee) / (1 - occlusion_knee))^2
    + truncation_miss * truncation + distance_miss * max(0, z - far_m) / 30
    + small_miss`` (the last if under ``small_px`` visible pixels), clipped to
    [0, 1].  Masks are the visible pixels, dilated or eroded by up to
    ``mask_jitter_px``; boxes are the mask's box jittered by ``box_jitter_px``.
    False positives: ``false_positives_per_frame`` blobs on the background on
    average.  Scores like TrackR-CNN's: Beta(20, 0.6) for true detections (89 %
    above the released pedestrian threshold 0.9289), Beta(3, 2) for false ones.
    The defaults give cars about recall 0.9 and precision 0.95 on the synthetic
    street (measured by the generator and printed).
    """

    base_miss: float = 0.01
    occlusion_miss: float = 0.35
    occlusion_knee: float = 0.75
    truncation_miss: float = 0.2
    distance_miss: float = 0.05
    far_m: float = 50.0
    small_miss: float = 0.15
    small_px: int = 40
    mask_jitter_px: int = 1
    box_jitter_px: float = 1.5
    false_positives_per_frame: float = 0.5
    min_visible_px: int = 20
    true_score_beta: tuple[float, float] = (20.0, 0.6)
    false_score_beta: tuple[float, float] = (3.0, 2.0)
    scripted_dropouts: bool = True  # honour the scene's scripted detector drop-outs

    def miss_probability(self, occlusion, truncation, distance, visible_px) -> np.ndarray:
        hidden = np.clip((np.asarray(occlusion) - self.occlusion_knee) / (1.0 - self.occlusion_knee), 0.0, None)
        p = (
            self.base_miss
            + self.occlusion_miss * np.square(hidden)
            + self.truncation_miss * np.asarray(truncation)
            + self.distance_miss * np.clip((np.asarray(distance) - self.far_m) / 30.0, 0.0, None)
            + np.where(np.asarray(visible_px) < self.small_px, self.small_miss, 0.0)
        )
        return np.clip(p, 0.0, 1.0)

    def detect(self, render: FrameRender, classes: np.ndarray, distances: np.ndarray, rng, forced_misses: set[int] = frozenset()):
        """Detections of one frame: list of ``(class_id, score, box, rle, gt_index or -1)``."""
        height, width = render.depth.shape
        out = []
        n = len(classes)
        occlusion = 1.0 - render.visible_area / np.maximum(render.full_area, 1)
        p_miss = self.miss_probability(occlusion, render.truncation, distances, render.visible_area)
        draws = rng.uniform(size=n)
        for k in range(n):
            if classes[k] not in (CAR, PEDESTRIAN) or render.visible_area[k] < self.min_visible_px:
                continue
            if (self.scripted_dropouts and k in forced_misses) or draws[k] < p_miss[k]:
                continue
            mask = render.instance == k
            mask = self._jitter_mask(mask, rng)
            if mask.sum() < self.min_visible_px:
                continue
            out.append((int(classes[k]), float(rng.beta(*self.true_score_beta)), self._box(mask, rng, width, height), encode_mask(mask), k))
        for _ in range(rng.poisson(self.false_positives_per_frame)):
            fp = self._false_positive(render, rng)
            if fp is not None:
                out.append((int(rng.choice([CAR, PEDESTRIAN], p=[0.7, 0.3])), float(rng.beta(*self.false_score_beta)), self._box(fp, rng, width, height), encode_mask(fp), -1))
        return out

    def _jitter_mask(self, mask: np.ndarray, rng) -> np.ndarray:
        j = int(rng.integers(-self.mask_jitter_px, self.mask_jitter_px + 1)) if self.mask_jitter_px else 0
        if j == 0:
            return mask
        kernel = np.ones((3, 3), np.uint8)
        op = cv2.dilate if j > 0 else cv2.erode
        return op(mask.astype(np.uint8), kernel, iterations=abs(j)) > 0

    def _box(self, mask, rng, width, height):
        rows, cols = np.nonzero(mask)
        box = np.array([cols.min(), rows.min(), cols.max() + 1, rows.max() + 1], float)
        box += rng.normal(scale=self.box_jitter_px, size=4)
        box[[0, 2]] = np.clip(np.sort(box[[0, 2]]), 0, width)
        box[[1, 3]] = np.clip(np.sort(box[[1, 3]]), 0, height)
        return tuple(float(v) for v in box)

    def _false_positive(self, render: FrameRender, rng):
        height, width = render.depth.shape
        cy, cx = rng.uniform(0.35 * height, 0.8 * height), rng.uniform(0, width)
        ry, rx = rng.uniform(8, 30), rng.uniform(6, 40)
        yy, xx = np.ogrid[:height, :width]
        blob = ((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 <= 1.0
        blob &= render.instance < 0
        return blob if blob.sum() >= self.min_visible_px else None


def box_mask(box_depth: np.ndarray, scene_depth: np.ndarray, tolerance: float = 0.3) -> np.ndarray:
    """Visible part of a box against the scene: pixels where its surface is not behind the scene."""
    return np.isfinite(box_depth) & (box_depth <= scene_depth + tolerance)
