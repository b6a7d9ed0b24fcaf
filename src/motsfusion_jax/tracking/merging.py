"""Stage 4: 3D tracklet merging (MOTSFusion paper, Sec. III "3D Tracklet Merging"; docs/tracking.md) and its online variant
(`OnlineMerger`, the paper's "Online Version": forward only, filling the current frame).

Each tracklet's motion near its ends is summarised from its Trusted Motion
Regions (TMR): the contiguous run of fitted transforms nearest that end whose
residual is under a threshold, at least ``tmr_min_length`` of them.  Each
transform of the run is made object-centric at the centre of its first frame
(`core.recentre`), and the motion model (`core.motion_model`, the paper's
constant-turn model by default, ``MergeConfig.motion_model``) summarises the
run and predicts the end's centre and covariance frames ahead or back.

Two tracklets A (ending at a) and B (starting at b, a < b <= a + N) are
compared over the frames a .. b: A predicted forward, B backward, the
Mahalanobis distance of the two predicted bird's-eye positions averaged over
those frames (`core.motion_model.candidate_distances`).  Without a TMR on one
side only the other is predicted and compared at the measured end of the one
without; without either, both are taken as stationary.  Links are chosen
one-to-one among the candidates under the threshold (`choose_links`), so a
tracklet has at most one successor and one predecessor and merged tracks
never overlap in time.

All TMR steps of a sequence are re-centred in one call and summarised in
one, all ends are predicted in one call per direction, and all candidates'
distances come from one call.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..core import bucket, recentre
from ..core.motion_model import MotionModel, MotionState, candidate_distances, predict_ends, summarise_ends
from ..core.se2 import rotate
from .config import LinkKind, MergeConfig, RecoveryConfig
from .geometry import gap_frames, moved_into_many
from .records import EndMotion, FillEntry, Link, MergeResult, RecoveredTracklet, Tracklet, TrackletEnds, TrackletMotion

BATCH_BUCKET = 64  # batches are padded to a power of two, at least this: few compilations


def end_centre(points: np.ndarray, how: str) -> np.ndarray:
    """The centre of a tracklet end's fused points.

    ``"median"`` is the paper's per-frame centre.  ``"extent"`` takes the
    middle of the 5th and 95th percentiles on each axis: an object going out of
    view shows only its near part in its last frames, and the median follows
    that part, while the fused extent still spans the whole object.
    """
    if how == "median":
        return np.median(points, axis=0)
    if how == "extent":
        lo, hi = np.percentile(points, [5, 95], axis=0)
        return (lo + hi) / 2
    raise ValueError(f"unknown end centre {how!r} (median, extent or clearest)")


def _clearest_frame(tracklet: Tracklet, motion: TrackletMotion, index: int, inward: int, count: int, trusted: np.ndarray) -> int:
    """The frame index near an end where the object showed most of itself (largest mask): the end
    frames of an object going out of view show only part of it, and their medians follow that part
    (its median centre, moved into the end's frame, is the ``clearest`` end centre)."""
    best, best_area, i = index, -1, index
    for _ in range(count):
        if 0 <= i < len(motion.frames) and np.all(np.isfinite(motion.centres[i])):
            area = tracklet.area(i)
            if area > best_area:
                best, best_area = i, area
        nxt = i + inward
        if nxt < 0 or nxt >= len(motion.frames) or not trusted[min(i, nxt)]:
            break
        i = nxt
    return best


def end_covariance(point_covariance: np.ndarray, num_points: int, config: MergeConfig) -> np.ndarray:
    """The (x, z) covariance of an end's centre from the 3x3 stereo covariance of one point there.

    Shrunk by (pi/2) / n for the median of n <= ``independent_points`` independent
    measurements, plus ``centre_noise``^2 (a partly seen object's centre).
    """
    cov = point_covariance[np.ix_([0, 2], [0, 2])]
    if not np.all(np.isfinite(cov)):
        cov = np.eye(2)  # no stereo model for this centre: one metre either way
    n_eff = min(num_points, config.independent_points)
    if n_eff > 1:
        cov = cov * (np.pi / 2) / n_eff
    return cov + config.centre_noise ** 2 * np.eye(2)


def box_end_covariance(box_covariance: np.ndarray) -> np.ndarray:
    """The (x, z) covariance of an end's centre measured by a 3D box: the box model's own (`core.box_model`)."""
    cov = box_covariance[np.ix_([0, 2], [0, 2])]
    return cov if np.all(np.isfinite(cov)) else np.eye(2)


def trusted_pairs(motion: TrackletMotion, config: MergeConfig) -> np.ndarray:
    """Which of a tracklet's fitted pairs count as trusted (valid, residual under the threshold)."""
    if config.residual_measure == "chi2":
        small = motion.reduced_chi2 < config.chi2_threshold
    else:  # norm or rms (MergeConfig checks the choice)
        residual = motion.residual_norm if config.residual_measure == "norm" else motion.rms
        small = residual < config.residual_threshold
    return motion.valid & small & (np.abs(motion.xi[:, 2]) <= config.max_turn)


def _trusted_run(ok: np.ndarray, at_end: bool, min_length: int) -> tuple[int, int] | None:
    """The contiguous run of trusted pairs nearest one end, or None when shorter than ``min_length``."""
    order = range(len(ok) - 1, -1, -1) if at_end else range(len(ok))
    run = []
    for i in order:
        if ok[i]:
            run.append(i)
        elif run:
            break
    if len(run) < min_length:
        return None
    return (min(run), max(run))


@dataclass
class TrustedSteps:
    """The object-centric TMR steps of every end that has a TMR, padded into one batch."""

    keys: list[tuple[int, str]]  # (tracklet id, "start" or "end") of each row
    steps: np.ndarray  # (rows, length, 3) float32, `core.recentre` of each trusted transform
    valid: np.ndarray  # (rows, length) bool
    class_id: np.ndarray  # (rows,) int32


def end_geometry(tracklets: list[Tracklet], motions: dict[int, TrackletMotion],
                 config: MergeConfig, starts: bool = True) -> tuple[dict[int, TrackletEnds], TrustedSteps | None]:
    """Both ends of every tracklet with a 3D centre (no motion summary yet) and their TMR steps, re-centred in one call;
    without ``starts`` the end side alone (``start`` None: the online mode knows a start from its first frame)."""
    runs = []  # (tracklet id, which end, first row, last row + 1)
    xi_rows, centre_rows = [], []
    sides_of = []  # (tracklet, motion, [(name, frame index, run, number of moved-point requests)])
    requests = []  # `moved_into_many` requests of every end, answered in one core call
    for tr in tracklets:
        mo = motions.get(tr.id)
        if mo is None:
            continue
        finite = np.flatnonzero(np.all(np.isfinite(mo.centres), axis=1))
        if finite.size == 0:
            continue
        ok = trusted_pairs(mo, config)
        ok &= np.all(np.isfinite(mo.centres[:-1]), axis=1) if len(ok) else ok
        sides = []
        for name, j, at_end in (("start", finite[0], False), ("end", finite[-1], True))[0 if starts else 1:]:
            run = _trusted_run(ok, at_end, config.tmr_min_length)
            if run is not None:
                idx = list(range(run[0], run[1] + 1))
                runs.append((tr.id, name, len(xi_rows), len(xi_rows) + len(idx)))
                xi_rows.extend(mo.xi[idx])
                centre_rows.extend(mo.centres[idx])
            # the centre of the fused points of the frames nearest the end, not of the end frame
            # alone: an object going out of view shows only part of itself in its last frames
            inward = 1 if name == "start" else -1
            requests.append((mo, j, mo.near_sources(j, inward, config.reconstruction_frames, ok)[1:], None))
            if config.end_centre == "clearest":
                best = _clearest_frame(tr, mo, j, inward, config.reconstruction_frames, ok)
                requests.append((mo, j, [best], [mo.centres[best][None, :]]))
            sides.append((name, j, run))
        sides_of.append((tr, mo, sides))
    moved = iter(moved_into_many(requests))
    ends = {}
    for tr, mo, sides in sides_of:
        found = {}
        for name, j, run in sides:
            pts = [p for p in [mo.points[j]] + next(moved) if len(p)]
            pts = np.concatenate(pts) if pts else np.zeros((0, 3))
            if config.end_centre == "clearest":
                c = next(moved)[0][0]
            else:
                c = end_centre(pts, config.end_centre) if len(pts) else mo.centres[j]
            spread = float(np.median(np.hypot(pts[:, 0] - c[0], pts[:, 2] - c[2]))) if len(pts) else 0.0
            cov = (box_end_covariance(mo.centre_covariance[j]) if mo.from_boxes
                   else end_covariance(mo.centre_covariance[j], len(mo.points[j]), config))
            found[name] = EndMotion(int(mo.frames[j]), c[[0, 2]].astype(np.float64), float(c[1]), cov, None, run, spread, pts)
        ends[tr.id] = TrackletEnds(tr.id, tr.class_id, found.get("start"), found["end"])
    if not xi_rows:
        return ends, None
    n = len(xi_rows)
    padded = bucket(n, BATCH_BUCKET)
    xi = np.zeros((padded, 3), np.float32)
    centres = np.zeros((padded, 3), np.float32)
    xi[:n], centres[:n] = xi_rows, centre_rows
    hat = np.asarray(recentre(xi, centres))[:n]
    rows = bucket(len(runs), BATCH_BUCKET)
    length = bucket(max(b - a for _, _, a, b in runs), 8)
    steps = np.zeros((rows, length, 3), np.float32)
    valid = np.zeros((rows, length), bool)
    class_id = np.zeros(rows, np.int32)
    for r, (tid, _, a, b) in enumerate(runs):
        steps[r, : b - a], valid[r, : b - a] = hat[a:b], True
        class_id[r] = ends[tid].class_id
    return ends, TrustedSteps([(tid, name) for tid, name, _, _ in runs], steps, valid, class_id)


def tracklet_ends(tracklets: list[Tracklet], motions: dict[int, TrackletMotion], config: MergeConfig,
                  model: MotionModel, starts: bool = True) -> dict[int, TrackletEnds]:
    """Both ends of every tracklet with a 3D centre (`end_geometry`, ``starts`` as there); their TMR steps summarised
    by the model in one call."""
    ends, trusted = end_geometry(tracklets, motions, config, starts)
    if trusted is not None:
        sides = [getattr(ends[tid], name) for tid, name in trusted.keys]
        measured = end_states(sides, len(trusted.steps))
        state = summarise_ends(model, trusted.steps, trusted.valid, measured.centre, measured.covariance, trusted.class_id)
        summary, moving = np.asarray(state.step, np.float64), np.asarray(state.moving)
        features = None if state.features is None else np.asarray(state.features, np.float32)
        for r, side in enumerate(sides):
            if moving[r]:
                side.step = summary[r]
                side.features = None if features is None else features[r]
    return ends


def end_states(sides: list[EndMotion], rows: int) -> MotionState:
    """The padded `MotionState` arrays of some ends (``rows`` at least ``len(sides)``)."""
    centre = np.zeros((rows, 2), np.float32)
    cov = np.tile(np.eye(2, dtype=np.float32), (rows, 1, 1))
    step = np.zeros((rows, 3), np.float32)
    moving = np.zeros(rows, bool)
    width = max((len(side.features) for side in sides if side.features is not None), default=None)
    features = None if width is None else np.zeros((rows, width), np.float32)
    for r, side in enumerate(sides):
        centre[r], cov[r] = side.centre, side.covariance
        if side.step is not None:
            step[r], moving[r] = side.step, True
        if side.features is not None:
            features[r] = side.features
    return MotionState(centre, cov, step, moving, features)


def extrapolate_ends(ends: dict[int, TrackletEnds], steps: int, model: MotionModel) -> dict[tuple[int, str], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Every end with a TMR predicted away from its tracklet by the model, one call per direction.

    Keys ``(tracklet id, "end")`` (forward) and ``(tracklet id, "start")``
    (backward); values ``(centres (steps + 1, 2), turns (steps + 1,), covariances (steps + 1, 2, 2))``.
    """
    keys = [(tid, name) for tid, e in ends.items() for name in ("start", "end") if getattr(e, name).step is not None]
    out = {}
    if not keys:
        return out
    padded = bucket(len(keys), BATCH_BUCKET)
    for name, backward in (("end", False), ("start", True)):
        sel = [k for k in keys if k[1] == name]
        if not sel:
            continue
        pred = predict_ends(model, end_states([getattr(ends[tid], name) for tid, _ in sel], padded), steps, backward)
        centres, turns, covs = (np.asarray(a, np.float64) for a in (pred.centres, pred.turns, pred.covariances))
        for row, key in enumerate(sel):
            out[key] = (centres[row], turns[row], covs[row])
    return out


def _steps_bucket(gap: int) -> int:
    return bucket(gap, 8)


def extrapolation_steps(config: MergeConfig, extra: int = 0) -> int:
    """How far every end is extrapolated: the largest gap, plus frames at ends without a centre."""
    return _steps_bucket(max(config.max_gap, extra) + 8)


KINDS = (LinkKind.BOTH, LinkKind.EARLIER, LinkKind.LATER, LinkKind.STATIONARY)  # by `candidate_distances` index


def score_candidates(pairs: list[tuple[TrackletEnds, TrackletEnds]], config: MergeConfig, steps: int, model: MotionModel,
                     one_sided_later: bool = False) -> list[Link]:
    """Average Mahalanobis distance of every (earlier, later) pair, in one call (`core.motion_model.candidate_distances`).

    ``steps``: how far the ends are predicted (`extrapolation_steps`); pairs
    further apart get an infinite distance.  ``one_sided_later`` treats every
    later tracklet as having no motion (the online variant: the later
    tracklet has only its first frame so far).
    """
    if not pairs:
        return []
    rows = bucket(len(pairs), BATCH_BUCKET)
    gaps = np.zeros(rows, np.int32)
    gaps[: len(pairs)] = [b.start.frame - a.end.frame for a, b in pairs]
    earlier = end_states([a.end for a, _ in pairs], rows)
    later = end_states([b.start for _, b in pairs], rows)
    dist, kind = candidate_distances(model, earlier, later, gaps, steps, later_moves=not one_sided_later)
    dist, kind = np.asarray(dist)[: len(pairs)], np.asarray(kind)[: len(pairs)]
    return [Link(a.tracklet_id, b.tracklet_id, float(d), KINDS[k] if np.isfinite(d) else LinkKind.OUT_OF_REACH)
            for (a, b), d, k in zip(pairs, dist, kind)]


def choose_links(candidates: list[Link], threshold, gaps: dict[tuple[int, int], int] | None = None,
                 rule: str = "nearest") -> list[Link]:
    """One-to-one links among the candidates under the threshold (a number, or a function of the candidate).

    ``rule="nearest"`` (default) takes candidates greedily by gap length, then
    by distance: the consistent tracklet that starts soonest after an end is
    its direct continuation, and a link may not skip over it.  ``"hungarian"``
    minimises the total distance instead (it may skip an intermediate
    tracklet and orphan it); ``"closest"`` takes them greedily by distance alone.
    """
    limit = threshold if callable(threshold) else (lambda c: threshold)
    good = [c for c in candidates if np.isfinite(c.distance) and c.distance < limit(c)]
    if not good:
        return []
    if rule in ("nearest", "closest"):
        gaps = gaps or {}
        taken_e, taken_l, out = set(), set(), []
        if rule == "nearest":
            order = lambda c: (gaps.get((c.earlier, c.later), 0), c.distance, c.earlier, c.later)
        else:
            order = lambda c: (c.distance, c.earlier, c.later)
        for c in sorted(good, key=order):
            if c.earlier in taken_e or c.later in taken_l:
                continue
            taken_e.add(c.earlier)
            taken_l.add(c.later)
            out.append(c)
        return sorted(out, key=lambda c: c.earlier)
    if rule != "hungarian":
        raise ValueError(f"unknown link rule {rule!r} (nearest, closest or hungarian)")
    earlier = sorted({c.earlier for c in good})
    later = sorted({c.later for c in good})
    ei = {t: i for i, t in enumerate(earlier)}
    li = {t: i for i, t in enumerate(later)}
    big = 1e6
    cost = np.full((len(earlier), len(later)), big)
    best = {}
    for c in good:
        cost[ei[c.earlier], li[c.later]] = c.distance
        best[(c.earlier, c.later)] = c
    rows, cols = linear_sum_assignment(cost)
    return sorted((best[(earlier[r], later[k])] for r, k in zip(rows, cols) if cost[r, k] < big), key=lambda c: c.earlier)


def _track_of(tracklets: list[Tracklet], links: list[Link]) -> dict[int, int]:
    prev = {link.later: link.earlier for link in links}
    out = {}
    for tr in tracklets:
        root = tr.id
        while root in prev:
            root = prev[root]
        out[tr.id] = root
    return out


def candidate_pairs(ends: dict[int, TrackletEnds], by_id: dict[int, Tracklet],
                    config: MergeConfig) -> list[tuple[TrackletEnds, TrackletEnds]]:
    """Every (earlier, later) pair merging scores: same class, the later tracklet starting after the
    earlier ends and at most ``config.max_gap`` frames later, its 3D start after the earlier's 3D end."""
    import bisect

    order = list(ends.values())
    starts = [by_id[e.tracklet_id].start for e in order]
    ordered = all(x <= y for x, y in zip(starts, starts[1:]))  # tracklets come ordered by start (stage 1 sorts them)
    pairs = []
    for a in order:
        ta = by_id[a.tracklet_id]
        # the later tracklets start in (a's end, a's end + max_gap]: with the ends ordered by start, a run of them
        lo, hi = ((bisect.bisect_right(starts, ta.end), bisect.bisect_right(starts, ta.end + config.max_gap)) if ordered
                  else (0, len(order)))
        for b in order[lo:hi]:
            tb = by_id[b.tracklet_id]
            if a.class_id != b.class_id or tb.start <= ta.end or tb.start - ta.end > config.max_gap:
                continue
            if b.start.frame <= a.end.frame:
                continue
            pairs.append((a, b))
    return pairs


def merge_tracklets(tracklets: list[Tracklet], motions: dict[int, TrackletMotion], config: MergeConfig,
                    model: MotionModel) -> MergeResult:
    """Offline stage 4: link tracklets whose predicted 3D motions agree under ``model`` (a
    `core.motion_model.MotionModel`: `evidence.resolve` makes it from ``config.motion_model``)."""
    ends = tracklet_ends(tracklets, motions, config, model)
    by_id = {tr.id: tr for tr in tracklets}
    pairs = candidate_pairs(ends, by_id, config)
    steps = extrapolation_steps(config)
    tracks = extrapolate_ends(ends, steps, model)
    candidates = score_candidates(pairs, config, steps, model)
    gaps = {(a.tracklet_id, b.tracklet_id): by_id[b.tracklet_id].start - by_id[a.tracklet_id].end for a, b in pairs}
    class_of = {tr.id: tr.class_id for tr in tracklets}
    links = choose_links(candidates, lambda c: config.link_threshold(class_of[c.earlier], c.kind, gaps[(c.earlier, c.later)]),
                         gaps, config.link_rule)
    return MergeResult(links=links, candidates=candidates, ends=ends, track_of=_track_of(tracklets, links), extrapolations=tracks,
                       model=model)


# ------------------------------------------------------------------------ the online variant


@dataclass(eq=False)
class OnlineTrack:
    """A track of the online mode as it grows: its root tracklet, its latest and every tracklet so far, its fills."""

    root: int
    last: Tracklet  # its latest real tracklet
    filling: bool = True
    prev_box: tuple | None = None
    fills: list[FillEntry] = field(default_factory=list)
    members: list = field(default_factory=list)  # its real tracklets so far


def first_frame_end(start: int, centre: np.ndarray, covariance: np.ndarray, points: np.ndarray, config: MergeConfig,
                    from_boxes: bool = False) -> EndMotion:
    """A tracklet's start side as an online tracker knows it at its first frame: that frame's centre, covariance
    and points (a box's covariance as it is, depth points' as `merging.end_covariance` makes it)."""
    spread = float(np.median(np.hypot(points[:, 0] - centre[0], points[:, 2] - centre[2]))) if len(points) else 0.0
    cov = box_end_covariance(covariance) if from_boxes else end_covariance(covariance, len(points), config)
    return EndMotion(start, centre[[0, 2]], float(centre[1]), cov, None, None, spread, points)


def carried_end(moving: EndMotion, latest: EndMotion, whole_centres: bool = False) -> EndMotion:
    """``latest``, an end without a motion of its own, moving on as its track has since ``moving``, the
    track's last earlier end with one (the turn rate and the model's features are ``moving``'s).

    A tracklet too short for a trusted motion (one frame between two misses) would end a moving track as
    a stationary one, which does not reach its continuation.  Its step: ``moving``'s, turned at its turn rate
    over the frames between; or, with ``whole_centres`` (the ends' centres are 3D boxes', of whole objects),
    the displacement per frame from ``moving``'s centre to ``latest``'s, which follows a change of speed.  A
    mask's centre is of the object's visible part, which moves as the view of it changes, so with depth
    evidence the displacement is no measure of the motion (held out on the KITTI replay it linked worse).
    """
    n = latest.frame - moving.frame
    if whole_centres:
        step = (latest.centre - moving.centre) / n
    else:
        turn = n * moving.step[2]
        step = np.asarray(rotate(np.cos(turn), np.sin(turn), moving.step[:2]), np.float64)
    return replace(latest, step=np.append(step, moving.step[2]), features=moving.features)


class OnlineMerger:
    """The online variant of stages 4 and 5, one frame at a time (`step` frames 0, 1, ... in turn, then `finish`).

    Every frame t, every tracklet that starts at t is matched against the active tracks (those whose last
    tracklet ended before t, at most ``max_gap`` frames ago) by extrapolating each track forward only and
    comparing with the new tracklet's centre at t (one-sided consistency, one assignment per frame; a track
    whose latest tracklet is too short for a motion of its own moves on as it did before it, `carried_end`);
    then every active track not seen at t is filled at t alone, from its forward prediction, by the
    evidence's ``recoverer`` (`recovery.Recoverer.extend_one`), until its first failed check.  A link that
    closes a gap also fills the gap's frames from ``open_from`` on (those not yet reported: the online mode's
    delay) that have no fill, between the two tracklets as the full mode fills a gap
    (`recovery.Recoverer.fill_between`).

    ``merge.ends`` must hold, by frame t, the end of every tracklet that ended before t (its start as
    `first_frame_end` makes it) and the start of every tracklet starting at t; ``merge.extrapolations`` the
    forward predictions of those ends (`pipeline.OnlineRun` adds them as the frames come).  ``whole_centres``:
    the ends' centres are of whole objects (box evidence), which `carried_end` lets measure a track's motion."""

    def __init__(self, merge: MergeResult, config: MergeConfig, recovery: RecoveryConfig, recoverer, fill: bool = True,
                 whole_centres: bool = False):
        self.merge, self.config, self.recovery, self.rec, self.fill, self.whole_centres = merge, config, recovery, recoverer, fill, whole_centres
        self.active: dict[int, OnlineTrack] = {}
        self.retired: list[OnlineTrack] = []  # tracks too long unseen to be linked or filled again

    def step(self, t: int, new: list[Tracklet], open_from: int | None = None) -> list[tuple[OnlineTrack, FillEntry]]:
        """Frame t: link the tracklets starting at t to the waiting tracks, fill the gaps they close from frame
        ``open_from`` on (default t: none), then fill every track not seen at t; the fills made, as
        ``(track, fill entry)``, those of earlier frames first."""
        config, merge, ends, rec = self.config, self.merge, self.merge.ends, self.rec
        horizon = max(config.max_gap, self.recovery.max_extension)
        for root in [root for root, tk in self.active.items() if t - tk.last.end > horizon]:
            self.retired.append(self.active.pop(root))
        new = sorted(new, key=lambda tr: tr.id)
        waiting = [tk for tk in self.active.values() if tk.last.end < t and t - tk.last.end <= config.max_gap and self._ended(tk)]
        pairs = [(self._latest_ends(tk), ends[b.id]) for tk in waiting for b in new if tk.last.class_id == b.class_id and b.id in ends]
        scored = score_candidates(pairs, config, extrapolation_steps(config), merge.model, one_sided_later=True)
        merge.candidates += scored
        end_of = {tk.last.id: tk.last.end for tk in waiting}
        gaps = {(c.earlier, c.later): t - end_of[c.earlier] for c in scored}
        links = choose_links(scored, lambda c: config.link_threshold(ends[c.earlier].class_id, c.kind, gaps[(c.earlier, c.later)]),
                             gaps, config.link_rule)
        root_of_last = {tk.last.id: tk for tk in waiting}
        continued = set()
        closed = []  # (track, its tracklet before the link) of each link over a gap
        for link in links:
            tk = root_of_last[link.earlier]
            merge.links.append(Link(tk.last.id, link.later, link.distance, link.kind))
            merge.track_of[link.later] = tk.root
            before = tk.last
            tk.last, tk.filling, tk.prev_box = next(b for b in new if b.id == link.later), True, None
            tk.members.append(tk.last)
            continued.add(link.later)
            if tk.last.start - before.end > 1:
                closed.append((tk, before))
        for b in new:
            if b.id not in continued:
                merge.track_of[b.id] = b.id
                self.active[b.id] = OnlineTrack(b.id, b, members=[b])
        made = []
        if not self.fill:
            return made
        for tk, before in closed if open_from is not None else ():
            window = gap_frames(before.end, t, range(open_from, t))
            if not len(window) or not self.recovery.fills(tk.members):
                continue
            filled = {e.frame for e in tk.fills}
            for entry in self.rec.fill_between(before, tk.last, window):
                if entry.frame not in filled:
                    tk.fills.append(entry)
                    made.append((tk, entry))
        for tk in self.active.values():
            last = tk.last
            recovery = self.recovery
            if last.end >= t or not tk.filling or not self._ended(tk) or not recovery.fills(tk.members) or not recovery.extends(last):
                continue
            if t - last.end > recovery.max_extension:
                tk.filling = False
                continue
            prev = tk.prev_box if tk.prev_box is not None else last.boxes[-1]
            entry = rec.extend_one(last, t - 1, t, prev, last.boxes[-1])
            if entry is None:
                tk.filling = False
                continue
            tk.fills.append(entry)
            tk.prev_box = entry.box
            made.append((tk, entry))
        return made

    def _latest_ends(self, track: OnlineTrack) -> TrackletEnds:
        """The ends the track is predicted forward from: its latest tracklet's, moving on as the last of its
        tracklets with a motion, at most ``max_gap`` frames before (`carried_end`), where the latest has none."""
        latest = self.merge.ends[track.last.id]
        if latest.end.step is not None:
            return latest
        for member in reversed(track.members[:-1]):
            e = self.merge.ends.get(member.id)
            if e is None or e.end is None:
                continue
            if latest.end.frame - e.end.frame > self.config.max_gap:
                break
            if e.end.step is not None:
                return replace(latest, end=carried_end(e.end, latest.end, self.whole_centres))
        return latest

    def _ended(self, track: OnlineTrack) -> bool:
        """Whether the end of the track's latest tracklet is known (a tracklet without a 3D centre has none)."""
        e = self.merge.ends.get(track.last.id)
        return e is not None and e.end is not None

    def finish(self, tracklets: list[Tracklet], next_id: int) -> list[RecoveredTracklet]:
        """Every track's fills as one recovered tracklet each (ids from ``next_id`` on, in order of the tracks'
        roots), added to ``merge.track_of``; every tracklet of ``tracklets`` not linked is a track of its own."""
        for tr in tracklets:
            self.merge.track_of.setdefault(tr.id, tr.id)
        recovered = []
        for tk in sorted([*self.active.values(), *self.retired], key=lambda t: t.root):
            if tk.fills:
                tr = RecoveredTracklet.of(next_id, tk.last.class_id, tk.fills)
                self.merge.track_of[tr.id] = tk.root
                recovered.append(tr)
                next_id += 1
        return recovered
