"""What one run of the tracker produced (`TrackingResult`), and the files `track` writes of it.

A result's tracks are what the output policy reported; beside them it keeps what led to them (the
tracklets, the merges, the recovered entries, the fused motions, the evidence the policy judged) for the
details file (`details`) that `motsfusion-jax plot` draws and people read.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..host.sequence import Sequence, Tracks
from .confirmation import TrackEvidence
from .records import MergeResult, RecoveredTracklet, Tracklet, TrackletMotion


@dataclass
class TrackingResult:
    """Everything one run produced: the result tracks and what led to them."""

    tracks: Tracks
    mode: str
    tracklets: list[Tracklet]
    recovered: list[RecoveredTracklet]
    merge: MergeResult | None
    motions: dict[int, TrackletMotion] | None
    track_ids: dict[int, int]  # tracklet id (recovered ones included) -> track id (reported or not)
    evidence: dict[int, TrackEvidence]  # track id -> its detections, what the output policy judged
    unconfirmed: Tracks  # every track, before the output policy
    seconds: dict[str, float] = field(default_factory=dict)  # per stage
    measured_by: str = "depth"  # the evidence the run used (`evidence.Evidence.name`): "depth", "boxes" or "both"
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


def fill_entries(recovered: list[RecoveredTracklet], track_ids: dict[int, int]) -> dict[tuple[int, int], np.ndarray]:
    """The (frame, track id) of every recovered entry, and its `confirmation.FILL_FEATURES`."""
    return {(f, track_ids[tr.id]): x for tr in recovered for f, x in zip(tr.frames, tr.fill_features)}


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
