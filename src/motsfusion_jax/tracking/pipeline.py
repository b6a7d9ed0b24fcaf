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

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..host.progress import Progress
from ..host.sequence import Sequence, Tracks
from .config import load_config
from .confirmation import TrackEvidence, confirmed_tracks, track_evidence
from .fusion import PairFit, TrackletMotion, batched_fit, fuse, fuse_with_tracklets
from .merging import MergeResult, merge_tracklets
from .online import track_online
from .oracle import oracle_tracklets
from .output import to_tracks
from .recovery import Segmenter, recover
from .tracklets import Tracklet, build_tracklets

MODES = ("oracle", "2d", "nofill", "full", "online")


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

    def box_tracks(self) -> Tracks:
        """The tracks without recovered entries: what MOT (box) mode reports."""
        recovered = fill_entries(self.recovered, self.track_ids)
        kept = tuple(r for r in self.tracks.records if (r.frame, r.track_id) not in recovered)
        return Tracks(self.tracks.sequence, self.tracks.num_frames, kept)


def fill_entries(recovered: list[Tracklet], track_ids: dict[int, int]) -> dict[tuple[int, int], np.ndarray]:
    """The (frame, track id) of every recovered entry, and its `confirmation.FILL_FEATURES`."""
    return {(f, track_ids[tr.id]): x for tr in recovered for f, x in zip(tr.frames, tr.fill_features)}


def track_sequence(seq: Sequence, mode: str = "full", configs: dict | None = None, *, segmenter: Segmenter | None = None,
                   progress: Progress = False, fit: PairFit | None = None, cache: dict | None = None) -> TrackingResult:
    """Run one mode on one sequence.  ``configs`` is `load_config`'s dict (defaults when None).

    ``fit`` replaces the batched se(2) fit (`fusion.fuse`; `benchmarks/pipeline_speed.py`
    passes the released per-pair scipy loop).
    ``cache``, a dict kept by the caller, lets several modes on the same
    sequence share their stage-1 tracklets and stage-3 fusion (reused only
    for equal settings); a reused stage reports the seconds it took when it ran,
    so every mode's timings are those of running it alone.
    """
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r} (known: {', '.join(MODES)})")
    configs = configs or load_config(None)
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
    tracklet_key = ("tracklets", seq.name, configs["tracklets"])
    fusion_key = ("fusion", seq.name, configs["tracklets"], configs["fusion"], fit)
    if fused and tracklet_key not in cache and fusion_key not in cache:
        # stages 1 and 3 frame by frame together: each frame's inputs decoded once for both
        tracklets, motions, first, third = fuse_with_tracklets(seq, configs["tracklets"], configs["fusion"], fit=fit,
                                                              progress=progress)
        cache[tracklet_key], cache[fusion_key] = (tracklets, first), (motions, third)
    if mode == "oracle":
        tracklets = oracle_tracklets(seq, configs["tracklets"])
        lap("tracklets")
    else:
        if tracklet_key not in cache:
            cache[tracklet_key] = (build_tracklets(seq, configs["tracklets"], progress=progress), time.perf_counter() - clock)
        tracklets, seconds["tracklets"] = cache[tracklet_key]
        clock = time.perf_counter()
    merge = motions = None
    recovered: list[Tracklet] = []
    if fused:
        if fusion_key not in cache:
            cache[fusion_key] = (fuse(seq, tracklets, configs["fusion"], fit=fit, progress=progress),
                                 time.perf_counter() - clock)
        motions, seconds["fusion"] = cache[fusion_key]
        clock = time.perf_counter()
        if mode == "online":
            merge, recovered = track_online(seq, tracklets, motions, configs["merging"], configs["recovery"], segmenter,
                                            fill=True, fusion_config=configs["fusion"], progress=progress)
            lap("merging+recovery")
        else:
            merge = merge_tracklets(tracklets, motions, configs["merging"])
            lap("merging")
            if mode == "full":
                recovered = recover(seq, tracklets, merge, configs["recovery"], segmenter, progress=progress)
                lap("recovery")
    everything = tracklets + recovered
    track_of = (lambda tr: merge.track_of[tr.id]) if merge is not None else None
    ids: dict = {}
    unconfirmed = to_tracks(everything, seq.name, seq.num_frames, seq.image_size, track_of=track_of, ids_out=ids)
    track_ids = {tr.id: ids[track_of(tr) if track_of else tr.id] for tr in everything}
    evidence = track_evidence(everything, track_ids)
    tracks = confirmed_tracks(unconfirmed, evidence, configs["confirmation"], online=mode == "online",
                              recovered=fill_entries(recovered, track_ids))
    lap("output")
    return TrackingResult(tracks, mode, tracklets, recovered, merge, motions, track_ids, evidence, unconfirmed, seconds)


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
        entry["scores"] = [float(v) for v in result.evidence[tid].scores]  # of the detections, in frame order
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
        "sequence": seq.name, "mode": result.mode, "frames": seq.num_frames, "image_size": list(seq.image_size),
        "seconds": result.seconds,
        "camera": [[float(p[0, 3]), float(p[1, 3]), float(p[2, 3])] for p in seq.poses],
        "tracks": {str(k): v for k, v in sorted(tracks.items())},
        "links": links,
    }


def result_files(result: TrackingResult, seq: Sequence, with_boxes: bool = False) -> dict[str, bytes]:
    """The files `track` writes for one sequence, keyed by their path under its results folder, in the
    order they are written: ``details/NAME.json`` (for `plot`), ``boxes/NAME.txt`` with ``with_boxes``
    (MOT mode: no recovered entries; written under ``--boxes-out``) and the KITTI MOTS file ``NAME.txt``."""
    import json

    from ..evaluation.mot import tracking_results_text
    from ..host.formats.mots import mots_text

    files = {f"details/{seq.name}.json": (json.dumps(details(result, seq)) + "\n").encode()}
    if with_boxes:
        files[f"boxes/{seq.name}.txt"] = tracking_results_text(result.box_tracks()).encode()
    files[f"{seq.name}.txt"] = mots_text(result.tracks.to_mots_records()).encode()
    return files


def write_result_files(files: dict[str, bytes], out: Path, boxes_out: Path | None = None) -> None:
    """`result_files` under ``out`` (``boxes/`` under ``boxes_out``), each atomically and the MOTS file
    last: its presence marks the sequence finished (`track --resume` skips exactly those)."""
    from ..host.textfile import write_bytes_atomic

    def target(key: str) -> Path:
        return boxes_out / key.split("/", 1)[1] if key.startswith("boxes/") else out / key

    for key in sorted(files, key=lambda k: "/" not in k):  # the MOTS file (no folder) last
        if key.startswith("boxes/") and boxes_out is None:
            continue
        write_bytes_atomic(target(key), files[key])


def write_result(out: Path, result: TrackingResult, seq: Sequence, boxes_out: Path | None = None) -> None:
    """The details JSON, optionally the boxes, and the KITTI MOTS file of one sequence (`result_files`),
    each written atomically, the MOTS file last."""
    write_result_files(result_files(result, seq, boxes_out is not None), out, boxes_out)
