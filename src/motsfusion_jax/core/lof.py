"""Local Outlier Factor on padded point sets, batched over sets.

Definitions (MOTSFusion Sec. III, after Breunig et al. 2000), with N_k(p) the
k nearest neighbours of p (p itself excluded) and d_k(q) the distance from q to
its k-th nearest neighbour:

    rd_k(p, q) = max(d_k(q), d(p, q))
    lrd_k(p)   = 1 / mean_{q in N_k(p)} rd_k(p, q)
    LOF_k(p)   = mean_{q in N_k(p)} lrd_k(q) / lrd_k(p)

As in scikit-learn, a set of n points uses k_eff = min(k, n - 1) neighbours
and 1e-10 is added to the mean reachability distance, so duplicated points
give a finite score.  The scores match ``sklearn.neighbors.LocalOutlierFactor``
(``-negative_outlier_factor_``) on the same points.
"""

from __future__ import annotations

import os
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .checks import bool_array, finite_rows, real_array
from .settings import LOF_MIN_INLIERS, LOF_MIN_POINTS, LOF_NEIGHBOURS


_REACH_EPS = 1e-10  # scikit-learn's guard against a zero mean reachability
_LANES = 16  # `_sum_in_order`

#: How every point's k nearest neighbours are found: ``"top_k"`` (XLA's
#: ``lax.top_k``, everything on the device), ``"host"`` (NumPy's SIMD sort on
#: the host through ``jax.pure_callback``, split over threads: faster on a
#: CPU, a round trip from a GPU), or ``"auto"`` (host where the points live
#: on a CPU, top_k on any other device).  Both give the same neighbours in
#: the same order (nearest first, ties to the lower index).
#:
#: Under differentiation the neighbour sets are constants (which points are
#: neighbours does not change for an infinitesimal move); the scores are
#: differentiated through the distances to those neighbours.
Selection = Literal["auto", "host", "top_k"]

#: Host threads for the neighbour search (NumPy's sort releases the GIL).
HOST_THREADS = max(1, min(8, os.cpu_count() or 1))
_HOST_MIN_ROWS = 4096  # below this, one thread
_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()


def _search_pool() -> ThreadPoolExecutor:
    """The host search's threads, started on first use (by whichever thread calls first)."""
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(HOST_THREADS, thread_name_prefix="lof-search")
        return _pool


def local_outlier_factor(
    points: Float[Array, "*sets points dim"],
    valid: Bool[Array, "*sets points"] | None = None,
    *,
    k: int = LOF_NEIGHBOURS,
    selection: Selection = "auto",
) -> Float[Array, "*sets points"]:
    """LOF score of every point of every padded set (1 = inlier-like, larger = outlier).

    Args:
        points: point sets padded to a common length, any dimension.
        valid: which entries are real points; non-finite points count as
            invalid.  Defaults to all finite points.
        k: number of neighbours (paper: 20).
        selection: how the neighbours are found (see `Selection`).

    Returns:
        The LOF score of each valid point; ``+inf`` for invalid points and for
        every point of a set with fewer than 2 valid points.
    """
    points = real_array("points", points, (None, None))
    if valid is None:
        valid = jnp.ones(points.shape[:-1], bool)
    valid = bool_array("valid", valid, points.shape[:-1])
    if not (isinstance(k, int) and k >= 1):
        raise ValueError(f"k must be a positive integer, got {k!r}")
    k = min(k, max(points.shape[-2] - 1, 1))
    selection = _resolve(selection, points)
    if selection == "host" and not _traced(points, valid):  # see `lof_inlier_mask`
        dist, flat_valid = _set_distances(points, valid)
        return _scores_from_neighbours(*_nearest_host(np.asarray(dist), k=k), flat_valid, k=k, shape=valid.shape)
    return _lof(points, valid, k=k, selection=selection)


def _platform(array) -> str:
    """The platform of the device an array lives on (the default backend for host and traced arrays)."""
    try:
        devices = array.devices()
    except (AttributeError, jax.errors.ConcretizationTypeError):
        return jax.default_backend()
    return next(iter(devices)).platform if devices else jax.default_backend()


def _resolve(selection: Selection, array=None) -> str:
    if selection not in ("auto", "host", "top_k"):
        raise ValueError(f"selection must be 'auto', 'host' or 'top_k', got {selection!r}")
    if selection == "auto":
        return "host" if _platform(array) == "cpu" else "top_k"
    return selection


def _sorted_keys(block: np.ndarray, column: np.ndarray) -> np.ndarray:
    """Each row's entries as 64-bit keys (float32 bits above the column index), sorted."""
    keys = np.empty(block.shape + (2,), np.uint32)
    low, high = (0, 1) if sys.byteorder == "little" else (1, 0)
    keys[..., low] = column
    keys[..., high] = block.view(np.uint32)
    keys = keys.view(np.uint64)[..., 0]
    keys.sort(axis=-1)
    return keys


def _nearest_host(dist: np.ndarray, *, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``(distances, indices)`` of each row's k smallest entries, smallest first, ties to the
    lower index (as ``lax.top_k`` orders them), on the host.

    The entries must be non-negative or ``+inf`` (distances).  In float32
    their bits then order as their values, so a key made of the bits above
    the column index sorts by distance and then by index.  Rows of at most 256
    entries first sort 32-bit keys (the distance's top 24 bits above an 8-bit
    index: half the bytes of a 64-bit key); where that truncation can have
    changed the answer (two of the first k + 1 with equal truncated but
    unequal distances, or a truncated tie of finite distances across the k-th place) the row is
    sorted again with exact 64-bit keys (distance bits above a 32-bit index).
    NumPy's sort of integers is vectorised (AVX-512 / AVX2); the rows are
    split over `HOST_THREADS`.  Other dtypes take a stable argsort.
    """
    dist = np.asarray(dist)
    shape = dist.shape[:-1] + (k,)
    rows = np.ascontiguousarray(dist).reshape(-1, dist.shape[-1])
    m = rows.shape[-1]
    if rows.dtype != np.float32:
        idx = np.argsort(rows, axis=-1, kind="stable")[:, :k]
        return np.take_along_axis(rows, idx, -1).reshape(shape), idx.astype(np.int32).reshape(shape)
    out_d = np.empty((rows.shape[0], k), np.float32)
    out_i = np.empty((rows.shape[0], k), np.int32)
    column = np.arange(m, dtype=np.uint32)

    def exact(lo: int, hi: int, which=slice(None)) -> None:
        head = _sorted_keys(rows[lo:hi][which], column)[:, :k]
        out_i[lo:hi][which] = head & np.uint64(0xFFFFFFFF)
        out_d[lo:hi][which] = (head >> np.uint64(32)).astype(np.uint32).view(np.float32)

    def search(lo: int, hi: int) -> None:
        if m > 256 or k >= m:
            return exact(lo, hi)
        block = rows[lo:hi]
        # in place: a second temporary of this size costs more in fresh pages than the arithmetic does
        keys = block.view(np.uint32) & np.uint32(0xFFFFFF00)
        keys |= column
        keys.sort(axis=-1)
        head = keys[:, : k + 1]
        idx = (head & np.uint32(0xFF)).astype(np.intp)
        values = np.take_along_axis(block, idx, -1)
        same = (head[:, 1:] >> 8) == (head[:, :-1] >> 8)  # equal truncated distances, side by side
        # a truncated tie across the k-th place is settled by the index alone where it is a tie of +inf (the
        # entries of invalid points: no finite float32 truncates to inf's key), as in every row of a padded set
        unsure = (np.any(same[:, : k - 1] & (values[:, 1:k] != values[:, : k - 1]), axis=-1)
                  | (same[:, k - 1] & (values[:, k - 1] != np.inf)))
        out_i[lo:hi], out_d[lo:hi] = idx[:, :k], values[:, :k]
        if unsure.any():
            exact(lo, hi, np.flatnonzero(unsure))

    pieces = HOST_THREADS if rows.shape[0] >= _HOST_MIN_ROWS else 1
    if pieces == 1:
        search(0, rows.shape[0])
    else:
        bounds = np.linspace(0, rows.shape[0], pieces + 1).astype(int)
        list(_search_pool().map(search, bounds[:-1], bounds[1:]))
    return out_d.reshape(shape), out_i.reshape(shape)


def _nearest(dist, k, selection):
    """The indices of every point's k nearest, nearest first, inside a trace.

    They are found on the distances without their derivatives (`_scores`
    gathers the distances themselves from ``dist``, so those carry them).
    """
    fixed = jax.lax.stop_gradient(dist)
    if selection == "top_k":
        return jax.lax.top_k(-fixed, k)[1]
    # XLA's CPU top_k takes several times as long as NumPy's sort on these 200-element rows
    shapes = (jax.ShapeDtypeStruct(dist.shape[:-1] + (k,), dist.dtype), jax.ShapeDtypeStruct(dist.shape[:-1] + (k,), jnp.int32))
    return jax.pure_callback(partial(_nearest_host, k=k), shapes, fixed, vmap_method="expand_dims")[1]


def _squared_distances(points):
    """Squared distances between the points of each set, ``(*sets, m, m)``, one coordinate at a time.

    Summed per coordinate on (sets, m, m) arrays, about 20x faster on a CPU
    than reducing the (sets, m, m, dim) broadcast of differences, in the order
    XLA's CPU reduction of three coordinates adds them (x, z, then y), so the
    distances are the same to the last bit.  ``max(., 0)`` around each square
    (a no-op) keeps XLA from fusing the square and the sum into a fused
    multiply-add, which rounds differently.
    """
    dim = points.shape[-1]
    order = (0, 2, 1) if dim == 3 else range(dim)
    total = None
    for c in order:
        d = points[..., :, None, c] - points[..., None, :, c]
        sq = jnp.maximum(d * d, 0.0)
        total = sq if total is None else total + sq
    return total


def _gather_rows(values, idx):
    """``values[s, idx[s, i, j]]`` for every set s: per-point values of each point's neighbours."""
    sets, m = values.shape
    offset = (jnp.arange(sets, dtype=idx.dtype) * m)[:, None, None]
    return values.reshape(-1)[idx + offset]


def _distances(points, valid):
    """The sets' pairwise distances, ``(sets, m, m)`` (+inf to itself and to invalid points), and
    which points are valid (finite ones only); points ``(sets, m, dim)``."""
    m = points.shape[-2]
    valid = valid & finite_rows(points)
    safe = jnp.where(valid[..., None], points, 0.0)
    sq = _squared_distances(safe)
    pair_ok = valid[..., :, None] & valid[..., None, :] & ~jnp.eye(m, dtype=bool)
    positive = pair_ok & (sq > 0)  # no sqrt at 0: its derivative is infinite (duplicates are at distance 0)
    dist = jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)
    return jnp.where(pair_ok, dist, jnp.inf), valid


def _scores(dist, idx, valid, k):
    """LOF of every point from the distances (`_distances`) and each point's k nearest (``idx``,
    ``(sets, m, k)``, nearest first); the scores are differentiated through ``dist``."""
    return _neighbour_scores(jnp.take_along_axis(dist, idx, axis=-1), idx, valid, k)


def _neighbour_scores(knn_dist, idx, valid, k):
    """`_scores` from each point's distances to its k nearest (``knn_dist``, ``(sets, m, k)``, as the host
    search returns them beside ``idx``): the program then never reads the (sets, m, m) distances again, a
    third of a chunk's time on a CPU."""
    k_eff = jnp.minimum(k, jnp.sum(valid, axis=-1) - 1)  # (sets,)
    rank = jnp.arange(k)
    in_nbhd = rank < k_eff[..., None, None]  # neighbour slots that count

    # k-distance: distance to the k_eff-th neighbour
    kth = jnp.clip(k_eff - 1, 0, k - 1)
    k_distance = jnp.take_along_axis(
        knn_dist, jnp.broadcast_to(kth[..., None, None], knn_dist.shape[:-1] + (1,)), axis=-1
    )[..., 0]
    k_distance = jnp.where(jnp.isfinite(k_distance), k_distance, 0.0)

    nbr_kdist = _gather_rows(k_distance, idx)
    reach = jnp.maximum(nbr_kdist, jnp.where(jnp.isfinite(knn_dist), knn_dist, 0.0))
    count = jnp.maximum(k_eff, 1)[..., None].astype(knn_dist.dtype)
    mean_reach = _sum_in_order(jnp.where(in_nbhd, reach, 0.0)) / count
    lrd = 1.0 / (mean_reach + _REACH_EPS)

    nbr_lrd = _gather_rows(lrd, idx)
    lof = _sum_in_order(jnp.where(in_nbhd, nbr_lrd, 0.0)) / count / lrd
    usable = valid & (k_eff >= 1)[..., None]
    return jnp.where(usable, lof, jnp.inf)


def _sum_in_order(values):
    """The sum over the last axis in one fixed order: 16 lanes, lane j adding entries j, j + 16, ..., then the
    lanes added pairwise, halving (the order XLA's CPU reduction vectorised for AVX-512 takes).  XLA orders a
    reduction by how it fuses it (a reduction of a program's input and one of a gather inside it can round
    differently); a chain of additions it keeps, so the host path's program and the traced one agree."""
    lanes = [values[..., j] for j in range(min(values.shape[-1], _LANES))]
    for j in range(_LANES, values.shape[-1]):
        lanes[j % _LANES] = lanes[j % _LANES] + values[..., j]
    while len(lanes) > 1:
        half = len(lanes) // 2
        lanes = [lanes[i] + lanes[i + half] for i in range(half)] + lanes[2 * half:]
    return lanes[0]


def _lof_traced(points, valid, k, selection):
    """`local_outlier_factor` inside a trace: the neighbours by ``top_k``, or by the host search
    through ``jax.pure_callback``."""
    dist, valid = _distances(*_flat_sets(points, valid))
    return _scores(dist, _nearest(dist, k, selection), valid, k).reshape(points.shape[:-1])


_lof = partial(jax.jit, static_argnames=("k", "selection"))(_lof_traced)


def _filter(scores_t, scores_t1, valid, min_points, min_inliers):
    """The released filter on both frames' scores: see `lof_inlier_mask`."""
    keep = valid
    for score in (scores_t, scores_t1):
        median = jnp.nanmedian(jnp.where(valid, score, jnp.nan), axis=-1)
        keep = keep & (score <= median[..., None])
    n_valid = jnp.sum(valid, axis=-1)
    use_filter = (n_valid > min_points) & (jnp.sum(keep, axis=-1) > min_inliers)
    return jnp.where(use_filter[..., None], keep, valid)


def lof_inlier_mask(
    points_t: Float[Array, "*sets points dim"],
    points_t1: Float[Array, "*sets points dim"],
    valid: Bool[Array, "*sets points"],
    *,
    k: int = LOF_NEIGHBOURS,
    min_points: int = LOF_MIN_POINTS,
    min_inliers: int = LOF_MIN_INLIERS,
    selection: Selection = "auto",
) -> Bool[Array, "*sets points"]:
    """The released code's outlier filter for corresponding point sets at t and t+1.

    Sets with more than ``min_points`` valid correspondences are scored with
    LOF separately at t and at t+1; a correspondence is dropped if its score
    is above the set's median score in either frame.  The filtered set is used
    only if more than ``min_inliers`` correspondences remain; otherwise (and
    for small sets) every valid correspondence is kept.  ``selection``: see
    `Selection`.
    """
    points_t = real_array("points_t", points_t, (None, None))
    points_t1 = real_array("points_t1", points_t1, (None, None))
    if points_t.shape != points_t1.shape:
        raise ValueError(
            f"points_t1 must have the shape of points_t {tuple(points_t.shape)}, "
            f"got {tuple(points_t1.shape)}"
        )
    valid = bool_array("valid", valid, points_t.shape[:-1])
    k = min(k, max(points_t.shape[-2] - 1, 1))
    selection = _resolve(selection, points_t)
    if selection == "host" and not _traced(points_t, points_t1, valid):
        # outside a trace the host search runs between two compiled programs, not inside one as a
        # callback: JAX's persistent cache does not keep programs with host callbacks, so the
        # callback form would be compiled again by every process
        d_t, d_t1, flat_valid = _pair_distances(points_t, points_t1, valid)
        return _mask_from_neighbours(*_nearest_host(np.asarray(d_t), k=k), *_nearest_host(np.asarray(d_t1), k=k),
                                     flat_valid, k=k, min_points=min_points, min_inliers=min_inliers, shape=valid.shape)
    return _lof_inlier_mask(points_t, points_t1, valid, k=k, min_points=min_points, min_inliers=min_inliers, selection=selection)


def _traced(*arrays) -> bool:
    return any(isinstance(a, jax.core.Tracer) for a in arrays)


def _flat_sets(points, valid):
    m, dim = points.shape[-2:]
    return points.reshape(-1, m, dim), valid.reshape(-1, m)


@jax.jit
def _set_distances(points, valid):
    return _distances(*_flat_sets(points, valid))


@partial(jax.jit, static_argnames=("k", "shape"))
def _scores_from_neighbours(knn_dist, idx, valid, *, k, shape):
    return _neighbour_scores(knn_dist.reshape(idx.shape), idx, valid, k).reshape(shape)


@jax.jit
def _pair_distances(points_t, points_t1, valid):
    valid = valid & finite_rows(points_t) & finite_rows(points_t1)
    (p_t, flat_valid), (p_t1, _) = _flat_sets(points_t, valid), _flat_sets(points_t1, valid)
    return _distances(p_t, flat_valid)[0], _distances(p_t1, flat_valid)[0], flat_valid


@partial(jax.jit, static_argnames=("k", "min_points", "min_inliers", "shape"))
def _mask_from_neighbours(knn_t, idx_t, knn_t1, idx_t1, valid, *, k, min_points, min_inliers, shape):
    """The filter from each frame's neighbours and the distances to them (`_nearest_host`'s pair)."""
    mask = _filter(_neighbour_scores(knn_t, idx_t, valid, k), _neighbour_scores(knn_t1, idx_t1, valid, k), valid, min_points,
                   min_inliers)
    return mask.reshape(shape)


@partial(jax.jit, static_argnames=("k", "min_points", "min_inliers", "selection"))
def _lof_inlier_mask(points_t, points_t1, valid, *, k, min_points, min_inliers, selection):
    valid = valid & finite_rows(points_t) & finite_rows(points_t1)
    return _filter(_lof_traced(points_t, valid, k, selection), _lof_traced(points_t1, valid, k, selection), valid,
                   min_points, min_inliers)
