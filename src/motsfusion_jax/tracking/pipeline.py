"""The orchestrator: one sequence through the tracker's stages, in any mode (docs/tracking.md, "The layout").

The stages are siblings that only this module drives: stage 1 (`tracklets`), 3 (`fusion`), 4 (`merging`),
5 (`recovery`) and the output (`output`, `confirmation`); what they measure comes from the sequence's
`evidence.Evidence` (masks with depth, 3D boxes, or both), chosen once per sequence (`evidence.evidence_for`),
with the models a configuration names made once (`evidence.resolve`).

Modes (the paper's Table I):

- ``oracle``: detections associated to the ground truth (the upper bound; masks only);
- ``2d``: stage-1 tracklets only;
- ``nofill``: + 3D fusion and merging (stages 3-4), no recovery;
- ``full``: + missing-detection recovery (stage 5);
- ``online``: frame by frame (`OnlineRun`, what `stream.OnlineTracker` runs on a live stream): forward-only
  merging and filling of the current frame, each frame reported once the output policy's delay has passed.

Every mode reports only the tracks its output policy confirms (`confirmation`). MOT (box) results are the
same tracks' boxes (`result.TrackingResult.box_tracks`).
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import jax
import numpy as np

from ..core import bucket
from ..core.compilation import enable_compilation_cache
from ..host.progress import Progress, steps
from ..host.rle import mask_area
from ..host.sequence import Sequence, TrackRecord, Tracks
from . import fusion, merging, recovery, tracklets as stage1
from .config import MODES, FusionConfig, MergeConfig, RecoveryConfig, TrackerConfig, TrackletConfig
from .confirmation import TrackEvidence, confirmed_tracks, mask_areas, reported, track_evidence
from .evidence import Models, evidence_for, resolve
from .fusion import PairFit, batched_fit
from .oracle import oracle_tracklets
from .output import depth_reader, reference_box3d, separated_rles, to_tracks
from .records import CLASSES, FILL_FEATURES, MergeResult, PairToFit, RecoveredTracklet, TrackletEnds, Tracklet, TrackletMotion
from .result import TrackingResult, fill_entries
from .segmenters import Segmenter


class Clock:
    """Seconds per stage: `lap` closes the current one under a name."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self.start = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.seconds[name] = self.seconds.get(name, 0.0) + now - self.start
        self.start = now

    def restart(self) -> None:
        self.start = time.perf_counter()


def track_sequence(seq: Sequence, mode: str = "full", config: TrackerConfig | None = None, *, evidence=None,
                   segmenter: Segmenter | None = None, progress: Progress = False, fit: PairFit | None = None,
                   cache: dict | None = None, model=None) -> TrackingResult:
    """Run one mode on one sequence under ``config`` (`TrackerConfig`; defaults when None).

    Objects may stand where the configuration names: ``evidence`` (an `evidence.Evidence` of ``seq``; by default
    the one ``[fusion] evidence`` and the sequence's inputs choose), ``segmenter`` (`segmenters.Segmenter`) makes
    the recovered masks (given, with depth evidence, the object's fused points; with box evidence, its box size,
    ``PredictedObject.dims``), ``model`` (a `core.motion_model.MotionModel`) predicts the ends' motions instead
    of ``[merging] motion_model``'s, ``fit`` fits the frame pairs (`benchmarks/pipeline_speed.py` passes the
    released per-pair scipy loop).

    ``cache``, a dict kept by the caller, lets several modes on the same sequence share their stage-1
    tracklets and stage-3 fusion (reused only for equal settings); a reused stage reports the seconds it took
    when it ran, so every mode's timings are those of running it alone.
    """
    enable_compilation_cache()  # before anything compiles: no-op when already on or turned off
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r} (known: {', '.join(MODES)})")
    config = config or TrackerConfig()
    models = resolve(config, motion=model)
    fit = batched_fit if fit is None else fit
    cache = {} if cache is None else cache
    if evidence is None:
        evidence = evidence_for(seq, config, models)
        key = (seq.name, evidence.name, evidence.config.tracklets, evidence.config.fusion)
    else:
        key = ("given", id(evidence))
    config = getattr(evidence, "config", config)
    if mode == "oracle" and evidence.name != "depth":
        raise ValueError(f"sequence {seq.name}: mode oracle associates masks to the ground truth's; {evidence.name} evidence cannot "
                         "(track it with --evidence depth, or choose another mode)")
    if mode == "online":
        return track_online(seq, config, evidence, models, segmenter=segmenter, fit=fit, progress=progress)
    clock = Clock()
    motions = merge = None
    recovered: list[RecoveredTracklet] = []
    if mode == "oracle":
        tracklets = oracle_tracklets(seq, config.tracklets)
        clock.lap("tracklets")
    elif mode == "2d":
        if ("tracklets", key) not in cache:
            found = stage1.build(evidence, seq.num_frames, progress=progress, name=seq.name)
            cache[("tracklets", key)] = (evidence, found, time.perf_counter() - clock.start)
        evidence, tracklets, clock.seconds["tracklets"] = cache[("tracklets", key)]
        clock.restart()
    else:
        if ("fused", key, fit) not in cache:
            if ("tracklets", key) in cache:  # stage 1 ran alone before: fuse its tracklets
                cached, found, first = cache[("tracklets", key)]
                clock.restart()
                motions = fusion.fuse(seq, found, cached, fit=fit, progress=progress)
                cache[("fused", key, fit)] = (cached, found, motions, first, time.perf_counter() - clock.start)
            else:
                found, motions, first, third = tracklets_and_motions(seq, evidence, fit=fit, progress=progress)
                cache[("fused", key, fit)] = (evidence, found, motions, first, third)
                cache[("tracklets", key)] = (evidence, found, first)
        evidence, tracklets, motions, clock.seconds["tracklets"], clock.seconds["fusion"] = cache[("fused", key, fit)]
        clock.restart()
        merge = merging.merge_tracklets(tracklets, motions, config.merging, models.motion)
        clock.lap("merging")
        if mode == "full":
            recoverer = evidence.recoverer(tracklets, merge, config.recovery, segmenter)
            recovered = recovery.recover(tracklets, merge, recoverer, config.recovery, progress=progress)
            clock.lap("recovery")
    return _result(seq, mode, config, tracklets, recovered, merge, motions, clock, evidence.name)


def tracklets_and_motions(seq: Sequence, evidence, *, fit: PairFit = batched_fit, progress: Progress = False
                          ) -> tuple[list[Tracklet], dict[int, TrackletMotion], float, float]:
    """Stages 1 and 3 frame by frame together: ``(tracklets, motions, stage-1 seconds, fusion seconds)``.

    The same tracklets as stage 1 alone and the same motions as fusing them after (tested). A frame pair's points
    are gathered right after stage 1 has associated its second frame, so fusion reads that frame's inputs while
    stage 1's read of them is still held (a sequence keeps a few decoded frames). The two stages' seconds are
    told apart by timing stage 1's steps."""
    builder = stage1.TrackletBuilder(evidence)
    stage1_seconds = 0.0
    start = time.perf_counter()

    def groups() -> Iterator[tuple[int, list]]:
        nonlocal stage1_seconds
        previous: list[Tracklet] = []
        for u in steps(range(seq.num_frames), desc=f"tracklets + fusion {seq.name}", unit="frame", progress=progress):
            clock = time.perf_counter()
            builder.step(u)
            stage1_seconds += time.perf_counter() - clock
            if u > 0:  # every pair starting at u - 1, and every one-frame tracklet of u - 1, is known now
                yield u - 1, fusion.frame_entries(previous, u - 1)
            previous = builder.active
        if previous:
            yield seq.num_frames - 1, fusion.frame_entries(previous, seq.num_frames - 1)

    gathered, singles = fusion.gather(evidence, groups())
    clock = time.perf_counter()
    tracklets = builder.finish()
    stage1_seconds += time.perf_counter() - clock
    motions = fusion.fused_motions(tracklets, gathered, singles, evidence, fit)
    return tracklets, motions, stage1_seconds, time.perf_counter() - start - stage1_seconds


def _result(seq: Sequence, mode: str, config: TrackerConfig, tracklets: list[Tracklet], recovered: list[RecoveredTracklet],
            merge: MergeResult | None, motions, clock: Clock, measured_by: str) -> TrackingResult:
    """The result tracks of a run's tracklets (merged and recovered ones included) under the output policy."""
    everything = tracklets + recovered
    track_of = (lambda tr: merge.track_of[tr.id]) if merge is not None else None
    ids: dict = {}
    unconfirmed = to_tracks(everything, seq.name, seq.num_frames, seq.image_size, track_of=track_of, ids_out=ids,
                            reference_offset=seq.calib.reference_offset, depth_of=depth_reader(seq))
    track_ids = {tr.id: ids[track_of(tr) if track_of else tr.id] for tr in everything}
    evidence = track_evidence(everything, track_ids)
    tracks = confirmed_tracks(unconfirmed, evidence, config.confirmation, recovered=fill_entries(recovered, track_ids))
    clock.lap("output")
    return TrackingResult(tracks=tracks, mode=mode, tracklets=tracklets, recovered=recovered, merge=merge, motions=motions,
                          track_ids=track_ids, evidence=evidence, unconfirmed=unconfirmed, seconds=clock.seconds,
                          measured_by=measured_by, provenance=_provenance(seq, config, mode, measured_by))


def _provenance(seq: Sequence, config: TrackerConfig, mode: str, measured_by: str) -> dict:
    from .provenance import provenance

    layout = getattr(seq.source, "layout", None)  # a sequence read from a folder knows its root
    return provenance(config, mode, measured_by, None if layout is None else layout.root)


# ---------------------------------------------------------------------------- the online mode


#: the online mode fits an ended tracklet's pairs in batches of at most this many (a fit's rounding does not depend on
#: the batch up to this size)
FIT_BATCH = 256


class OnlineRun:
    """The online mode, one frame at a time: the one implementation behind ``track --mode online`` (`track_online`)
    and `stream.OnlineTracker`.

    ``seq`` holds the frames given so far (a `host.sequence.Sequence`, or the stream's frame buffer); after frame t
    is in it, `step` (t) runs every stage on it: stage 1's `tracklets.TrackletBuilder`; the points of each
    tracklet's newest frame pair and the first-frame points of the new tracklets (one `evidence.Evidence.pair_points`
    call for both); for each tracklet that ended at t - 1, its pairs filtered and fitted in one batch, its fused
    motion, its ends and their predictions; `merging.OnlineMerger`'s linking and filling of frame t (and of the
    frames not yet reported of a gap a link closes, settled again); the frame's entries made non-overlapping and
    numbered; and the output policy on what is known ``delay`` frames later.  `step`
    returns the records of frame ``t - delay`` (none for the first ``delay`` frames), `finish` the last ``delay``.
    A frame that ends long tracklets costs more than one that ends none (docs/api.md gives the figures).

    Memory is bounded: the inputs of the last few frames, the active tracklets' masks and their pairs' points
    (at most ``max_points`` a pair), the ends of tracklets that may still be merged.  With ``keep`` it keeps what a whole-sequence result holds beside its
    tracks (every tracklet, fused motion and record before the policy) for `result`.
    """

    def __init__(self, seq, config: TrackerConfig, evidence, models: Models, *, segmenter: Segmenter | None = None,
                 fit: PairFit = batched_fit, keep: bool = False):
        self.seq, self.config, self.evidence, self.fit, self.keep = seq, config, evidence, fit, keep
        self.builder = stage1.TrackletBuilder(evidence)
        self.merge = MergeResult(model=models.motion)
        recoverer = evidence.recoverer([], self.merge, config.recovery, segmenter)
        self.merger = merging.OnlineMerger(self.merge, config.merging, config.recovery, recoverer, whole_centres=evidence.whole_objects)
        self.horizon = merging.extrapolation_steps(config.merging, config.recovery.max_extension)
        self.delay = max(config.confirmation.online_delay(c) for c in CLASSES)
        self.depth_of = depth_reader(seq)
        self.pairs: dict[int, list[PairToFit]] = {}  # tracklet id -> its frame pairs' points, fitted when it ends
        self.singles: dict[int, np.ndarray] = {}  # each active tracklet's first-frame points (a one-frame tracklet's fused points)
        self.starts: dict[int, object] = {}  # tracklet id -> its start as an online tracker knows it
        self.ids: dict[int, int] = {}  # track key (root tracklet id) -> output id
        self.track_evidence: dict[int, list] = {}  # output id -> [class id, detected frames, their scores, their masks' pixels]
        self.frames: dict[int, _Frame] = {}  # frames not yet reported
        self.emitted = 0
        self.motions: dict[int, TrackletMotion] = {}  # with keep: every fused motion
        self.unconfirmed: list[TrackRecord] = []  # with keep: every record before the policy
        self.clock = Clock()
        self.finished = False

    def step(self, t: int) -> list[TrackRecord]:
        """Track frame t (the next frame of ``seq``); the records of the frames that became final, in order."""
        clock = self.clock
        clock.restart()
        previous = list(self.builder.active)
        self.builder.step(t)
        new = [tr for tr in self.builder.active if tr.start == t]
        clock.lap("tracklets")
        first = self._project(t, previous, new)
        self._ends([tr for tr in previous if tr.frames[-1] != t], new, first)
        clock.lap("fusion")
        fills = self.merger.step(t, new, open_from=self.emitted)
        clock.lap("merging+recovery")
        for f in sorted({fill.frame for _, fill in fills if fill.frame < t}):  # a gap a link closed, not yet reported
            self._settle(f, [_fill_entry(track, fill) for track, fill in fills if fill.frame == f])
        self._frame(t, [(track, fill) for track, fill in fills if fill.frame == t])
        out = self._emit(t - self.delay)
        clock.lap("output")
        return out

    def finish(self) -> list[TrackRecord]:
        """The records of the frames not yet reported (the last ``delay`` frames); the run takes no more frames."""
        self.finished = True
        out = self._emit(self.seq.num_frames - 1)
        if self.keep:  # the motions of the tracklets still active (for the details; they decide nothing now)
            rest = [tr for tr in self.builder.active if tr.id in self.pairs or tr.id in self.singles]
            self.motions.update(self._fused(rest))
        return out

    def result(self, records: list[TrackRecord], mode: str = "online") -> TrackingResult:
        """The whole run as a `TrackingResult` (``keep``), its tracks ``records`` (what `step` and `finish` returned)."""
        seq = self.seq
        tracklets = self.builder.finish()
        recovered = self.merger.finish(tracklets, max((tr.id for tr in tracklets), default=0) + 1)
        track_ids = {tr.id: self.ids[self.merge.track_of[tr.id]] for tr in tracklets + recovered}
        evidence = {tid: _track_evidence(found) for tid, found in self.track_evidence.items()}
        made = _provenance(seq, self.config, mode, self.evidence.name)
        return TrackingResult(tracks=Tracks(seq.name, seq.num_frames, tuple(records)), mode=mode, tracklets=tracklets,
                              recovered=recovered, merge=self.merge, motions=self.motions, track_ids=track_ids, evidence=evidence,
                              unconfirmed=Tracks(seq.name, seq.num_frames, tuple(self.unconfirmed)), seconds=dict(self.clock.seconds),
                              measured_by=self.evidence.name, provenance=made)

    def _project(self, t: int, previous: list[Tracklet], new: list[Tracklet]) -> dict[int, np.ndarray]:
        """Frame t's world points in one call: those of the frame pairs (t - 1, t) of the tracklets active at t - 1
        (kept until their tracklet ends), and the first-frame points of the tracklets starting at t (returned by
        tracklet id)."""
        # a one-frame tracklet's fused points are its first frame's: the pairs leave them out
        groups = [(t - 1, [e for e in fusion.frame_entries(previous, t - 1) if e[3] is not None])] if t > 0 else []
        groups.append((t, [(t, tr.id, tr, None) for tr in sorted(new, key=lambda tr: tr.id)]))
        first: dict[int, np.ndarray] = {}
        for pair in self.evidence.pair_points(groups, first):
            self.pairs.setdefault(pair.tracklet.id, []).append(pair)
        return first

    def _fit_pairs(self, pairs: list[PairToFit]) -> list[tuple]:
        """``(pair, fit row, src, dst, inliers)`` of each pair: the filter and the fit, as whole-sequence fusion does
        them, in batches of at most `FIT_BATCH` pairs."""
        evidence, rows = self.evidence, []
        for a in range(0, len(pairs), FIT_BATCH):
            kept, src, dst, inliers = evidence.padded(pairs[a:a + FIT_BATCH], streaming=True)
            fit = self.fit(src, dst, inliers, evidence.information(kept, src, dst, inliers), evidence.fit_config)
            rows += [(pair, jax.tree_util.tree_map(lambda v: np.asarray(v)[k], fit), src[k], dst[k], inliers[k])
                     for k, pair in enumerate(kept)]
        return rows

    def _ends(self, ended: list[Tracklet], new: list[Tracklet], first: dict[int, np.ndarray]) -> None:
        """The fused motions and ends of the tracklets that ended, and their forward predictions; the starts
        of the ``new`` tracklets (their first points' centre), whose covariances come in the same call."""
        unlinked = [tr for tr in ended if tr.id not in self.starts]  # no first-frame centre: never linked or filled
        if self.keep and unlinked:
            self.motions.update(self._fused(unlinked))
        for tr in unlinked:
            self.pairs.pop(tr.id, None)
            self.singles.pop(tr.id, None)
        ended = [tr for tr in ended if tr.id in self.starts]
        starting = [(tr, centre) for tr in new if (centre := self.evidence.first_centre(tr, first[tr.id])) is not None]
        # the motions' centre covariances come from the call that gives the new tracklets' too
        motions = self._fused(ended, covariances=False) if ended else {}
        started = self.evidence.centre_covariances(list(motions.values()), starting, ends_only=True)
        config = self.config.merging
        for (tr, centre), cov in zip(starting, started):
            self.singles[tr.id] = first[tr.id]
            self.starts[tr.id] = merging.first_frame_end(tr.start, centre, cov, first[tr.id], config, self.evidence.whole_object(tr))
            self.merge.ends[tr.id] = TrackletEnds(tr.id, tr.class_id, self.starts[tr.id], None)
        if not ended:
            return
        if self.keep:
            self.motions.update(motions)
        for tr in ended:
            self.singles.pop(tr.id, None)
        ends = merging.tracklet_ends(ended, motions, config, self.merge.model, starts=False)
        for tr in ended:
            start = self.starts.pop(tr.id)
            if tr.id in ends:
                ends[tr.id].start = start
            else:  # no 3D centre at all: not an end merging can use
                self.merge.ends.pop(tr.id, None)
        self.merge.ends.update(ends)
        self.merge.extrapolations.update(merging.extrapolate_ends(ends, self.horizon, self.merge.model))

    def _fused(self, ended: list[Tracklet], covariances: bool = True) -> dict[int, TrackletMotion]:
        """The tracklets' motions from their pairs, filtered and fitted now in one batch, as whole-sequence fusion
        makes them."""
        rows = self._fit_pairs([pair for tr in ended for pair in self.pairs.pop(tr.id, [])])
        padded = bucket(len(rows), 64)
        shape = rows[0][2].shape if rows else (1, 3)
        src, dst = np.zeros((padded,) + shape, np.float32), np.zeros((padded,) + shape, np.float32)
        inliers = np.zeros((padded, shape[0]), bool)
        for k, (_, _, a, b, keep) in enumerate(rows):
            src[k], dst[k], inliers[k] = a, b, keep
        fits = fusion.stacked_fits([r[1] for r in rows], padded)
        return fusion.fused_motions(ended, ([r[0] for r in rows], src, dst, inliers), self.singles, self.evidence, fits, covariances)

    def _frame(self, t: int, fills: list) -> None:
        """Frame t's entries (its tracklets' detections, then ``fills``: ``(track, fill entry)``) made
        non-overlapping and numbered (`_settle`)."""
        entries = []
        for tr in sorted(self.builder.active, key=lambda tr: (tr.start, tr.id)):
            if tr.frames[-1] == t:
                box3d = tr.boxes3d[-1] if tr.boxes3d else None
                entries.append(_Entry(tr.scores[-1], self.merge.track_of[tr.id], tr.class_id, tr.masks[-1], tr.boxes[-1], box3d))
        entries += [_fill_entry(track, fill) for track, fill in sorted(fills, key=lambda f: f[0].root)]
        self._settle(t, entries)
        for e in entries:  # each detection is its track's evidence, once (a frame may be settled again)
            if e.fill is None:
                found = self.track_evidence.setdefault(self.ids[e.key], [e.class_id, [], [], []])
                found[1].append(t)
                found[2].append(e.score)
                found[3].append(np.nan if e.mask is None else mask_area(e.mask))

    def _settle(self, t: int, added: list) -> None:
        """Frame t's records from its entries so far and ``added``: made non-overlapping (`output.separated_rles`,
        as `output.to_tracks`) and numbered.  Fills a link adds to a frame not yet reported settle it again."""
        h, w = self.seq.image_size
        offset = self.seq.calib.reference_offset
        for key in sorted({e.key for e in added if e.key not in self.ids}, key=str):
            self.ids[key] = len(self.ids) + 1
        frame = self.frames.setdefault(t, _Frame())
        frame.entries += added
        frame.records, frame.fills = [], {}
        entries = sorted(frame.entries, key=lambda e: -e.score)
        for e, mask in zip(entries, separated_rles([e.mask for e in entries], (h, w), self.depth_of, t)):
            tid = self.ids[e.key]
            if e.mask is not None and mask is None:
                continue  # every pixel went to other masks
            frame.records.append(TrackRecord(t, tid, e.class_id, e.score, e.box, mask, (h, w), reference_box3d(e.box3d, offset)))
            if e.fill is not None:
                frame.fills[tid] = e.fill
        frame.records.sort(key=lambda r: r.track_id)

    def _emit(self, last: int) -> list[TrackRecord]:
        """The records of frames ``emitted .. last`` under the output policy, judged on what is known now."""
        out = []
        evidence = {}  # the evidence of the tracks in these frames (a track whose every detection lost its pixels has some)
        for t in range(self.emitted, last + 1):
            frame = self.frames.pop(t, _Frame())
            records = frame.records
            if self.keep:
                self.unconfirmed += records
            for r in records:
                if r.track_id not in evidence:
                    evidence[r.track_id] = _track_evidence(self.track_evidence.get(r.track_id, (r.class_id, [], [], [])))
            if records:
                is_fill = np.array([r.track_id in frame.fills for r in records], bool)
                features = np.full((len(records), len(FILL_FEATURES)), np.nan)
                for i in np.flatnonzero(is_fill):
                    features[i] = frame.fills[records[i].track_id]
                keep = reported(np.full(len(records), t), np.array([r.track_id for r in records]), evidence,
                                self.config.confirmation, online=True, recovered=is_fill, features=features,
                                areas=mask_areas(records))
                out += [r for r, k in zip(records, keep) if k]
            self.emitted = t + 1
        return out


def _track_evidence(found) -> TrackEvidence:
    """`OnlineRun.track_evidence`'s ``[class id, detected frames, their scores, their masks' pixels]`` as arrays."""
    class_id, frames, scores, areas = found
    return TrackEvidence(class_id, np.asarray(frames, int), np.asarray(scores, float), np.asarray(areas, float))


class _Entry:
    """One entry of a frame before the output policy: a tracklet's detection or a fill."""

    __slots__ = ("score", "key", "class_id", "mask", "box", "box3d", "fill")

    def __init__(self, score, key, class_id, mask, box, box3d=None, fill=None):
        self.score, self.key, self.class_id, self.mask, self.box, self.box3d, self.fill = score, key, class_id, mask, box, box3d, fill


def _fill_entry(track, fill) -> _Entry:
    """A fill of a track (`merging.OnlineTrack`) as a frame's entry."""
    return _Entry(0.0, track.root, track.last.class_id, fill.mask, tuple(float(v) for v in fill.box), fill.box3d, fill.features)


class _Frame:
    """A frame's entries, its records before the output policy, and its fills' features by track id."""

    def __init__(self):
        self.entries: list[_Entry] = []
        self.records: list[TrackRecord] = []
        self.fills: dict[int, np.ndarray] = {}


def track_online(seq: Sequence, config: TrackerConfig, evidence, models: Models, *, segmenter: Segmenter | None = None,
                 fit: PairFit = batched_fit, progress: Progress = False) -> TrackingResult:
    """The online mode over a whole sequence: `OnlineRun` fed its frames in turn (what `stream.OnlineTracker`
    does with frames as they come), kept whole for the result."""
    run = OnlineRun(seq, config, evidence, models, segmenter=segmenter, fit=fit, keep=True)
    records = []
    for t in steps(range(seq.num_frames), desc=f"online {seq.name}", unit="frame", progress=progress):
        records += run.step(t)
    records += run.finish()
    return run.result(records)


# ---------------------------------------------------------------------------- one stage with a default evidence


def _evidence(seq: Sequence, config: TrackerConfig, evidence, models: Models | None = None):
    return evidence if evidence is not None else evidence_for(seq, config, models or resolve(config))


def _config(config) -> TrackerConfig:
    """A whole configuration from a stage's section (or None: the defaults)."""
    if config is None or isinstance(config, TrackerConfig):
        return config or TrackerConfig()
    sections = {TrackletConfig: "tracklets", FusionConfig: "fusion", MergeConfig: "merging", RecoveryConfig: "recovery"}
    return TrackerConfig().replace(**{sections[type(config)]: config})


def build_tracklets(seq: Sequence, config=None, *, evidence=None, progress: Progress = False) -> list[Tracklet]:
    """Stage 1 over a whole sequence (``config``: a `TrackletConfig` or a `TrackerConfig`; ``evidence`` by default
    the one the configuration and the sequence's inputs choose)."""
    return stage1.build(_evidence(seq, _config(config), evidence), seq.num_frames, progress=progress, name=seq.name)


def fuse(seq: Sequence, tracklets: list[Tracklet], config=None, *, evidence=None, fit: PairFit = batched_fit,
         progress: Progress = False) -> dict[int, TrackletMotion]:
    """Stage 3 for every tracklet of a sequence (``config``: a `FusionConfig` or a `TrackerConfig`)."""
    return fusion.fuse(seq, tracklets, _evidence(seq, _config(config), evidence), fit=fit, progress=progress)


def frame_pairs(seq: Sequence, tracklets: list[Tracklet], config=None, *, evidence=None) -> list:
    """Every frame pair of the tracklets with its corresponding points (`records.PairToFit`, before any filter), as
    stage 3 gathers them (``config``: a `FusionConfig` or a `TrackerConfig`)."""
    return list(_evidence(seq, _config(config), evidence).pair_points(fusion.pair_groups(tracklets), {}))


def fuse_with_tracklets(seq: Sequence, tracklet_config: TrackletConfig | None = None, fusion_config: FusionConfig | None = None, *,
                        evidence=None, fit: PairFit = batched_fit, progress: Progress = False):
    """Stages 1 and 3 together (`tracklets_and_motions`): ``(tracklets, motions, stage-1 seconds, fusion seconds)``."""
    config = TrackerConfig().replace(tracklets=tracklet_config or TrackletConfig(), fusion=fusion_config or FusionConfig())
    return tracklets_and_motions(seq, _evidence(seq, config, evidence), fit=fit, progress=progress)


def merge_tracklets(tracklets: list[Tracklet], motions: dict[int, TrackletMotion], config: MergeConfig | None = None,
                    model=None) -> MergeResult:
    """Stage 4 offline; ``model`` (a `core.motion_model.MotionModel`) replaces the one ``config.motion_model`` names."""
    from .motion_files import load

    config = config or MergeConfig()
    return merging.merge_tracklets(tracklets, motions, config, load(config.motion_model, config) if model is None else model)


def recover(seq: Sequence, tracklets: list[Tracklet], merge: MergeResult, config: RecoveryConfig | None = None,
            segmenter: Segmenter | None = None, *, evidence=None, progress: Progress = False) -> list[RecoveredTracklet]:
    """Stage 5 offline: the merged tracks' recovered entries (``segmenter`` makes their masks)."""
    config = config or RecoveryConfig()
    evidence = _evidence(seq, TrackerConfig().replace(recovery=config), evidence)
    return recovery.recover(tracklets, merge, evidence.recoverer(tracklets, merge, config, segmenter), config, progress=progress)
