"""Stage 3: dynamic 3D object fusion (MOTSFusion paper, Sec. III "Dynamic 3D Object Fusion"; docs/tracking.md).

For every tracklet and every pair of consecutive frames in it, the evidence (`evidence.Evidence`) gives the
corresponding world points (depth evidence: the flow-linked pixels of the two masks with a depth, at most 200
sampled, LOF-filtered; box evidence: the two boxes' corners), and ONE batched call of `core.fit_se2` fits
every pair of the sequence.  Per pair the bird's-eye motion, its residual and covariance are kept; per frame
the object centre (median of the frame's points) and its covariance (the evidence's model).  Composing the
motions maps every frame's points into one object-centric reconstruction (the paper's Fig. 2).

The pairs are padded to a power of two (`core.bucket`) so a few compiled fits serve sequences of every length.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from itertools import groupby

import jax
import numpy as np

from ..core import FitConfig, Se2Fit, cumulative_poses, fit_se2
from ..host.progress import Progress, steps
from .geometry import median_point
from .records import Tracklet, TrackletMotion

#: ``fit(src, dst, valid, information, config) -> core.Se2Fit`` (``config`` a `core.FitConfig`): how `fuse`
#: fits the pairs' motions.
PairFit = Callable[[np.ndarray, np.ndarray, np.ndarray, "np.ndarray | None", FitConfig], Se2Fit]


def batched_fit(src, dst, valid, information=None, config: FitConfig | None = None) -> Se2Fit:
    """Every pair in one `core.fit_se2` call (the tracker's fit), its fields as host arrays."""
    fit = fit_se2(src, dst, valid, information=information, **(config or FitConfig()).keywords())
    return jax.tree_util.tree_map(np.asarray, fit)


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


def frame_entries(active: list[Tracklet], t: int) -> list:
    """`pair_groups`' entries of frame t from the tracklets active at t, once frame t + 1 is associated:
    a pair for each that went on to t + 1, a one-frame tracklet for each that started and ended at t."""
    out = []
    for tr in sorted(active, key=lambda tr: tr.id):
        if tr.frames[-1] == t + 1:
            out.append((t, tr.id, tr, len(tr.frames) - 2))
        elif len(tr.frames) == 1:
            out.append((t, tr.id, tr, None))
    return out


def gather(evidence, groups, *, progress: Progress = False, total: int | None = None, name: str = ""):
    """Every pair of ``groups`` with its points, padded and filtered for one fit, and the one-frame entries'
    points: ``((pairs, src, dst, inliers), singles)``."""
    singles: dict[int, np.ndarray] = {}
    pairs = steps(evidence.pair_points(groups, singles), desc=f"fusion {name}", unit="pair", progress=progress, total=total, leave=False)
    return evidence.padded(pairs), singles


def fuse(seq, tracklets: list[Tracklet], evidence, *, fit: PairFit = batched_fit, progress: Progress = False) -> dict[int, TrackletMotion]:
    """Stage 3 for every tracklet of a sequence; one batched fit for all its frame pairs.

    ``fit`` replaces the batched fit (`benchmarks/baseline.py` passes the released per-pair scipy loop, the
    baseline it is measured against); it gets the padded pairs (padding has no valid points) and its fields
    are cut back to the real ones.  ``progress`` (`host.progress.steps`) follows the pairs as they are gathered.
    """
    total = sum(max(len(tr.frames) - 1, 0) for tr in tracklets)
    gathered, singles = gather(evidence, pair_groups(tracklets, singles=True), progress=progress, total=total, name=seq.name)
    return fused_motions(tracklets, gathered, singles, evidence, fit)


def fused_motions(tracklets: list[Tracklet], gathered, singles: dict, evidence, fit: PairFit | Se2Fit | None,
                  covariances: bool = True) -> dict[int, TrackletMotion]:
    """Every tracklet's motion from its gathered pairs ``(pairs, src, dst, inliers)`` (the evidence's `padded`)
    and the points of its one-frame tracklets (``singles``).

    ``fit`` fits the pairs, or is their fits already made (an `Se2Fit` padded like the pairs; None where there
    are no pairs).  With ``covariances`` the evidence fills the centres' covariances (the online mode asks for
    those of the ends alone, together with its new tracklets')."""
    pairs, src, dst, inliers = gathered
    n_pairs = len(pairs)
    padded = len(src)
    by_tracklet: dict[int, list[int]] = {}  # tracklet id -> its pairs' rows, in frame order
    for k, pair in enumerate(pairs):
        by_tracklet.setdefault(pair.tracklet.id, []).append(k)
    if n_pairs:  # (one-frame tracklets alone have nothing to fit: the online mode's frames often end only those)
        if not isinstance(fit, Se2Fit):
            # the padded pairs (a power-of-two bucket: a few compilations serve every sequence; padding has no valid points)
            fit = fit(src, dst, inliers, evidence.information(pairs, src, dst, inliers), evidence.fit_config)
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
        centres = np.array([median_point(p) if len(p) else np.full(3, np.nan) for p in frame_points]).reshape(-1, 3)
        pick = lambda name, shape: getattr(fit, name)[ks] if ks else np.zeros(shape)
        out[tr.id] = TrackletMotion(
            tr.id, list(tr.frames), pick("xi", (0, 3)), pick("rms", (0,)), pick("residual_norm", (0,)), pick("reduced_chi2", (0,)),
            pick("num_points", (0,)).astype(int), pick("covariance", (0, 3, 3)), pick("valid", (0,)).astype(bool),
            centres, np.full((len(tr.frames), 3, 3), np.nan), frame_points,
            np.concatenate([np.zeros((1, 3)), cumulative[ks]]) if ks else np.zeros((len(tr.frames), 3)),
        )
    if covariances:
        evidence.centre_covariances(list(out.values()))
    return out


def stacked_fits(rows: list[Se2Fit], padded: int) -> Se2Fit | None:
    """Single pairs' fits stacked as one `Se2Fit` of ``padded`` rows (zeros after them), as `fused_motions` takes them."""
    if not rows:
        return None
    n = len(rows)
    pad = lambda *values: np.concatenate([np.stack(values), np.zeros((padded - n,) + np.shape(values[0]), np.asarray(values[0]).dtype)])
    return jax.tree_util.tree_map(pad, *rows)


def _cumulative(runs: list[list[int]], xi: np.ndarray, padded: int) -> np.ndarray:
    """Every pair's motion composed along its tracklet (`core.cumulative_poses`), one call for all
    tracklets; ``runs`` lists each tracklet's pair rows in frame order.  Indexed like ``xi``."""
    order = np.array([k for run in runs for k in run], int)
    n = len(order)
    steps_ = np.zeros((padded, 3), np.float32)
    steps_[:n] = xi[order]
    first = np.ones(padded, bool)
    first[:n] = False
    first[np.cumsum([0] + [len(run) for run in runs[:-1]])] = True
    out = np.zeros((len(xi), 3))
    out[order] = np.asarray(cumulative_poses(steps_, first), np.float64)[:n]
    return out

