"""The trackers people use today, on the same detections, written and scored like this project's results.

The `trackers` package (``pip install -e '.[peers]'``: SORT, ByteTrack, OC-SORT,
BoT-SORT, C-BIoU, McByte without its segmentation models) is fed each frame's
detections of one class, after the same per-class score threshold and mask-area
filter as the project's stage 1.  Each detection the peer reports under a
confirmed id carries its own mask; masks are made non-overlapping as the
project's own results are (`output.separate_masks`: the pixels two masks share go to
the one the depth map sees there).  Scores are
probabilities for both sources (the replay writes PointRCNN's sigmoid), the
units of the peers' thresholds.  On PointRCNN's detections AB3DMOT (``ab3dmot.py``,
``pure-ab-3d-mot`` in the same extra) tracks the 3D box of each mask (the replay
writes them beside the masks) with its published settings; each entry it matches
to a detection carries that detection's mask, its predictions of undetected
objects have none.  Its defaults are its ego-motion correction and its mean-logit
track filter; it is also tried without either.

Each peer runs with its defaults (``frame_rate=30``, the package's) and with a
small grid; a fold's setting is chosen on the other folds' sequences (best
HOTA + sMOTSA, as `tune.py` chooses the project's output policy), so the
"tuned" rows are held-out figures.  The grid includes the output floor the
project's policy may choose, no reported mask under ``MASK_FLOORS`` pixels,
applied to each setting's result (a peer is tuned with the same means).  The project's rows are `tune.py`'s held-out
rows; run it first (this script reads ``experiments/results/tune.json`` or
``--out``'s).  Seconds per frame time the peer's ``update`` calls alone.

    python experiments/peers.py [--sources simulated,pointrcnn] [--workers 2] [--out DIR]
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import common
import tune
from tqdm import tqdm

from motsfusion_jax.host.workers import worker_pool

PEERS = ("SORTTracker", "ByteTrackTracker", "OCSORTTracker", "BoTSORTTracker", "CBIoUTracker", "McByteTracker")
# the defaults, and the confirmation length the other peers default to (SORT and OC-SORT wait 3 frames, the rest 2)
ALTERNATIVE = {"SORTTracker": 2, "OCSORTTracker": 2}
#: AB3DMOT (``ab3dmot.py``) runs on PointRCNN's 3D boxes, so only where the detections have them
AB3DMOT = "AB3DMOT"
SOURCES_3D = ("pointrcnn",)


def peers_of(source: str) -> tuple[str, ...]:
    return PEERS + ((AB3DMOT,) if source in SOURCES_3D else ())


def settings(peer: str) -> list[dict]:
    """The options a peer is tried with: its defaults first (AB3DMOT's: its ego-motion correction and track
    filter, as published; then without either and without both)."""
    if peer == AB3DMOT:
        return [{"ego": True, "thresholds": True}, {"ego": True, "thresholds": False}, {"ego": False, "thresholds": True},
                {"ego": False, "thresholds": False}]
    return [{}, {"minimum_consecutive_frames": ALTERNATIVE.get(peer, 3)}]
CLASSES = {"simulated": ("car", "pedestrian"), "pointrcnn": ("car", "pedestrian")}
REPORTED_MODES = ("nofill", "full", "online")  # the project's rows (tune.py also scores online-nofill)
COLUMNS = ("HOTA", "DetA", "AssA", "sMOTSA", "MOTSA", "IDS", "FP", "FN")


#: the minimum mask areas (pixels) each peer setting's result is also scored with, as `tune.MIN_MASK_AREA` for the project
MASK_FLOORS = tuple(a for a in tune.MIN_MASK_AREA if a > 0)
FLOOR_TAG = "-min_mask_area="  # a setting's name with a floor: NAME-min_mask_area=A


def setting_name(peer: str, options: dict) -> str:
    return peer.removesuffix("Tracker") + "".join(f"-{k}={v:g}" for k, v in sorted(options.items()))


def floored(name: str, frames, floors: tuple[int, ...] = MASK_FLOORS) -> list[tuple[str, list]]:
    """A setting's loaded result frames, then the same under each of ``floors``: ``(setting name, frames)``."""
    from motsfusion_jax.evaluation.mots import selected

    areas = tune.frame_areas(frames)
    return [(name, frames)] + [(f"{name}{FLOOR_TAG}{a}", selected(frames, [area >= a for area in areas])) for a in floors]


def load_setting(data: Path, results: Path, name: str, seq: str, num_frames: int) -> list:
    """The result frames of a setting as `floored` names them: a floor's result is its base setting's file, floored."""
    from motsfusion_jax.evaluation.mots import load_sequence

    base, _, floor = name.partition(FLOOR_TAG)
    frames = load_sequence(Path(data) / "instances_txt" / f"{seq}.txt", Path(results) / base / f"{seq}.txt", num_frames)
    return floored(base, frames, (int(floor),))[-1][1] if floor else frames


def setting_names(peer: str) -> list[str]:
    """Every setting of a peer as scored: each of `settings` (its defaults first), then each with a mask floor."""
    names = [setting_name(peer, o) for o in settings(peer)]
    return names + [f"{n}{FLOOR_TAG}{a}" for n in names for a in MASK_FLOORS]


def run_ab3dmot(seq, data: Path, options: dict):
    """AB3DMOT on the sequence folder's PointRCNN files (the 3D box of each of its masks); each entry AB3DMOT
    matched to a detection in its frame carries that detection's mask (by class and 2D box), its predictions
    of undetected objects have none and are not reported.  The result `Tracks` and its track calls' seconds."""
    import ab3dmot
    import numpy as np

    from motsfusion_jax.tracking import Detection, Tracklet, to_tracks
    from motsfusion_jax.tracking.output import depth_reader
    from motsfusion_jax.tracking.records import CLASSES as CLASS_IDS

    h, w = seq.image_size
    class_id = {"Car": CLASS_IDS[0], "Pedestrian": CLASS_IDS[1]}
    dets = [seq.detections(t) for t in range(seq.num_frames)]
    tracklets: dict = {}
    seconds = 0.0
    for cls in ab3dmot.SETTINGS:
        entries, spent, _ = ab3dmot.run_sequence(data, seq.name, cls, options["ego"], options["thresholds"])
        seconds += spent
        for e in entries:
            if e.detection is None:
                continue
            d = dets[e.frame]
            box = np.clip(np.asarray(e.box, float), 0.0, [w, h, w, h])
            same = np.flatnonzero((d.class_ids == class_id[cls]) & np.all(np.abs(d.boxes - box) < 1e-3, axis=1))
            if not same.size:
                continue
            j = int(same[0])
            tr = tracklets.setdefault((cls, e.track_id), Tracklet(len(tracklets) + 1, class_id[cls]))
            if e.frame not in tr.frames:
                tr.add(e.frame, Detection(j, class_id[cls], float(d.scores[j]), tuple(d.boxes[j]), d.masks[j]))
    return to_tracks(list(tracklets.values()), seq.name, seq.num_frames, seq.image_size, depth_of=depth_reader(seq)), seconds


def run_peer(seq, peer: str, options: dict):
    """One peer over one sequence: the result `Tracks` and the seconds spent in its ``update`` calls."""
    import warnings

    import numpy as np
    import supervision as sv
    import trackers

    from motsfusion_jax.tracking import Tracklet, TrackletConfig, to_tracks
    from motsfusion_jax.tracking.output import depth_reader
    from motsfusion_jax.tracking.evidence.depth import filtered_detections
    from motsfusion_jax.tracking.records import CLASSES as CLASS_IDS

    config = TrackletConfig()
    per_frame = [filtered_detections(seq, t, config) for t in range(seq.num_frames)]
    tracklets: dict = {}
    seconds = 0.0
    for cid in CLASS_IDS:
        tracker = getattr(trackers, peer)(**options)
        for t, dets in enumerate(per_frame):
            mine = [d for d in dets if d.class_id == cid]
            scores = np.array([d.score for d in mine], float)
            boxes = np.array([d.box for d in mine], float).reshape(-1, 4)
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
    tracks = to_tracks(list(tracklets.values()), seq.name, seq.num_frames, seq.image_size, depth_of=depth_reader(seq))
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
    for peer, options in ((peer, options) for peer in peers_of(source) for options in settings(peer)):
        name = setting_name(peer, options)
        tracks, seconds[name] = run_ab3dmot(seq, Path(data), options) if peer == AB3DMOT else run_peer(seq, peer, options)
        path = Path(results) / name / f"{seq_name}.txt"
        tracks.write_mots(path)
        frames = load_sequence(Path(data) / "instances_txt" / f"{seq_name}.txt", path, seq.num_frames)
        for variant, kept in floored(name, frames):
            for cid, cls in CLASS_NAMES.items():
                if cls in CLASSES[source]:
                    raw[(variant, cls)] = sequence_metrics(kept, cid)
                    raw[(variant, cls, "gaps")] = bridged_gaps(kept, gaps, cid)
    return seq_name, raw, {"frames": seq.num_frames, **seconds}


def _project_gaps(data: str, results: str, seq_name: str, picks: dict) -> tuple[str, dict]:
    """The gaps the project's result bridges on one sequence under ``picks[key]`` (its held-out policy; a key
    ends with the mode and the class), and its raw metrics there (``(*key, "metrics")``).  Keys with the same
    mode, class and setting (the per-fold pick and the same pick as it ships) are scored once."""
    from motsfusion_jax.evaluation.merges import bridged_gaps
    from motsfusion_jax.evaluation.mots import CLASS_NAMES, sequence_metrics

    class_ids = {name: cid for cid, name in CLASS_NAMES.items()}
    gaps = common.occlusion_gaps(data, seq_name)
    out, scored = {}, {}
    for mode in {key[-2] for key in picks}:
        _, apply = tune.policy_results(data, results, seq_name, mode)
        for key, setting in picks.items():
            if key[-2] != mode:
                continue
            cls = key[-1]
            if (mode, cls, setting) not in scored:
                frames = apply(cls, setting)
                scored[(mode, cls, setting)] = (bridged_gaps(frames, gaps, class_ids[cls]), sequence_metrics(frames, class_ids[cls]))
            out[key], out[(*key, "metrics")] = scored[(mode, cls, setting)]
    return seq_name, out


def shipped_modes(ours: dict, cls: str) -> tuple[str, str, bool]:
    """How a class's policy ships, as `tune.py` wrote it (one source's part of its report): the default mode and
    the online mode (both without fills where recovery did not pay on every held-out fold), and whether the
    online mode has its own thresholds (where they did not pay on every fold it is judged by the offline ones)."""
    modes = ours["shipped_modes"][cls]
    return modes["default"], modes["online"], modes["online_thresholds"]


SMALL = 100  # a sequence with fewer ground-truth masks of a class is not checked for a collapse (one object, a few frames)


def main(argv=None) -> int:
    from motsfusion_jax.evaluation.mots import combined

    args, seqs = common.fold_arguments(__doc__.split("\n\n")[0], "peers.py", argv)
    try:
        import trackers  # noqa: F401
    except ImportError:
        sys.exit("the peers need the `trackers` package: pip install -e '.[peers]'")
    tune_json = args.out / "tune.json"
    common.check_root(args.kitti_root, seqs)
    report = {"command": common.command_line(), "folds": [list(f) for f in common.FOLDS], "collapses": []}
    # the project's rows come from tune.py's report: checked before any peer runs
    if not tune_json.is_file():
        sys.exit(f"{tune_json} is missing: run python experiments/tune.py --out {args.out} (the project's rows)")
    ours = json.loads(tune_json.read_text())
    for source in args.sources.split(","):
        if "shipped_modes" not in ours.get(source, {}):
            sys.exit(f"{tune_json} holds no shipped modes for {source} (an older tune.py, or other --sources): run "
                     f"python experiments/tune.py --sources {args.sources} --out {args.out} again")
    rows, seq_rows = [], []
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
        # the project's held-out policy per sequence: the pick of the fold that holds it out
        held = {s: {(mode, cls): (tune.setting_from_json(pick) if mode in tune.WITHOUT_FILLS else tune.unfilled(pick))
                    for cls in CLASSES[source] for mode in REPORTED_MODES
                    for fold, pick in zip(common.FOLDS, ours[source]["chosen"][cls]["per_fold"]) if s in fold}
                for s in seqs}
        # and as the policy ships, the default and the online mode (`shipped_modes`), each held out
        modes = {cls: shipped_modes(ours[source], cls) for cls in CLASSES[source]}
        shipped = {s: {} for s in seqs}
        for cls, (default_mode, online_mode, own) in modes.items():
            for fold, pick in zip(common.FOLDS, ours[source]["chosen"][cls]["per_fold"]):
                for mode in (default_mode, online_mode):
                    setting = tune.setting_from_json(pick) if mode in tune.WITHOUT_FILLS else tune.unfilled(pick)
                    setting = setting if own or mode != online_mode else tune.offline(setting)
                    for s in fold:
                        shipped[s][("shipped", mode, cls)] = setting
        unconfirmed = args.work / "results" / common.unconfirmed_tag(data, args.evidence)
        with worker_pool(args.workers) as pool:
            jobs = [pool.submit(_project_gaps, str(data), str(unconfirmed), s, {**held[s], **shipped[s]}) for s in seqs]
            project_gaps = dict(job.result() for job in tqdm(jobs, desc=f"project's gaps on {data.name}", unit="seq"))
        report[source] = {}
        for cls in CLASSES[source]:
            held_peers = {}
            for peer in peers_of(source):
                names = setting_names(peer)
                ms = 1e3 * sum(t[names[0]] for t in timing.values()) / frames
                default = combined({s: grid[s][(names[0], cls)] for s in seqs})
                picks = [common.best_setting(grid, [s for s in seqs if s not in fold], names, lambda n: (n, cls))
                         for fold in common.FOLDS]
                tuned = common.held_out(grid, picks, lambda n: (n, cls))
                held_peers[peer] = (tuned, {s: pick for fold, pick in zip(common.FOLDS, picks) for s in fold})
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
            # per sequence: the default and the online mode as shipped against the peer with the best held-out HOTA
            best = max(held_peers, key=lambda peer: held_peers[peer][0]["HOTA"])
            report[source][cls]["per_sequence"] = {}
            default_mode, online_mode, _ = modes[cls]
            for s in seqs:
                mine = combined({s: project_gaps[s][("shipped", default_mode, cls, "metrics")]})
                online = combined({s: project_gaps[s][("shipped", online_mode, cls, "metrics")]})
                theirs = combined({s: grid[s][(held_peers[best][1][s], cls)]})
                truth = mine["TP"] + mine["FN"]
                report[source][cls]["per_sequence"][s] = {"project": mine, "online": online, best: theirs, "ground_truth": truth}
                seq_rows.append([source, cls, s, truth, mine["HOTA"], online["HOTA"], best.removesuffix("Tracker"), theirs["HOTA"],
                                 mine["HOTA"] - theirs["HOTA"], online["HOTA"] - theirs["HOTA"], mine["sMOTSA"], theirs["sMOTSA"]])
                for mode, m in ((default_mode, mine), (online_mode, online)):
                    if truth >= SMALL and m["HOTA"] < theirs["HOTA"] - 5:
                        report["collapses"].append({"source": source, "class": cls, "sequence": s, "mode": mode, "HOTA": m["HOTA"],
                                                    "peer": best, "peer_HOTA": theirs["HOTA"]})
    notes = ["KITTI replay of the twelve training sequences, stereo depth; the peers see the same detections as the project.",
             f"Command: `{common.command_line()}`.",
             "Held-out: a fold's setting (peers) or output policy (this project) is chosen on the other nine sequences. "
             "ms/frame: the peers' update calls with their default settings, both classes (this project's seconds per frame are in method_ablation.md). "
             "IDS is TrackEval's CLEAR count (MOTChallenge definition, IDS*), which also counts a switch across a gap. "
             "Gaps bridged: full-occlusion gaps of a ground-truth object (the replay's `generator/SEQ.json`) whose last mask "
             "before and first after the gap the result holds (IoU >= 0.5), and how many of those carry the same id on both sides."]
    extra = ["", "## Per sequence: the default and the online mode as they ship, held out, against the peer with the best held-out HOTA", "",
             "A class whose fills did not pay on every held-out fold ships without them (its modes nofill and online-nofill); "
             "an online mode whose own thresholds did not, judged by the offline ones (`tune.py`).", "",
             "| detections | class | sequence | ground-truth masks | HOTA | online HOTA | peer | peer HOTA | difference | online difference "
             "| sMOTSA | peer sMOTSA |",
             "|" + "---|" * 12]
    extra += ["| " + " | ".join(f"{v:.2f}" if isinstance(v, float) else str(v) for v in r) + " |" for r in seq_rows]
    extra += ["", f"Collapses (a sequence with at least {SMALL} ground-truth masks of the class, either mode more than 5 HOTA below the peer): "
              f"{len(report['collapses'])}" + "".join(f"; {c['source']} {c['class']} {c['sequence']} {c['mode']}: {c['HOTA']:.2f} against "
                                                      f"{c['peer']}'s {c['peer_HOTA']:.2f}" for c in report["collapses"])]
    common.write_table(args.out / "peers.md", "Peer trackers on the same detections (KITTI replay)",
                       ["detections", "class", "tracker", *COLUMNS, "gaps bridged", "ms/frame"], rows, notes, extra)
    common.save_json(args.out / "peers.json", report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
