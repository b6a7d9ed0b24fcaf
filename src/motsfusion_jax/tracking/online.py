"""The online variant of stages 4 and 5 (MOTSFusion paper, Sec. III "Online Version"; docs/tracking.md).

Frame by frame: every tracklet that starts at frame t is matched against the
active tracks (those whose last tracklet ended before t, at most ``max_gap``
frames ago) by extrapolating each track forward only and comparing with the
new tracklet's centre at t (one-sided consistency, one Hungarian assignment per
frame; a track whose latest tracklet is too short for a motion of its own moves
on as it did before it, `carried_end`); then every active track not seen at t is
filled at t alone, from its forward prediction, until its first failed check.

What frame t decides reads nothing after t: a track's motion comes from fits
of pairs inside its tracklets, all of which ended before t; a new tracklet is
known by its first frame only (`fusion.first_frame_centres`); a fill reads the
depth and the forward flow of t-1.  `tests/test_merging.py` checks this by
truncating the input.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..core.se2 import rotate
from ..host.progress import Progress, steps
from ..host.sequence import Sequence
from .fusion import FusionConfig, TrackletMotion, first_frame_centres
from .merging import (EndMotion, Link, MergeConfig, MergeResult, TrackletEnds, box_end_covariance, choose_links, end_covariance,
                      extrapolate_ends, extrapolation_steps, score_candidates, tracklet_ends)
from .recovery import Recoverer, RecoveryConfig, Segmenter, as_tracklet
from .motion_files import load as load_motion_model
from .tracklets import Tracklet


@dataclass
class _Track:
    root: int
    last: Tracklet  # its latest real tracklet
    filling: bool = True
    prev_box: tuple | None = None
    fills: list = field(default_factory=list)
    members: list = field(default_factory=list)  # its real tracklets so far


def first_frame_end(start: int, centre: np.ndarray, covariance: np.ndarray, points: np.ndarray, config: MergeConfig,
                    from_boxes: bool = False) -> EndMotion:
    """A tracklet's start side as an online tracker knows it at its first frame: that frame's centre, covariance
    and points (a box's covariance as it is, depth points' as `merging.end_covariance` makes it)."""
    spread = float(np.median(np.hypot(points[:, 0] - centre[0], points[:, 2] - centre[2])))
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


def online_ends(seq: Sequence, tracklets: list[Tracklet], motions: dict[int, TrackletMotion], config: MergeConfig,
                fusion_config: FusionConfig | None = None, model=None, first: dict | None = None):
    """Tracklet ends as an online tracker knows them: the start side from the first frame only.

    ``first`` gives each tracklet's centre, covariance and points at its first frame (default: its first
    mask's points, `fusion.first_frame_centres`; box evidence: its first box, `boxes.first_frame_boxes`)."""
    ends = tracklet_ends(tracklets, motions, config, model, starts=False)
    first = first_frame_centres(seq, tracklets, fusion_config) if first is None else first
    out = {}
    for tr in tracklets:
        if tr.id not in first:
            continue
        from_boxes = tr.id in motions and motions[tr.id].from_boxes
        start = first_frame_end(tr.start, *first[tr.id], config, from_boxes)
        # a tracklet is linked by its first frame, before its fused motion is known: one whose fused points
        # give no 3D centre still starts as the others do, but its end is None (nothing links to it or fills
        # after it), as `stream.OnlineTracker` knows it
        out[tr.id] = TrackletEnds(tr.id, tr.class_id, start, ends[tr.id].end if tr.id in ends else None)
    return out


class OnlineMerger:
    """The online variant of stages 4 and 5, one frame at a time (`step` frames 0, 1, ... in turn, then `finish`).

    ``merge.ends`` must hold, by frame t, the end of every tracklet that ended before t (both sides,
    its start as `online_ends` makes it) and the start of every tracklet starting at t;
    ``merge.extrapolations`` the forward predictions of those ends.  `track_online` gives them all
    at once; `stream.OnlineTracker` adds them as the frames come.  ``whole_centres``: the ends' centres
    are of whole objects (box evidence), which `carried_end` lets measure a track's motion."""

    def __init__(self, merge: MergeResult, config: MergeConfig, recoverer, fill: bool = True, whole_centres: bool = False):
        self.merge, self.config, self.rec, self.fill, self.whole_centres = merge, config, recoverer, fill, whole_centres
        self.active: dict[int, _Track] = {}

    def step(self, t: int, new: list[Tracklet]) -> list[tuple[_Track, tuple]]:
        """Frame t: link the tracklets starting at t to the waiting tracks, then fill every track not seen at t;
        the fills made at t, as ``(track, fill entry)``."""
        config, merge, ends, rec = self.config, self.merge, self.merge.ends, self.rec
        new = sorted(new, key=lambda tr: tr.id)
        waiting = [tk for tk in self.active.values() if tk.last.end < t and t - tk.last.end <= config.max_gap and self._ended(tk)]
        pairs = [(self._latest_ends(tk), ends[b.id]) for tk in waiting for b in new if tk.last.class_id == b.class_id and b.id in ends]
        scored = score_candidates(pairs, config, extrapolation_steps(config), one_sided_later=True, model=merge.model)
        merge.candidates += scored
        end_of = {tk.last.id: tk.last.end for tk in waiting}
        gaps = {(c.earlier, c.later): t - end_of[c.earlier] for c in scored}
        links = choose_links(scored, lambda c: config.link_threshold(ends[c.earlier].class_id, c.kind, gaps[(c.earlier, c.later)]),
                             gaps, config.link_rule)
        root_of_last = {tk.last.id: tk for tk in waiting}
        continued = set()
        for link in links:
            tk = root_of_last[link.earlier]
            merge.links.append(Link(tk.last.id, link.later, link.distance, link.kind))
            merge.track_of[link.later] = tk.root
            tk.last, tk.filling, tk.prev_box = next(b for b in new if b.id == link.later), True, None
            tk.members.append(tk.last)
            continued.add(link.later)
        for b in new:
            if b.id not in continued:
                merge.track_of[b.id] = b.id
                self.active[b.id] = _Track(b.id, b, members=[b])
        made = []
        if not self.fill:
            return made
        for tk in self.active.values():
            last = tk.last
            if last.end >= t or not tk.filling or not self._ended(tk) or not rec.config.fills(tk.members) or not rec.config.extends(last):
                continue
            if t - last.end > rec.config.max_extension:
                tk.filling = False
                continue
            prev = tk.prev_box if tk.prev_box is not None else last.boxes[-1]
            box, pixels, centre, features = rec.extend_one(last, t - 1, t, prev, last.boxes[-1])
            if pixels is None:
                tk.filling = False
                continue
            entry = rec.fill_entry(t, box, pixels, centre, features)
            tk.fills.append(entry)
            tk.prev_box = box
            made.append((tk, entry))
        return made

    def _latest_ends(self, track: _Track) -> TrackletEnds:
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

    def _ended(self, track: _Track) -> bool:
        """Whether the end of the track's latest tracklet is known (a tracklet without a 3D centre has none)."""
        e = self.merge.ends.get(track.last.id)
        return e is not None and e.end is not None

    def finish(self, tracklets: list[Tracklet], next_id: int) -> list[Tracklet]:
        """Every track's fills as one recovered tracklet each (ids from ``next_id`` on, in order of the tracks'
        roots), added to ``merge.track_of``; every tracklet of ``tracklets`` not linked is a track of its own."""
        for tr in tracklets:
            self.merge.track_of.setdefault(tr.id, tr.id)
        recovered = []
        for tk in sorted(self.active.values(), key=lambda t: t.root):
            if tk.fills:
                tr = as_tracklet(next_id, tk.last.class_id, tk.fills)
                self.merge.track_of[tr.id] = tk.root
                recovered.append(tr)
                next_id += 1
        return recovered


def track_online(seq: Sequence, tracklets: list[Tracklet], motions: dict[int, TrackletMotion], config: MergeConfig | None = None,
                 recovery: RecoveryConfig | None = None, segmenter: Segmenter | None = None, fill: bool = True,
                 fusion_config: FusionConfig | None = None, progress: Progress = False, model=None,
                 recoverer=None, first: dict | None = None) -> tuple[MergeResult, list[Tracklet]]:
    """Online merging (and filling of the current frame): the merge result and the recovered tracklets.

    ``progress`` shows a bar over the frames; ``model`` replaces the motion model ``config.motion_model`` names.
    ``recoverer(merge)`` makes the fills' recoverer (default `recovery.Recoverer`; box evidence:
    `boxes.BoxRecoverer`) and ``first`` the new tracklets' first-frame centres (`online_ends`)."""
    config = config or MergeConfig()
    model = load_motion_model(config.motion_model, config) if model is None else model
    ends = online_ends(seq, tracklets, motions, config, fusion_config, model, first)
    ended = {tid: e for tid, e in ends.items() if e.end is not None}
    tracks_x = extrapolate_ends(ended, extrapolation_steps(config, (recovery or RecoveryConfig()).max_extension), model)
    merge = MergeResult([], [], ends, {}, tracks_x, model)
    rec = Recoverer(seq, tracklets, merge, recovery, segmenter) if recoverer is None else recoverer(merge)
    # box evidence's centres are of whole objects (`carried_end`)
    whole = bool(motions) and all(mo.from_boxes for mo in motions.values())
    merger = OnlineMerger(merge, config, rec, fill, whole)
    by_start: dict[int, list[Tracklet]] = {}
    for tr in tracklets:
        by_start.setdefault(tr.start, []).append(tr)
    for t in steps(range(seq.num_frames), desc=f"online merging {seq.name}", unit="frame", progress=progress, leave=False):
        merger.step(t, by_start.get(t, []))
    return merge, merger.finish(tracklets, max((tr.id for tr in tracklets), default=0) + 1)
