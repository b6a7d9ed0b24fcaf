"""One sequence through the tracker, in any of its modes, with per-stage timings.

Modes (the paper's Table I; docs/tracking.md):

- ``oracle``: detections associated to the ground truth (the upper bound);
- ``2d``: stage-1 tracklets only;
- ``nofill``: + 3D fusion and merging (stages 3-4), no recovery;
- ``full``: + missing-detection recovery (stage 5);
- ``online``: forward-only merging and filling of the current frame.

Every mode reports only the tracks its output policy confirms (`confirmation`:
enough detections with a high enough mean score; online with a stated delay).

MOT (box) results are the same tracks' boxes without the recovered entries
(KITTI boxes are amodal; the paper does no recovery in MOT mode).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.compilation import enable_compilation_cache
from ..host.progress import Progress
from ..host.sequence import Sequence, Tracks, evidence_for
from .config import MODES, TrackerConfig
from .confirmation import TrackEvidence, confirmed_tracks, track_evidence
from .fusion import PairFit, TrackletMotion, batched_fit, fuse, fuse_with_tracklets
from .merging import MergeResult, merge_tracklets
from .online import track_online
from .oracle import oracle_tracklets
from .output import depth_reader, to_tracks
from .recovery import Segmenter, recover
from .tracklets import Tracklet, build_tracklets


@dataclass
class TrackingResult:
    """Everything one run produced: the result tracks and what led to them."""

    tracks: Tracks
    mode: str
    tracklets: list[Tracklet]
    recovered: list[Tracklet]
    merge: MergeResult | None
    motions: dict[int, TrackletMotion] | None
    track_ids: dict[int, int]  # tracklet id (recovered ones included) -> track id (reported or not)
    evidence: dict[int, TrackEvidence]  # track id -> its detections, what the output policy judged
    unconfirmed: Tracks  # every track, before the output policy
    seconds: dict[str, float] = field(default_factory=dict)  # per stage
    measured_by: str = "depth"  # the evidence the run used (`FusionConfig.evidence`): "depth", "boxes" or "both"
    provenance: dict | None = None  # what made it (`provenance.provenance`): version, git, configuration, mode, inputs

    def box_tracks(self) -> Tracks:
        """What MOT (box) mode reports: with depth evidence the tracks without recovered entries (a recovered
        mask's box is its visible part, KITTI's boxes are amodal); with box evidence every reported entry
        (a recovered box is the projection of a whole 3D box)."""
        if self.measured_by == "boxes":
            return self.tracks
        recovered = fill_entries(self.recovered, self.track_ids)
        kept = tuple(r for r in self.tracks.records if (r.frame, r.track_id) not in recovered)
        return Tracks(self.tracks.sequence, self.tracks.num_frames, kept)


def fill_entries(recovered: list[Tracklet], track_ids: dict[int, int]) -> dict[tuple[int, int], np.ndarray]:
    """The (frame, track id) of every recovered entry, and its `confirmation.FILL_FEATURES`."""
    return {(f, track_ids[tr.id]): x for tr in recovered for f, x in zip(tr.frames, tr.fill_features)}


def track_sequence(seq: Sequence, mode: str = "full", config: TrackerConfig | None = None, *, segmenter: Segmenter | None = None,
                   progress: Progress = False, fit: PairFit | None = None, cache: dict | None = None, model=None) -> TrackingResult:
    """Run one mode on one sequence under ``config`` (`TrackerConfig`; defaults when None).

    Objects may stand where the configuration names: ``segmenter`` (`recovery.Segmenter`) makes the
    recovered masks (given, with depth evidence, the object's fused points; with box evidence, its box
    size, ``PredictedObject.dims``), ``model`` (a `core.motion_model.MotionModel`) predicts the ends' motions instead
    of ``[merging] motion_model``'s, ``fit`` fits the frame pairs.

    ``fit`` replaces the batched se(2) fit (`fusion.fuse`; `benchmarks/pipeline_speed.py`
    passes the released per-pair scipy loop).
    ``cache``, a dict kept by the caller, lets several modes on the same
    sequence share their stage-1 tracklets and stage-3 fusion (reused only
    for equal settings); a reused stage reports the seconds it took when it ran,
    so every mode's timings are those of running it alone.
    """
    enable_compilation_cache()  # before anything compiles: no-op when already on or turned off
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r} (known: {', '.join(MODES)})")
    config = config or TrackerConfig()
    evidence = resolve_evidence(seq, config.fusion.evidence)
    if evidence == "boxes":
        return _track_boxes(seq, mode, config.for_evidence("boxes"), progress, fit, {} if cache is None else cache, model, segmenter)
    seconds: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        seconds[name] = now - clock
        clock = now

    cache = {} if cache is None else cache
    fit = batched_fit if fit is None else fit
    fused = mode in ("nofill", "full", "online")
    tracklet_key = ("tracklets", seq.name, config.tracklets)
    fusion_key = ("fusion", seq.name, config.tracklets, dataclasses.replace(config.fusion, evidence="depth"), fit)
    if fused and tracklet_key not in cache and fusion_key not in cache:
        # stages 1 and 3 frame by frame together: each frame's inputs decoded once for both
        tracklets, motions, first, third = fuse_with_tracklets(seq, config.tracklets, config.fusion, fit=fit,
                                                              progress=progress)
        cache[tracklet_key], cache[fusion_key] = (tracklets, first), (motions, third)
    if mode == "oracle":
        tracklets = oracle_tracklets(seq, config.tracklets)
        lap("tracklets")
    else:
        if tracklet_key not in cache:
            cache[tracklet_key] = (build_tracklets(seq, config.tracklets, progress=progress), time.perf_counter() - clock)
        tracklets, seconds["tracklets"] = cache[tracklet_key]
        clock = time.perf_counter()
    merge = motions = None
    recovered: list[Tracklet] = []
    if fused:
        if fusion_key not in cache:
            cache[fusion_key] = (fuse(seq, tracklets, config.fusion, fit=fit, progress=progress),
                                 time.perf_counter() - clock)
        motions, seconds["fusion"] = cache[fusion_key]
        clock = time.perf_counter()
        if evidence == "both":
            from .boxes import measure_boxes, with_box_centres

            motions = with_box_centres(tracklets, motions, measure_boxes(seq, config.tracklets, config.fusion))
            seconds["fusion"] += time.perf_counter() - clock
            clock = time.perf_counter()
        if mode == "online":
            merge, recovered = track_online(seq, tracklets, motions, config.merging, config.recovery, segmenter,
                                            fill=True, fusion_config=config.fusion, progress=progress, model=model)
            lap("merging+recovery")
        else:
            merge = merge_tracklets(tracklets, motions, config.merging, model)
            lap("merging")
            if mode == "full":
                recovered = recover(seq, tracklets, merge, config.recovery, segmenter, progress=progress)
                lap("recovery")
    return _result(seq, mode, config, tracklets, recovered, merge, motions, seconds, lap, evidence)


def resolve_evidence(seq: Sequence, requested: str) -> str:
    """The evidence a sequence is tracked from (`FusionConfig.evidence`; `host.sequence.evidence_for` of its inputs)."""
    return evidence_for(requested, seq.inputs)


def _track_boxes(seq: Sequence, mode: str, config: TrackerConfig, progress: Progress, fit: PairFit | None, cache: dict,
                 model=None, segmenter: Segmenter | None = None) -> TrackingResult:
    """`track_sequence` from 3D boxes (`boxes`): stage 1 by 3D distance, the boxes' motions, merging, box recovery."""
    from .boxes import BoxRecoverer, build_box_tracklets, first_frame_boxes, fuse_boxes, measure_boxes, recover_boxes

    if mode == "oracle":
        raise ValueError(f"sequence {seq.name}: mode oracle associates masks to the ground truth's; box evidence has none "
                         "(track it with --evidence depth, or choose another mode)")
    seconds: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        seconds[name] = now - clock
        clock = now

    fit = batched_fit if fit is None else fit
    tracklet_key = ("box tracklets", seq.name, config.tracklets, config.fusion)
    if tracklet_key not in cache:
        frames = measure_boxes(seq, config.tracklets, config.fusion)
        tracklets = build_box_tracklets(frames, config.tracklets, progress=progress, name=seq.name)
        cache[tracklet_key] = (frames, tracklets, time.perf_counter() - clock)
    frames, tracklets, seconds["tracklets"] = cache[tracklet_key]
    motions = None
    if mode != "2d":
        fusion_key = ("box fusion", seq.name, config.tracklets, config.fusion, fit)
        if fusion_key not in cache:
            clock = time.perf_counter()
            cache[fusion_key] = (fuse_boxes(seq, tracklets, frames, config.fusion, fit=fit), time.perf_counter() - clock)
        motions, seconds["fusion"] = cache[fusion_key]
    clock = time.perf_counter()
    merge, recovered = None, []
    if mode != "2d":
        if mode == "online":
            merge, recovered = track_online(seq, tracklets, motions, config.merging, config.recovery, fill=True,
                                            fusion_config=config.fusion, progress=progress, first=first_frame_boxes(motions), model=model,
                                            recoverer=lambda m: BoxRecoverer(seq, tracklets, m, frames, config.recovery, config.fusion,
                                                                               segmenter))
            lap("merging+recovery")
        else:
            merge = merge_tracklets(tracklets, motions, config.merging, model)
            lap("merging")
            if mode == "full":
                recovered = recover_boxes(seq, tracklets, merge, frames, config.recovery, config.fusion, segmenter,
                                          progress=progress)
                lap("recovery")
    return _result(seq, mode, config, tracklets, recovered, merge, motions, seconds, lap, "boxes")


def _result(seq: Sequence, mode: str, config: TrackerConfig, tracklets: list[Tracklet], recovered: list[Tracklet], merge, motions,
            seconds: dict, lap, measured_by: str) -> TrackingResult:
    """The result tracks of a run's tracklets (merged and recovered ones included) under the output policy."""
    everything = tracklets + recovered
    track_of = (lambda tr: merge.track_of[tr.id]) if merge is not None else None
    ids: dict = {}
    unconfirmed = to_tracks(everything, seq.name, seq.num_frames, seq.image_size, track_of=track_of, ids_out=ids,
                            reference_offset=seq.calib.reference_offset, depth_of=depth_reader(seq))
    track_ids = {tr.id: ids[track_of(tr) if track_of else tr.id] for tr in everything}
    evidence = track_evidence(everything, track_ids)
    tracks = confirmed_tracks(unconfirmed, evidence, config.confirmation, online=mode == "online",
                              recovered=fill_entries(recovered, track_ids))
    lap("output")
    from .provenance import provenance

    layout = getattr(seq.source, "layout", None)  # a sequence read from a folder knows its root
    made = provenance(config, mode, measured_by, None if layout is None else layout.root)
    return TrackingResult(tracks, mode, tracklets, recovered, merge, motions, track_ids, evidence, unconfirmed, seconds, measured_by,
                          made)


def details(result: TrackingResult, seq: Sequence) -> dict:
    """What a person or `motsfusion-jax plot` wants beside the result file: per track its
    frames, recovered frames (with their `confirmation.FILL_FEATURES`: ``fills``, one row
    ``[frame, *features]`` per recovered frame) and 3D centres, its detections' scores and
    whether the output policy reported it, the merges, the camera path and the timings."""
    tracks: dict[int, dict] = {}
    reported = {r.track_id for r in result.tracks.records}
    for tr in result.tracklets + result.recovered:
        tid = result.track_ids.get(tr.id)
        if tid is None:
            continue
        entry = tracks.setdefault(tid, {"class_id": tr.class_id, "reported": tid in reported, "frames": [], "recovered_frames": [],
                                        "fills": [], "tracklets": [], "centres": []})
        (entry["recovered_frames"] if tr.recovered else entry["frames"]).extend(int(f) for f in tr.frames)
        if tr.recovered:
            entry["fills"] += [[int(f), *(float(v) for v in x)] for f, x in zip(tr.frames, tr.fill_features)]
        entry["tracklets"].append({"id": tr.id, "start": tr.start, "end": tr.end, "recovered": tr.recovered})
        mo = result.motions.get(tr.id) if result.motions else None
        if tr.recovered:
            entry["centres"] += [[int(f), *c] for f, c in zip(tr.frames, tr.centres)]
        elif mo is not None:
            for f, c in zip(mo.frames, mo.centres):
                if np.all(np.isfinite(c)):
                    entry["centres"].append([int(f), float(c[0]), float(c[1]), float(c[2])])
    for tid, entry in tracks.items():
        ev = result.evidence[tid]
        entry["scores"] = [float(v) for v in ev.scores]  # of the detections, in frame order
        entry["areas"] = [None if np.isnan(v) else int(v) for v in ev.areas]  # their masks' own pixels
        entry["frames"].sort()
        entry["recovered_frames"].sort()
        entry["fills"].sort()
        entry["centres"].sort()
    by_id = {tr.id: tr for tr in result.tracklets}
    links = []
    if result.merge is not None:
        for link in result.merge.links:
            a, b = by_id.get(link.earlier), by_id.get(link.later)
            if a is None or b is None:
                continue
            links.append({"track": result.track_ids[a.id], "earlier": a.id, "later": b.id, "end": a.end, "start": b.start,
                          "distance": link.distance, "kind": link.kind})
    return {
        "sequence": seq.name, "mode": result.mode, "evidence": result.measured_by, "provenance": result.provenance,
        "frames": seq.num_frames,
        "image_size": list(seq.image_size),
        "seconds": result.seconds,
        "camera": [[float(p[0, 3]), float(p[1, 3]), float(p[2, 3])] for p in seq.poses],
        "tracks": {str(k): v for k, v in sorted(tracks.items())},
        "links": links,
    }


def result_files(result: TrackingResult, seq: Sequence, with_boxes: bool = False) -> dict[str, bytes]:
    """The files `track` writes for one sequence, keyed by their path under its results folder, in the
    order they are written: ``boxes/NAME.txt`` with ``with_boxes`` (`TrackingResult.box_tracks`, written
    under ``--boxes-out``), the KITTI MOTS file ``NAME.txt`` where the detections have masks (a sequence
    of 3D boxes alone has none to write), and last ``details/NAME.json`` (for `plot`, and the mark of a
    finished sequence)."""
    import json

    from ..host.formats.mots import mots_text
    from ..host.results import tracking_results_text

    files = {}
    if with_boxes:
        files[f"boxes/{seq.name}.txt"] = tracking_results_text(result.box_tracks()).encode()
    if "masks" in seq.inputs:
        files[f"{seq.name}.txt"] = mots_text(result.tracks.to_mots_records()).encode()
    files[f"details/{seq.name}.json"] = (json.dumps(details(result, seq)) + "\n").encode()
    return files


def write_result_files(files: dict[str, bytes], out: Path, boxes_out: Path | None = None, mots: bool = True) -> None:
    """`result_files` under ``out`` (``boxes/`` under ``boxes_out``; the KITTI MOTS file only with ``mots``), each
    atomically, in their order: the details JSON last, so its presence marks the sequence finished (`track
    --resume` skips exactly those)."""
    from ..host.textfile import write_bytes_atomic

    for key, data in files.items():
        if key.startswith("boxes/"):
            if boxes_out is not None:
                write_bytes_atomic(boxes_out / key.split("/", 1)[1], data)
        elif "/" in key or mots:
            write_bytes_atomic(out / key, data)


def write_result(out: Path, result: TrackingResult, seq: Sequence, boxes_out: Path | None = None, mots: bool = True) -> None:
    """Optionally the boxes, the KITTI MOTS file where there are masks, and the details JSON of one sequence
    (`result_files`), each written atomically, the details last."""
    write_result_files(result_files(result, seq, boxes_out is not None), out, boxes_out, mots)
