"""Stage 3: dynamic 3D object fusion (MOTSFusion paper, Sec. III "Dynamic 3D Object Fusion"; docs/tracking.md).

For every tracklet and every pair of consecutive frames in it:
correspondences from the optical flow inside the two masks, world points
from depth and camera pose, at most 200 sampled, the Local Outlier Factor
filter, then ONE batched call of `core.fit_se2` for all pairs of the
sequence.  Per pair the bird's-eye motion, its residual and covariance are
kept; per frame the object centre (median of the filtered points) and its
stereo position covariance.  Composing the motions maps every frame's points
into one object-centric reconstruction (the paper's Fig. 2).

The host side only gathers: correspondences are found with NumPy on pixel
index sets; the LOF filter runs in fixed-size chunks of pairs (so it compiles
once), each scored on a worker thread as soon as it is full while the host
gathers the next pairs; the pairs are padded to a power of two (`core.bucket`) so a few
compiled fits serve sequences of every length.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from itertools import groupby

import jax
import numpy as np

from ..core import FitConfig, Se2Fit, bucket, cumulative_poses, fit_se2, lof_inlier_mask, pixels_to_world, transfer
from ..core.depth_model import depth_model, point_covariances, residual_information
from ..host.progress import Progress, steps
from ..host.rle import rle_pixels
from ..host.sequence import Depth, Sequence
from .config import FusionConfig
from .tracklets import Tracklet, TrackletBuilder, flow_targets

PAIR_BUCKET = 256  # pairs are padded to a power of two, at least this: a few compilations serve every sequence
SMALL_BATCH = 32  # `position_covariances` of at most this many centres (one frame's) is one small compiled call
LOF_CHUNK = 64  # pairs scored by LOF per call (memory: chunk x points^2)


@dataclass(eq=False)
class TrackletMotion:
    """The fused 3D motion of one tracklet (world frame; pair i links frames[i] and frames[i+1])."""

    tracklet_id: int
    frames: list[int]
    xi: np.ndarray  # (pairs, 3) se(2) motion from frame i to i+1, bird's-eye (x, z)
    rms: np.ndarray  # (pairs,) metres
    residual_norm: np.ndarray  # (pairs,) released code's residual measure
    reduced_chi2: np.ndarray  # (pairs,) the fit's objective per degree of freedom (whitened: about 1 for a rigid fit)
    num_points: np.ndarray  # (pairs,)
    covariance: np.ndarray  # (pairs, 3, 3)
    valid: np.ndarray  # (pairs,) bool: a fit with at least 3 points
    centres: np.ndarray  # (frames, 3) median of the filtered points, world; NaN where none
    centre_covariance: np.ndarray  # (frames, 3, 3) stereo position covariance at the centre
    points: list[np.ndarray]  # per frame, the filtered world points (k, 3)
    cumulative: np.ndarray  # (frames, 3) `core.cumulative_poses`: (x, z, theta) of the motions composed from frame 0 on
    #: measured by 3D boxes (`boxes`): each centre is one box's middle and its covariance the box model's, not
    #: a median of depth points (so merging neither shrinks it by their number nor adds a partial view's noise)
    from_boxes: bool = False

    def moved_into(self, target: int, sources: list[int], points: list[np.ndarray] | None = None) -> list[np.ndarray]:
        """Points of frame indices ``sources`` (their fused points unless ``points`` are given) moved into
        frame index ``target`` by the composed motions (`moved_into_many` of this one request)."""
        return moved_into_many([(self, target, sources, points)])[0]

    def near_sources(self, index: int, inward: int, count: int, trusted: np.ndarray) -> list[int]:
        """Up to ``count`` frame indices from ``index`` going ``inward`` (+1 or -1), ``index`` first,
        stopping at the first untrusted pair: the frames whose points an end is fused from."""
        sources = [index]
        i = index
        while len(sources) < count:
            nxt = i + inward
            if nxt < 0 or nxt >= len(self.frames) or not trusted[min(i, nxt)]:
                break
            sources.append(nxt)
            i = nxt
        return sources

    def object_centric_points(self, reference: int = 0) -> list[np.ndarray]:
        """Every frame's points moved into frame ``frames[reference]`` by the composed motions."""
        return self.moved_into(reference, list(range(len(self.frames))))


POINT_BUCKET = 1024  # points of one core call are padded to a power of two, at least this
POSE_BUCKET = 16  # the poses of `world_points_of`'s frames are padded to a power of two, at least this
WORLD_CALL_POINTS = (4096, 32768)  # `world_points_of` makes one call of the first size, or calls of the second (the last padded)
WORLD_BATCH_POINTS = 16384  # `iter_pair_points` back-projects the pairs of consecutive frames together, about this many points a call


def padded_points(points: np.ndarray, size: int | None = None) -> np.ndarray:
    """``(k, d)`` points as float32 rows of an array of ``size`` rows (by default the power-of-two bucket
    of k, at least `POINT_BUCKET`, so a few compilations serve every call), zeros after them."""
    out = np.zeros((bucket(len(points), POINT_BUCKET) if size is None else size, points.shape[1]), np.float32)
    out[: len(points)] = points
    return out


def moved_into_many(requests: list[tuple["TrackletMotion", int, list[int], list[np.ndarray] | None]]) -> list[list[np.ndarray]]:
    """`TrackletMotion.moved_into` of many ``(motion, target, sources, points)`` requests in one
    `core.transfer` call: every point carries the pose of its source frame and of its target."""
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


def world_points_of(seq: Sequence, frames: list[int], pixels: list[np.ndarray], depths: dict | None = None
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


def world_points(seq: Sequence, t: int, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points of column-major pixels of frame t, and which had a valid depth (`world_points_of`)."""
    return world_points_of(seq, [t], [pixels])[0]


class _FrameCache:
    """What `pair_points` reads of a frame, kept for the last few frames (pairs are visited in frame order);
    ``kept`` holds the depth maps read since `release` (the frames whose points are not back-projected yet)."""

    def __init__(self, seq: Sequence, size: int = 3):
        self.seq, self.size, self.has_depth, self.depths, self.kept = seq, size, {}, {}, {}

    def depth(self, t: int) -> Depth | None:
        """Frame t's depth map (None without one), kept until `release`."""
        self._read(t)
        return self.depths[t]

    def depth_mask(self, t: int) -> np.ndarray:
        """Which pixels of frame t have a depth, flat in column-major order (the masks' pixel order)."""
        self._read(t)
        return self.has_depth[t]

    def _read(self, t: int) -> None:
        if t not in self.has_depth:
            if len(self.has_depth) >= self.size:
                oldest = min(self.has_depth)
                del self.has_depth[oldest], self.depths[oldest]
            depth = self.depths[t] = self.seq.depth(t)
            h, w = self.seq.image_size
            self.has_depth[t] = (np.zeros(h * w, bool) if depth is None
                                 else depth.measured().ravel(order="F"))
        self.kept[t] = self.depths[t]

    def release(self) -> dict:
        """The depth maps kept since the last release (frame -> `Depth` or None), forgotten here."""
        kept, self.kept = self.kept, {}
        return kept


def correspondences(seq: Sequence, t: int, mask_t: str | np.ndarray, mask_u: str | np.ndarray,
                    stamp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel pairs (at t, at t+1) linked by the flow inside both masks, column-major indices.

    The pixels of the mask at t+1 whose backward-flow predecessor lies in the
    mask at t; without backward flow, the pixels of the mask at t whose
    forward-flow successor lies in the mask at t+1.  A mask is an RLE string
    or its decoded pixels (`rle_pixels`).
    """
    h, w = seq.image_size
    px_t, px_u = (rle_pixels(m) if isinstance(m, str) else m for m in (mask_t, mask_u))
    backward = seq.flow_backward(t + 1)
    if backward is not None:
        source, target_mask, flow = px_u, px_t, backward
    else:
        flow = seq.flow_forward(t)
        if flow is None:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        source, target_mask = px_t, px_u
    target, ok = flow_targets(source, flow, h, w, require_valid=True)
    stamp[target_mask] = True
    ok[ok] = stamp[target[ok]]
    stamp[target_mask] = False
    if backward is not None:
        return target[ok], source[ok]
    return source[ok], target[ok]


def pair_points(seq: Sequence, tracklets: list[Tracklet], config: FusionConfig) -> list[tuple[Tracklet, int, np.ndarray, np.ndarray]]:
    """Every frame pair of every tracklet: ``(tracklet, pair index, world points at t, at t+1)``; see `iter_pair_points`."""
    return list(iter_pair_points(seq, tracklets, config))


def pair_groups(tracklets: list[Tracklet], singles: bool = False) -> Iterator[tuple[int, list]]:
    """The tracklets' frame pairs grouped by their first frame, in frame order: ``(t, entries)``, each
    entry ``(t, tracklet id, tracklet, pair index)`` in order of tracklet id; with ``singles`` also each
    one-frame tracklet, at its frame, with pair index None."""
    todo = []
    for tr in tracklets:
        if len(tr.frames) == 1 and singles:
            todo.append((tr.start, tr.id, tr, None))
        for i in range(len(tr.frames) - 1):
            t, u = tr.frames[i], tr.frames[i + 1]
            if u != t + 1:
                raise ValueError(f"tracklet {tr.id} skips from frame {t} to {u}: stage-1 tracklets are contiguous")
            todo.append((t, tr.id, tr, i))
    todo.sort(key=lambda e: (e[0], e[1]))
    for t, group in groupby(todo, key=lambda e: e[0]):
        yield t, list(group)


def iter_pair_points(seq: Sequence, tracklets: list[Tracklet] | None, config: FusionConfig, singles: dict | None = None, *,
                     groups: Iterable[tuple[int, list]] | None = None, frames: "_FrameCache | None" = None
                     ) -> Iterator[tuple[Tracklet, int, np.ndarray, np.ndarray]]:
    """Every frame pair of every tracklet, one at a time: ``(tracklet, pair index, world points at t, at t+1)``.

    The correspondences of `correspondences` whose pixels have a depth in both
    frames, at most ``max_points`` of them sampled (seeded per tracklet and frame).
    Visited frame by frame, so each frame's inputs are decoded once; the pairs of consecutive frames
    are back-projected together (one `world_points_of` call per about `WORLD_BATCH_POINTS` points).
    ``singles``, a dict, receives the points of every one-frame tracklet (`sampled_frame_points`) in
    the same pass, back-projected in the same calls as the pairs.  ``groups`` gives the pairs as
    `pair_groups` does, instead of ``tracklets`` (`fuse_with_tracklets` hands them over while stage 1
    runs; `stream` adds its new tracklets as one-frame entries); ``frames``, a `_FrameCache` of ``seq`` kept
    by a caller that visits the frames over several calls (`stream`), holds what was read of them.
    """
    h, w = seq.image_size
    stamp = np.zeros(h * w, bool)
    m = config.max_points
    if groups is None:
        groups = pair_groups(tracklets, singles is not None)
    frames = _FrameCache(seq) if frames is None else frames
    found: list = []  # pairs gathered but not yet back-projected: (tracklet, pair index, frame, pixels at t, at t+1)
    alone: list = []  # the same for one-frame tracklets: (tracklet id, frame, sampled pixels)
    waiting = 0  # their points

    def world_pairs():
        # the gathered points in one core call: every pair's t side, then every t+1 side, then the one-frame tracklets'
        n = len(found)
        world = world_points_of(seq, [f[2] for f in found] + [f[2] + 1 for f in found] + [a[1] for a in alone],
                                [f[3] for f in found] + [f[4] for f in found] + [a[2] for a in alone], frames.release())
        if alone:
            singles.update((tid, pts) for (tid, _, _), (pts, _) in zip(alone, world[2 * n:]))
        return [(tr, i, pa, pb) for (tr, i, _, _, _), (pa, _), (pb, _) in zip(found, world[:n], world[n:2 * n])]

    for t, group in groups:
        u = t + 1
        ones = [tr for _, _, tr, i in group if i is None]
        if ones:
            chosen = sampled_pixels(seq, [(t, tr.id, rle_pixels(tr.masks[0])) for tr in ones], m, config.seed, {t: frames.depth(t)})
            alone += [(tr.id, t, px) for tr, px in zip(ones, chosen)]
            waiting += sum(len(px) for px in chosen)
        for _, _, tr, i in group:
            if i is None:
                continue
            # (`rle_pixels` keeps the last masks' pixels: the t side was the previous pair's t+1 side)
            px_t, px_u = rle_pixels(tr.masks[i]), rle_pixels(tr.masks[i + 1])
            a, b = correspondences(seq, t, px_t, px_u, stamp)
            keep = np.flatnonzero(frames.depth_mask(t)[a] & frames.depth_mask(u)[b])
            if keep.size > m:
                rng = np.random.default_rng([config.seed, tr.id, t])
                keep = np.sort(rng.choice(keep, size=m, replace=False))
            found.append((tr, i, t, a[keep], b[keep]))
            waiting += 2 * keep.size
        if waiting >= WORLD_BATCH_POINTS:
            yield from world_pairs()
            found, alone, waiting = [], [], 0
    if found or alone:
        yield from world_pairs()


def pad_point_sets(point_pairs: list[tuple[np.ndarray, np.ndarray]], rows: int, max_points: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Corresponding (k, 3) point sets in float32 arrays of ``rows`` sets and ``max_points`` points: ``(src, dst, valid)``."""
    src = np.zeros((rows, max_points, 3), np.float32)
    dst = np.zeros((rows, max_points, 3), np.float32)
    valid = np.zeros((rows, max_points), bool)
    for k, (pa, pb) in enumerate(point_pairs):
        src[k, : len(pa)], dst[k, : len(pb)], valid[k, : len(pa)] = pa, pb, True
    return src, dst, valid


class _LofChunks:
    """The LOF filter over point sets that arrive one by one, in chunks of `LOF_CHUNK` sets.

    A full chunk is scored on a worker thread while the caller gathers the
    next pairs (XLA and NumPy's sort release the GIL).  Only the sets with
    more than ``lof.min_points`` correspondences are scored (the others keep
    all); each set's result depends on that set alone, not on its chunk.
    """

    def __init__(self, config: FusionConfig, worker: ThreadPoolExecutor, chunk: int = LOF_CHUNK):
        self.config, self.worker, self.chunk, self.waiting, self.running = config, worker, chunk, [], []

    def add(self, row: int, points_t: np.ndarray, points_u: np.ndarray) -> None:
        if len(points_t) > self.config.lof.min_points:
            self.waiting.append((row, points_t, points_u))
            if len(self.waiting) == self.chunk:
                self._dispatch()

    def _dispatch(self) -> None:
        c = self.config
        src, dst, valid = pad_point_sets([(a, b) for _, a, b in self.waiting], self.chunk, c.max_points)  # one compilation
        job = self.worker.submit(lambda: np.asarray(lof_inlier_mask(src, dst, valid, **c.lof.keywords())))
        self.running.append(([row for row, _, _ in self.waiting], job))
        self.waiting = []

    def apply(self, inliers: np.ndarray) -> None:
        """Write every scored set's inliers into ``inliers`` (rows as added)."""
        if self.waiting:
            self._dispatch()
        for rows, job in self.running:
            inliers[rows] = job.result()[: len(rows)]
        self.running = []


def _gather_and_filter(pairs: Iterable, config: FusionConfig, lof_chunk: int = LOF_CHUNK, pair_bucket: int = PAIR_BUCKET
                       ) -> tuple[list, np.ndarray, np.ndarray, np.ndarray]:
    """``(pairs, src, dst, inliers)``: the pairs as a list, padded as `padded_pairs` says, LOF-filtered as they come
    (in chunks of ``lof_chunk`` sets; the pairs padded to a power of two, at least ``pair_bucket``).  A set's
    inliers and a pair's fit do not depend on the chunk or the padding around them (`stream` relies on it)."""
    with ThreadPoolExecutor(1, thread_name_prefix="lof") as worker:
        chunks = _LofChunks(config, worker, lof_chunk)
        kept = []
        for pair in pairs:
            chunks.add(len(kept), pair[2], pair[3])
            kept.append(pair)
        padded = bucket(len(kept), pair_bucket)
        src, dst, valid = pad_point_sets([(pa, pb) for _, _, pa, pb in kept], padded, config.max_points)
        inliers = valid.copy()
        chunks.apply(inliers)
    return kept, src, dst, inliers


def padded_pairs(pairs, config: FusionConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pairs' points padded for the batched calls, and which of them the LOF filter kept: ``(src, dst, inliers)``.

    Padded to `core.bucket` pairs (at least `PAIR_BUCKET`) and ``max_points`` points; the
    filter scores only the sets with more than ``lof.min_points``
    correspondences (the others keep all), in chunks of `LOF_CHUNK`.
    """
    return _gather_and_filter(pairs, config)[1:]


#: ``fit(src, dst, valid, information, config) -> core.Se2Fit`` (``config`` a `core.FitConfig`): how `fuse`
#: fits the pairs' motions.
PairFit = Callable[[np.ndarray, np.ndarray, np.ndarray, "np.ndarray | None", FitConfig], Se2Fit]


def batched_fit(src, dst, valid, information=None, config: FitConfig | None = None) -> Se2Fit:
    """Every pair in one `core.fit_se2` call (the tracker's fit), its fields as host arrays."""
    fit = fit_se2(src, dst, valid, information=information, **(config or FitConfig()).keywords())
    return jax.tree_util.tree_map(np.asarray, fit)


def fuse(seq: Sequence, tracklets: list[Tracklet], config: FusionConfig | None = None, *,
         fit: PairFit = batched_fit, progress: Progress = False) -> dict[int, TrackletMotion]:
    """Stage 3 for every tracklet of a sequence; one batched fit for all its frame pairs.

    ``fit`` replaces the batched fit (`benchmarks/baseline.py` passes the
    released per-pair scipy loop, the baseline it is measured against); it gets
    the padded pairs (padding has no valid points) and its fields are cut back
    to the real ones.  ``progress`` (`host.progress.steps`) follows the frame pairs
    as their points are gathered.
    """
    config = config or FusionConfig()
    singles: dict[int, np.ndarray] = {}  # one-frame tracklets' points, read in the same frame-ordered pass
    pairs_iter = steps(iter_pair_points(seq, tracklets, config, singles), desc=f"fusion {seq.name}", unit="pair", progress=progress,
                       total=sum(max(len(tr.frames) - 1, 0) for tr in tracklets), leave=False)
    return _fit_and_fuse(seq, tracklets, _gather_and_filter(pairs_iter, config), singles, config, fit)


def fuse_with_tracklets(seq: Sequence, tracklet_config=None, config: FusionConfig | None = None, *,
                        fit: PairFit = batched_fit, progress: Progress = False
                        ) -> tuple[list[Tracklet], dict[int, TrackletMotion], float, float]:
    """Stages 1 and 3 frame by frame together: ``(tracklets, motions, stage-1 seconds, fusion seconds)``.

    The same tracklets as `tracklets.build_tracklets` and the same motions as `fuse`, to the bit
    (tested). A frame pair's points are gathered right after stage 1 has associated its second
    frame, so fusion reads that frame's depth map while stage 1's read of it is still held (a
    sequence keeps a few decoded frames), not decoded a second time after stage 1 has gone through
    the whole sequence. The two stages' seconds are told apart by timing stage 1's steps.
    """
    config = config or FusionConfig()
    builder = TrackletBuilder(seq, tracklet_config)
    stage1 = 0.0
    start = time.perf_counter()

    def groups() -> Iterator[tuple[int, list]]:
        nonlocal stage1
        previous: list[Tracklet] = []
        for u in steps(range(seq.num_frames), desc=f"2D tracklets + fusion {seq.name}", unit="frame", progress=progress):
            clock = time.perf_counter()
            builder.step(u)
            stage1 += time.perf_counter() - clock
            if u > 0:  # every pair starting at u - 1, and every one-frame tracklet of u - 1, is known now
                yield u - 1, _entries(previous, u - 1)
            previous = builder.active
        if previous:
            yield seq.num_frames - 1, _entries(previous, seq.num_frames - 1)

    singles: dict[int, np.ndarray] = {}
    gathered = _gather_and_filter(iter_pair_points(seq, None, config, singles, groups=groups()), config)
    clock = time.perf_counter()
    tracklets = builder.finish()
    stage1 += time.perf_counter() - clock
    motions = _fit_and_fuse(seq, tracklets, gathered, singles, config, fit)
    return tracklets, motions, stage1, time.perf_counter() - start - stage1


def _entries(active: list[Tracklet], t: int) -> list:
    """`pair_groups`' entries of frame t from the tracklets active at t, once frame t + 1 is associated:
    a pair for each that went on to t + 1, a one-frame tracklet for each that started and ended at t."""
    out = []
    for tr in sorted(active, key=lambda tr: tr.id):
        if tr.frames[-1] == t + 1:
            out.append((t, tr.id, tr, len(tr.frames) - 2))
        elif len(tr.frames) == 1:
            out.append((t, tr.id, tr, None))
    return out


def _fit_and_fuse(seq: Sequence, tracklets: list[Tracklet], gathered, singles: dict, config: FusionConfig,
                  fit: PairFit | Se2Fit | None, covariances: Callable[[dict[int, TrackletMotion]], None] | None = None
                  ) -> dict[int, TrackletMotion]:
    """`fuse` after the pairs are gathered and filtered (`_gather_and_filter`): the fit, and every tracklet's motion.

    ``fit`` fits the pairs, or is their fits already made (an `Se2Fit` padded like the pairs; None where there
    are no pairs).  ``covariances`` fills the motions' centre covariances (default: the depth model's at each centre)."""
    pairs, src, dst, inliers = gathered
    n_pairs = len(pairs)
    padded = len(src)
    by_tracklet: dict[int, list[int]] = {}  # tracklet id -> its pairs' rows, in frame order
    for k, (tr, i, _, _) in enumerate(pairs):
        by_tracklet.setdefault(tr.id, []).append(k)
    if n_pairs:  # (one-frame tracklets alone have nothing to fit: the streaming tracker's frames often end only those)
        if not isinstance(fit, Se2Fit):
            info = point_information(seq, pairs, src, dst, inliers, config)
            # the padded pairs (a power-of-two bucket: a few compilations serve every sequence; padding has no valid points)
            fit = fit(src, dst, inliers, info, config.fit)
        fit = jax.tree_util.tree_map(lambda v: np.asarray(v)[:n_pairs], fit)
        cumulative = _cumulative(list(by_tracklet.values()), fit.xi, padded)
    out = {}
    for tr in tracklets:
        ks = by_tracklet.get(tr.id, [])
        frame_points = []
        for j, t in enumerate(tr.frames):
            if ks:
                # the t+1 side of the pair ending here; the first frame uses its pair's t side
                k, side = (ks[j - 1], dst) if j > 0 else (ks[0], src)
                pts = side[k][inliers[k]].astype(np.float64)
            else:
                pts = singles[tr.id]
            frame_points.append(pts)
        centres = np.array([np.median(p, axis=0) if len(p) else np.full(3, np.nan) for p in frame_points]).reshape(-1, 3)
        pick = lambda name, shape: getattr(fit, name)[ks] if ks else np.zeros(shape)
        out[tr.id] = TrackletMotion(
            tr.id, list(tr.frames), pick("xi", (0, 3)), pick("rms", (0,)), pick("residual_norm", (0,)), pick("reduced_chi2", (0,)),
            pick("num_points", (0,)).astype(int), pick("covariance", (0, 3, 3)), pick("valid", (0,)).astype(bool),
            centres, np.full((len(tr.frames), 3, 3), np.nan), frame_points,
            np.concatenate([np.zeros((1, 3)), cumulative[ks]]) if ks else np.zeros((len(tr.frames), 3)),
        )
    if covariances is None:
        _centre_covariances(seq, out.values(), config.depth_model)
    else:
        covariances(out)
    return out


def _cumulative(runs: list[list[int]], xi: np.ndarray, padded: int) -> np.ndarray:
    """Every pair's motion composed along its tracklet (`core.cumulative_poses`), one call for all
    tracklets; ``runs`` lists each tracklet's pair rows in frame order.  Indexed like ``xi``."""
    order = np.array([k for run in runs for k in run], int)
    n = len(order)
    steps = np.zeros((padded, 3), np.float32)
    steps[:n] = xi[order]
    first = np.ones(padded, bool)
    first[:n] = False
    first[np.cumsum([0] + [len(run) for run in runs[:-1]])] = True
    out = np.zeros((len(xi), 3))
    out[order] = np.asarray(cumulative_poses(steps, first), np.float64)[:n]
    return out


def point_information(seq: Sequence, pairs, src: np.ndarray, dst: np.ndarray, inliers: np.ndarray,
                      config: FusionConfig) -> np.ndarray | None:
    """Per-point 2x2 information matrices of the bird's-eye residuals (padded like ``src``), or None.

    A residual ``T(src_i) - dst_i`` carries the depth uncertainty of both of
    its points: the inverse of the (x, z) block of their two world-frame
    position covariances under ``config.depth_model`` (frames t and t+1;
    stereo by default, `core.depth_model`) plus ``point_noise^2`` on
    each axis for the flow and mask error.  The rotation of the source
    covariance by the motion is left out: frame-to-frame turns are a few
    hundredths of a radian.  The identity at points the fit does not use.
    """
    if config.point_weighting == "none":
        return None
    padded = len(src)
    poses = np.tile(np.eye(4), (2, padded, 1, 1))
    for k, (tr, i, _, _) in enumerate(pairs):
        poses[0, k], poses[1, k] = seq.poses[tr.frames[i]], seq.poses[tr.frames[i] + 1]
    # unused entries sit 10 m in front of their camera, so every covariance is finite
    ahead = poses[:, :, None, :3, 2] * 10.0 + poses[:, :, None, :3, 3]
    points = np.where(inliers[None, :, :, None], np.stack([src, dst]), ahead).astype(np.float32)
    info = np.array(residual_information(depth_model(config.depth_model), points, seq.calib.left_projection.astype(np.float32),
                                         seq.calib.right_projection.astype(np.float32), poses.astype(np.float32),
                                         np.float32(config.point_noise)))
    info[~inliers] = np.eye(2)
    return info.astype(np.float32)


def position_covariances(seq: Sequence, frames: list[int], centres: np.ndarray, model: str = "stereo") -> np.ndarray:
    """Position covariances (n, 3, 3) of world centres seen at frames under a depth model
    (`core.depth_model`, stereo by default), one batched call."""
    n = len(frames)
    if n == 0:
        return np.zeros((0, 3, 3))
    # a streaming tracker's frame has a few centres: a small shape for those, the pairs' buckets for the rest
    padded = SMALL_BATCH if n <= SMALL_BATCH else bucket(n, PAIR_BUCKET)
    c = np.zeros((padded, 3))
    c[:, 2] = 10.0  # harmless padding in front of the camera
    poses = np.tile(np.eye(4), (padded, 1, 1))
    c[:n], poses[:n] = centres, seq.poses[np.asarray(frames, int)]
    return np.asarray(point_covariances(depth_model(model), c, seq.calib.left_projection, seq.calib.right_projection, poses))[:n]


def _centre_covariances(seq: Sequence, motions, model: str, also: list[tuple[int, np.ndarray]] = ()) -> np.ndarray:
    """Fill every motion's centre covariances (the depth model's) with one batched call; the same call gives
    the covariances of ``also``'s ``(frame, centre)`` pairs, returned (``(len(also), 3, 3)``)."""
    entries = [(mo, j) for mo in motions for j in range(len(mo.frames)) if np.all(np.isfinite(mo.centres[j]))]
    frames = [mo.frames[j] for mo, j in entries] + [t for t, _ in also]
    cov = position_covariances(seq, frames, np.array([mo.centres[j] for mo, j in entries] + [c for _, c in also]).reshape(-1, 3), model)
    for k, (mo, j) in enumerate(entries):
        mo.centre_covariance[j] = cov[k]
    return cov[len(entries):]


def first_frame_centres(seq: Sequence, tracklets: list[Tracklet], config: FusionConfig | None = None) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Each tracklet's centre, covariance and points from its first frame alone (what an online tracker knows then)."""
    config = config or FusionConfig()
    if not tracklets:
        return {}
    found = {}
    points = sampled_frame_points(seq, [(tr.start, tr.id, rle_pixels(tr.masks[0])) for tr in tracklets], config.max_points,
                                  config.seed)
    for tr, pts in zip(tracklets, points):
        if len(pts):
            found[tr.id] = (np.median(pts, axis=0), pts)
    ids = list(found)
    start = {tr.id: tr.start for tr in tracklets}
    cov = position_covariances(seq, [start[i] for i in ids], np.array([found[i][0] for i in ids]).reshape(-1, 3), config.depth_model)
    return {i: (found[i][0], cov[k], found[i][1]) for k, i in enumerate(ids)}


def sampled_frame_points(seq: Sequence, requests: list[tuple[int, int, np.ndarray]], m: int, seed: int,
                         depths: dict | None = None) -> list[np.ndarray]:
    """World points of ``(frame, tracklet id, column-major pixels)`` requests, each at most m of its pixels
    with a depth, sampled (seeded per tracklet and frame) before they are back-projected, in one
    `world_points_of` call; ``depths`` holds depth maps the caller has read."""
    if not requests:
        return []
    maps = dict(depths or {})
    chosen = sampled_pixels(seq, requests, m, seed, maps)
    return [pts for pts, _ in world_points_of(seq, [r[0] for r in requests], chosen, maps)]


def sampled_pixels(seq: Sequence, requests: list[tuple[int, int, np.ndarray]], m: int, seed: int, maps: dict) -> list[np.ndarray]:
    """The pixels `sampled_frame_points` back-projects for each request; ``maps`` (frame -> `Depth`) holds
    the depth maps read so far and receives those read here."""
    h, w = seq.image_size
    chosen = []
    for t, track, pixels in requests:
        if t not in maps:
            maps[t] = seq.depth(t)
        d = maps[t]
        if d is None:
            chosen.append(pixels[:0])
            continue
        cols, rows = np.divmod(pixels, h)
        z, valid = d.at(rows * w + cols)
        ok = valid & (z.astype(np.float32, copy=False) > 0)  # as `world_points_of` judges
        valid = pixels[ok]
        if len(valid) > m:
            valid = valid[np.sort(np.random.default_rng([seed, track, t]).choice(len(valid), size=m, replace=False))]
        chosen.append(valid)
    return chosen
