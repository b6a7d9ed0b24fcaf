"""The host side of the geometry the stages share: each gathers its points or boxes into padded arrays and
makes one call into the JAX core (docs/core.md), so a few compiled shapes serve every sequence.

* points: `padded_points`, `moved_into_many` (fused points moved between a tracklet's frames),
  `world_points_of` (pixels with a depth to the world), `image_points` (world to pixels), `position_covariances`
  (the depth model's covariance of world centres);
* boxes: `project_boxes` (a 3D box's corners in the image, its middle and ``rotation_y`` in the camera), `box_iou`;
* predictions: `Reconstruction` (an end and its prediction away from its tracklet), `predicted_centre`,
  `predicted_covariance`, what recovery and the online mode pose an object by.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import numpy as np

from ..core import box_corners, bucket, pixels_to_world, transfer, world_to_pixels
from ..core.box_model import heading_to_rotation_y
from ..core.depth_model import depth_model, point_covariances
from .records import EndMotion, TrackletMotion

POINT_BUCKET = 1024  # points of one core call are padded to a power of two, at least this
POSE_BUCKET = 16  # the poses of `world_points_of`'s frames are padded to a power of two, at least this
WORLD_CALL_POINTS = (4096, 32768)  # `world_points_of` makes one call of the first size, or calls of the second (the last padded)
SMALL_BATCH = 32  # `position_covariances` of at most this many centres (one frame's) is one small compiled call
CENTRE_BUCKET = 256  # more centres are padded to a power of two, at least this
BOX_BATCH = 64  # `project_boxes` pads its boxes to a power of two, at least this


def median_point(points: np.ndarray) -> np.ndarray:
    """``np.median(points, axis=0)`` of ``(k, d)`` points, k >= 1, to the bit (the middle one, or the mean of the two
    middle ones, of each coordinate), at a third of its cost on the few hundred points of a frame."""
    n = len(points)
    ordered = np.sort(points, axis=0)
    return ordered[n // 2].copy() if n % 2 else (ordered[n // 2 - 1] + ordered[n // 2]) / 2


def padded_points(points: np.ndarray, size: int | None = None) -> np.ndarray:
    """``(k, d)`` points as float32 rows of an array of ``size`` rows (by default the power-of-two bucket
    of k, at least `POINT_BUCKET`, so a few compilations serve every call), zeros after them."""
    out = np.zeros((bucket(len(points), POINT_BUCKET) if size is None else size, points.shape[1]), np.float32)
    out[: len(points)] = points
    return out


def moved_into(motion: TrackletMotion, target: int, sources: list[int], points: list[np.ndarray] | None = None) -> list[np.ndarray]:
    """Points of frame indices ``sources`` (their fused points unless ``points`` are given) moved into
    frame index ``target`` by the composed motions (`moved_into_many` of this one request)."""
    return moved_into_many([(motion, target, sources, points)])[0]


def moved_into_many(requests: list[tuple[TrackletMotion, int, list[int], list[np.ndarray] | None]]) -> list[list[np.ndarray]]:
    """`moved_into` of many ``(motion, target, sources, points)`` requests in one `core.transfer` call: every
    point carries the pose of its source frame and of its target."""
    lists = [[motion.points[i] for i in sources] if points is None else points for motion, _, sources, points in requests]
    counts = [len(p) for pts in lists for p in pts]
    n = sum(counts)
    if n == 0:
        return [[np.zeros((0, 3)) for _ in pts] for pts in lists]
    flat = padded_points(np.concatenate([p for pts in lists for p in pts]))
    origin = padded_points(np.repeat(np.concatenate([motion.cumulative[sources] for motion, _, sources, _ in requests]), counts, axis=0),
                           len(flat))
    per_request = [sum(len(p) for p in pts) for pts in lists]
    goal = padded_points(np.repeat(np.stack([motion.cumulative[target] for motion, target, _, _ in requests]), per_request, axis=0),
                         len(flat))
    moved = np.split(np.asarray(transfer(origin, goal, flat), np.float64)[:n], np.cumsum(counts)[:-1])
    out, k = [], 0
    for pts in lists:
        out.append(moved[k:k + len(pts)])
        k += len(pts)
    return out


def object_centric_points(motion: TrackletMotion, reference: int = 0) -> list[np.ndarray]:
    """Every frame's points of a tracklet moved into frame ``frames[reference]`` by the composed motions."""
    return moved_into(motion, reference, list(range(len(motion.frames))))


def world_points_of(seq, frames: list[int], pixels: list[np.ndarray], depths: dict | None = None
                    ) -> list[tuple[np.ndarray, np.ndarray]]:
    """World points of column-major pixels seen at frames (one entry per frame and pixel set) and which
    pixels had a valid depth; `core.pixels_to_world` calls of `WORLD_CALL_POINTS` points for all of them.
    ``depths`` (frame -> `Depth`) holds depth maps the caller has already read."""
    h, w = seq.image_size
    counts = [len(p) for p in pixels]
    n = sum(counts)
    flat = np.concatenate(pixels) if n else np.zeros(0, np.int64)
    cols, rows = np.divmod(flat, h)
    raster = rows * w + cols  # row-major index into the depth maps
    small, chunk = WORLD_CALL_POINTS
    size = small if n <= small else -(-n // chunk) * chunk  # two compiled shapes serve every call
    uv = np.zeros((size, 2), np.float32)
    uv[:n, 0], uv[:n, 1] = cols, rows
    depth = np.ones(size, np.float32)
    ok = np.zeros(n, bool)
    # each point's pose by its frame's index into the frames' poses (the padding's: the identity at the end)
    depths = depths or {}
    maps = {t: depths[t] if t in depths else seq.depth(t) for t in dict.fromkeys(frames)}
    order = {t: k for k, t in enumerate(maps)}
    poses = np.tile(np.eye(4, dtype=np.float32), (bucket(len(maps) + 1, POSE_BUCKET), 1, 1))
    poses[: len(maps)] = seq.poses[list(maps)]
    index = np.full(size, len(maps), np.int32)
    start = 0
    for t, count in zip(frames, counts):
        end = start + count
        index[start:end] = order[t]
        d = maps[t]
        if d is None:
            depth[start:end] = 0.0
        else:
            z, valid = d.at(raster[start:end])
            z = z.astype(np.float32, copy=False)
            depth[start:end] = z
            ok[start:end] = valid & (z > 0)
        start = end
    K = seq.calib.K.astype(np.float32)
    step = min(size, chunk)
    world = np.concatenate([np.asarray(pixels_to_world(uv[a:a + step], depth[a:a + step], K, poses, index[a:a + step]), np.float64)
                            for a in range(0, size, step)])[:n]
    world[~ok] = 0.0
    edges = np.cumsum(counts)[:-1]
    return list(zip(np.split(world, edges), np.split(ok, edges)))


def world_points(seq, t: int, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points of column-major pixels of frame t, and which had a valid depth (`world_points_of`)."""
    return world_points_of(seq, [t], [pixels])[0]


def image_points(seq, frame: int, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(uv, z)`` of world points seen from the left camera at ``frame`` (`core.world_to_pixels`),
    the points padded to a power of two so a few compilations serve every call."""
    n = len(world)
    uv, z = world_to_pixels(padded_points(world), seq.poses[frame].astype(np.float32), seq.calib.left_projection.astype(np.float32))
    return np.asarray(uv, np.float64)[:n], np.asarray(z, np.float64)[:n]


def position_covariances(seq, frames: list[int], centres: np.ndarray, model="stereo") -> np.ndarray:
    """Position covariances (n, 3, 3) of world centres seen at frames under a depth model (a `core.depth_model`
    model, or its name; stereo by default), one batched call."""
    n = len(frames)
    if n == 0:
        return np.zeros((0, 3, 3))
    model = depth_model(model) if isinstance(model, str) else model
    # a streaming tracker's frame has a few centres: a small shape for those, the pairs' buckets for the rest
    padded = SMALL_BATCH if n <= SMALL_BATCH else bucket(n, CENTRE_BUCKET)
    c = np.zeros((padded, 3))
    c[:, 2] = 10.0  # harmless padding in front of the camera
    poses = np.tile(np.eye(4), (padded, 1, 1))
    c[:n], poses[:n] = centres, seq.poses[np.asarray(frames, int)]
    return np.asarray(point_covariances(model, c, seq.calib.left_projection, seq.calib.right_projection, poses))[:n]


@jax.jit
def _boxes_in_image(centres, headings, dims, T_world_cam, P):
    corners = box_corners(centres, headings, dims)
    uv, z = world_to_pixels(corners, T_world_cam, P)
    R, t = T_world_cam[..., :3, :3], T_world_cam[..., :3, 3]
    middle = jax.numpy.einsum("...ji,...j->...i", R, centres - t)
    return uv, z, middle, heading_to_rotation_y(headings, T_world_cam)


def project_boxes(seq, frames, centres: np.ndarray, headings: np.ndarray, dims: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The 3D boxes ``(centres (n, 3) world middles, headings (n,) bird's-eye, dims (n, 3) h, w, l)``, each seen at
    its frame: ``(uv (n, 8, 2), z (n, 8))`` of their corners in the left image, and their middles ``(n, 3)`` and
    ``rotation_y`` ``(n,)`` in the camera frame; one core call, padded to a power of two (at least `BOX_BATCH`)."""
    n = len(frames)
    size = bucket(max(n, 1), BOX_BATCH)
    c = np.zeros((size, 3), np.float32)
    c[:, 2] = 10.0
    h = np.zeros(size, np.float32)
    d = np.ones((size, 3), np.float32)
    poses = np.tile(np.eye(4, dtype=np.float32), (size, 1, 1))
    c[:n], h[:n], d[:n], poses[:n] = centres, headings, dims, seq.poses[np.asarray(frames, int)]
    uv, z, middle, rotation_y = _boxes_in_image(c, h, d, poses, seq.calib.left_projection.astype(np.float32))
    return tuple(np.asarray(a, np.float64)[:n] for a in (uv, z, middle, rotation_y))


def box_iou(a, b) -> float:
    """IoU of two 2D boxes ``(x1, y1, x2, y2)`` (0 where either is None)."""
    if a is None or b is None:
        return 0.0
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    if w <= 0 or h <= 0:
        return 0.0
    inter = w * h
    return float(inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter))


@dataclass(frozen=True, eq=False)
class Reconstruction:
    """An end (its fused points, in its reference frame) and its prediction away from its tracklet."""

    end: EndMotion
    track: tuple[np.ndarray, np.ndarray, np.ndarray] | None  # predicted centres, turns and covariances (`MergeResult.extrapolations`)

    @staticmethod
    def of(merge, tracklet_id: int, side: str) -> "Reconstruction | None":
        """The reconstruction of a tracklet's ``"end"`` or ``"start"`` (None where merging has none)."""
        ends = merge.ends.get(tracklet_id)
        end = None if ends is None else getattr(ends, side)
        return None if end is None else Reconstruction(end, merge.extrapolations.get((tracklet_id, side)))


def gap_frames(earlier_end: int, later_start: int, frames: range | None = None) -> range:
    """The frames strictly between two merged tracklets' ``earlier_end`` and ``later_start``: all of them, or
    those of ``frames`` (the online mode fills only the frames it has not reported yet)."""
    if frames is None:
        return range(earlier_end + 1, later_start)
    return range(max(frames.start, earlier_end + 1), min(frames.stop, later_start))


def predicted_centre(rec: Reconstruction, k: int) -> np.ndarray:
    """The world centre ``k`` steps away from the end (the end's own where nothing is predicted: stationary)."""
    if rec.track is not None and k < len(rec.track[0]):
        bev = rec.track[0][k]
    else:
        bev = rec.end.centre
    return np.array([bev[0], rec.end.height, bev[1]])


def predicted_covariance(rec: Reconstruction, k: int) -> tuple[np.ndarray, bool]:
    """The motion model's covariance of the centre k steps away from the end, and whether it
    comes from an extrapolated motion (else the end's own covariance: a stationary fall-back)."""
    if rec.track is not None and k < len(rec.track[2]):
        return rec.track[2][k], True
    return rec.end.covariance, False


def predicted_turn(rec: Reconstruction, k: int) -> float:
    """The object's turn ``k`` steps away from the end (0 where nothing is predicted)."""
    if rec.track is not None and k < len(rec.track[1]):
        return float(rec.track[1][k])
    return 0.0
