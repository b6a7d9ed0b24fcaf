"""The trackers people use today, on the same detections, written and scored like this project's results.

The `trackers` package (``pip install -e '.[peers]'``: SORT, ByteTrack, OC-SORT,
BoT-SORT, C-BIoU, McByte without its segmentation models) is fed each frame's
detections of one class, after the same per-class score threshold and mask-area
filter as the project's stage 1.  Each detection the peer reports under a
confirmed id carries its own mask; masks are made non-overlapping as the
project's own results are (the higher score wins a pixel).  Scores are
probabilities for both sources (the replay writes PointRCNN's sigmoid), the
units of the peers' thresholds.

Each peer runs with its defaults (``frame_rate=30``, the package's) and with a
small grid; a fold's setting is chosen on the other folds' sequences (best
HOTA + sMOTSA, as `tune.py` chooses the project's output policy), so the
"tuned" rows are held-out figures.  The project's rows are `tune.py`'s held-out
rows; run it first (this script reads ``experiments/results/tune.json`` or
``--out``'s).  Seconds per frame time the peer's ``update`` calls alone.

    python experiments/peers.py [--sources simulated,pointrcnn] [--workers 2] [--out DIR]
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from tqdm import tqdm

import common
from motsfusion_jax.host.workers import worker_pool
import tune

PEERS = ("SORTTracker", "ByteTrackTracker", "OCSORTTracker", "BoTSORTTracker", "CBIoUTracker", "McByteTracker")
# the defaults, and the confirmation length the other peers default to (SORT and OC-SORT wait 3 frames, the rest 2)
ALTERNATIVE = {"SORTTracker": 2, "OCSORTTracker": 2}


def settings(peer: str) -> list[dict]:
    """The options a peer is tried with: its defaults first."""
    return [{}, {"minimum_consecutive_frames": ALTERNATIVE.get(peer, 3)}]
CLASSES = {"simulated": ("car", "pedestrian"), "pointrcnn": ("car",)}
REPORTED_MODES = ("nofill", "full", "online")  # the project's rows (tune.py also scores online-nofill)
COLUMNS = ("HOTA", "DetA", "AssA", "sMOTSA", "MOTSA", "IDS", "FP", "FN")


def setting_name(peer: str, options: dict) -> str:
    return peer.removesuffix("Tracker") + "".join(f"-{k}={v:g}" for k, v in sorted(options.items()))


def run_peer(seq, peer: str, options: dict):
    """One peer over one sequence: the result `Tracks` and the seconds spent in its ``update`` calls."""
    import warnings

    import numpy as np
    import supervision as sv
    import trackers

    from motsfusion_jax.tracking import TrackletConfig, Tracklet, to_tracks
    from motsfusion_jax.tracking.tracklets import CLASSES as CLASS_IDS, filtered_detections

    config = TrackletConfig()
    per_frame = [filtered_detections(seq, t, config) for t in range(seq.num_frames)]
    tracklets: dict = {}
    seconds = 0.0
    for cid in CLASS_IDS:
        tracker = getattr(trackers, peer)(**options)
        for t, dets in enumerate(per_frame):
            mine = [d for d in dets if d[0] == cid]
            scores = np.array([d[1] for d in mine], float)
            boxes = np.array([d[2] for d in mine], float).reshape(-1, 4)
            detections = sv.Detections(xyxy=boxes, confidence=scores, data={"index": np.arange(len(mine))})
            start = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "frame is ignored": these peers do no camera-motion compensation without images
                out = tracker.update(detections)
            seconds += time.perf_counter() - start
            for tid, j in zip(out.tracker_id, out.data.get("index", [])):
                if tid < 0:
                    continue  # not (yet) confirmed: the peer does not report it
                tr = tracklets.setdefault((cid, int(tid)), Tracklet(len(tracklets) + 1, cid))
                tr.add(t, mine[int(j)])
    tracks = to_tracks(list(tracklets.values()), seq.name, seq.num_frames, seq.image_size)
    return tracks, seconds


def _one_sequence(data: str, seq_name: str, source: str, results: str) -> tuple[str, dict, dict]:
    """Every peer setting on one sequence: raw TrackEval results per (setting, class), the occlusion gaps
    it bridged per (setting, class, "gaps"), and the update seconds."""
    from motsfusion_jax.evaluation.merges import bridged_gaps
    from motsfusion_jax.evaluation.mots import CLASS_NAMES, load_sequence, sequence_metrics
    from motsfusion_jax.host.sequence import Sequence

    seq = Sequence.load(data, seq_name)
    gaps = common.occlusion_gaps(data, seq_name)
    raw, seconds = {}, {}
    for peer, options in ((peer, options) for peer in PEERS for options in settings(peer)):
        name = setting_name(peer, options)
        tracks, seconds[name] = run_peer(seq, peer, options)
        path = Path(results) / name / f"{seq_name}.txt"
        tracks.write_mots(path)
        frames = load_sequence(Path(data) / "instances_txt" / f"{seq_name}.txt", path, seq.num_frames)
        for cid, cls in CLASS_NAMES.items():
            if cls in CLASSES[source]:
                raw[(name, cls)] = sequence_metrics(frames, cid)
                raw[(name, cls, "gaps")] = bridged_gaps(frames, gaps, cid)
    return seq_name, raw, {"frames": seq.num_frames, **seconds}


def _project_gaps(data: str, results: str, seq_name: str, picks: dict) -> tuple[str, dict]:
    """The gaps the project's result bridges on one sequence under ``picks[(mode, class)]`` (its held-out policy)."""
    from motsfusion_jax.evaluation.merges import bridged_gaps
    from motsfusion_jax.evaluation.mots import CLASS_NAMES

    class_ids = {name: cid for cid, name in CLASS_NAMES.items()}
    gaps = common.occlusion_gaps(data, seq_name)
    out = {}
    for mode in {m for m, _ in picks}:
        _, apply = tune.policy_results(data, results, seq_name, mode)
        for (m, cls), setting in picks.items():
            if m == mode:
                out[(mode, cls)] = bridged_gaps(apply(cls, setting), gaps, class_ids[cls])
    return seq_name, out


def main(argv=None) -> int:
    from motsfusion_jax.evaluation.mots import combined

    args, seqs = common.fold_arguments(__doc__.split("\n\n")[0], "peers.py", argv)
    try:
        import trackers  # noqa: F401
    except ImportError:
        sys.exit("the peers need the `trackers` package: pip install -e '.[peers]'")
    tune_json = args.out / "tune.json"
    common.check_root(args.kitti_root, seqs)
    report = {"command": common.command_line(), "folds": [list(f) for f in common.FOLDS]}
    rows = []
    for source in args.sources.split(","):
        data = common.render(args, seqs, "stereo", source)
        results = args.work / "results" / f"peers-{data.name}"
        grid, timing = {}, {}
        with worker_pool(args.workers) as pool:
            jobs = [pool.submit(_one_sequence, str(data), s, source, str(results)) for s in seqs]
            for job in tqdm(jobs, desc=f"peers on {data.name}", unit="seq"):
                seq, raw, seconds = job.result()
                grid[seq], timing[seq] = raw, seconds
        frames = sum(t["frames"] for t in timing.values())
        if not tune_json.is_file():
            sys.exit(f"{tune_json} is missing: run python experiments/tune.py --out {args.out} (the project's rows)")
        ours = json.loads(tune_json.read_text())
        # the project's held-out policy per sequence: the pick of the fold that holds it out
        held = {s: {(mode, cls): (tune.setting_from_json(pick) if mode in tune.WITHOUT_FILLS else tune.unfilled(pick))
                    for cls in CLASSES[source] for mode in REPORTED_MODES
                    for fold, pick in zip(common.FOLDS, ours[source]["chosen"][cls]["per_fold"]) if s in fold}
                for s in seqs}
        unconfirmed = args.work / "results" / f"{data.name}-unconfirmed"
        with worker_pool(args.workers) as pool:
            jobs = [pool.submit(_project_gaps, str(data), str(unconfirmed), s, held[s]) for s in seqs]
            project_gaps = dict(job.result() for job in tqdm(jobs, desc=f"project's gaps on {data.name}", unit="seq"))
        report[source] = {}
        for cls in CLASSES[source]:
            for peer in PEERS:
                names = [setting_name(peer, o) for o in settings(peer)]
                ms = 1e3 * sum(t[names[0]] for t in timing.values()) / frames
                default = combined({s: grid[s][(names[0], cls)] for s in seqs})
                picks = [common.best_setting(grid, [s for s in seqs if s not in fold], names, lambda n: (n, cls))
                         for fold in common.FOLDS]
                tuned = common.held_out(grid, picks, lambda n: (n, cls))
                gaps_default = [grid[s][(names[0], cls, "gaps")] for s in seqs]
                gaps_tuned = [grid[s][(pick, cls, "gaps")] for fold, pick in zip(common.FOLDS, picks) for s in fold]
                report[source].setdefault(cls, {})[peer] = {"defaults": default, "tuned_held_out": tuned, "picks": picks,
                                                            "ms_per_frame": ms, "gaps_defaults": gaps_default,
                                                            "gaps_tuned_held_out": gaps_tuned}
                name = peer.removesuffix("Tracker")
                rows.append([source, cls, f"{name} (defaults)"] + [default[k] for k in COLUMNS] + [common.gap_cell(gaps_default), ms])
                rows.append([source, cls, f"{name} (tuned on other folds)"] + [tuned[k] for k in COLUMNS] + [common.gap_cell(gaps_tuned), ms])
            for mode in REPORTED_MODES:
                m = ours[source]["held_out"][cls][mode]
                gaps = [project_gaps[s][(mode, cls)] for s in seqs]
                report[source].setdefault(cls, {})[f"project-{mode}"] = {"gaps_held_out": gaps}
                rows.append([source, cls, f"this project, {mode} (policy chosen on other folds)"] + [m[k] for k in COLUMNS]
                            + [common.gap_cell(gaps), "-"])
    notes = [f"KITTI replay of the twelve training sequences, stereo depth; the peers see the same detections as the project.",
             f"Command: `{common.command_line()}`.",
             "Held-out: a fold's setting (peers) or output policy (this project) is chosen on the other nine sequences. "
             "ms/frame: the peers' update calls with their default settings, both classes (this project's seconds per frame are in method_ablation.md). "
             "IDS is TrackEval's CLEAR count (MOTChallenge definition, IDS*), which also counts a switch across a gap. "
             "Gaps bridged: full-occlusion gaps of a ground-truth object (the replay's `generator/SEQ.json`) whose last mask "
             "before and first after the gap the result holds (IoU >= 0.5), and how many of those carry the same id on both sides."]
    common.write_table(args.out / "peers.md", "Peer trackers on the same detections (KITTI replay)",
                       ["detections", "class", "tracker", *COLUMNS, "gaps bridged", "ms/frame"], rows, notes)
    common.save_json(args.out / "peers.json", report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
