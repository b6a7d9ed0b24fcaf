"""Tracking from 3D boxes alone, on the real KITTI files: held out on folds, against AB3DMOT.

Nothing is rendered: the twelve training sequences of ``--kitti-root`` are tracked
as that folder holds them (calibration, ORB-SLAM3 poses, PointRCNN's 3D detections;
box evidence, docs/tracking.md) and scored on KITTI's own labels with TrackEval's
Kitti2DBox (HOTA, CLEAR with KITTI's IDS and MOTChallenge's IDS*), both classes.

Every tracker setting of a grid (`VARIANTS`: stage 1's score threshold and gate,
merging's threshold; per class, the classes never meet) is tracked once per mode
with the output policy off; a policy is then applied to those results as
`track_sequence` applies it (it only drops entries).  The online mode's results so hold
no fills of the gaps a link closes within its delay (the policy off has none); the online
rows are those of forward prediction alone.  For each fold of
`common.FOLDS`, on the other nine sequences and per class: first the setting and
the policy's detections and mean score (`BASES`, logit-averaged scores) on
``nofill``, best HOTA + MOTA; then the fills' largest distance to a detection
(`FILL_GAPS`) on ``full``.  Each fold is scored with those choices, so the held-out
rows pool twelve sequences none of which chose its own settings.  The choice on
all twelve is what box evidence ships with (`tracking.config.BOX_DEFAULTS`).

AB3DMOT runs on the same files with its published settings (`ab3dmot.SETTINGS`),
as packaged and with its ego-motion correction, each with and without its
mean-logit track filter; the best of the four per class, pooled over the twelve
sequences, is the peer each held-out row is compared with, overall and per
sequence (a collapse: a sequence where the default mode loses more than 5 HOTA
to it).

    python experiments/box_only.py --kitti-root DIR [--workers 2] [--update-results]
"""

from __future__ import annotations

import itertools
import json
import sys
import time
from pathlib import Path

import common
from tqdm import tqdm

from motsfusion_jax.host.workers import worker_pool
from motsfusion_jax.tracking.config import NO_GAP_LIMIT as NO_LIMIT  # imports no JAX

MODES = ("nofill", "full", "online")
CLASSES = {"car": 1, "pedestrian": 2}
KITTI_CLASS = {"car": "Car", "pedestrian": "Pedestrian"}
#: per class: stage 1's score threshold (a probability: PointRCNN's logit through a sigmoid), its gate (metres
#: between a tracklet's predicted centre and a detection), merging's threshold and the longest gap a link between
#: ends without trusted motion may bridge (`MergeConfig.max_stationary_gap`)
SCORE = {"car": (0.5, 0.8), "pedestrian": (0.2, 0.5)}
DISTANCE = {"car": (1.0, 1.5), "pedestrian": (0.5, 0.7)}
MERGE = {"car": (1.5, 3.0), "pedestrian": (0.5, 1.0)}
STATIONARY_GAP = {"car": (5, NO_LIMIT), "pedestrian": (5, NO_LIMIT)}
VARIANTS = list(itertools.product(range(2), range(2), range(2), range(2)))
MIN_DETECTIONS = (3, 4, 6, 8)
MIN_MEAN_SCORE = (0.8, 0.9, 0.962, 0.99)  # of the logit-averaged scores (AB3DMOT's car filter: logit 3.24 = 0.962)
BASES = list(itertools.product(MIN_DETECTIONS, MIN_MEAN_SCORE))
NO_FILLS = 0
FILL_GAPS = (NO_FILLS, 1, 2, 3)
ONLINE_DELAYS = (0, 2, 4, 6)  # frames the online mode waits beyond min_detections - 1
COLUMNS = ("HOTA", "DetA", "AssA", "MOTA", "IDS", "IDS*", "FP", "FN")
COLUMNS_3D = ("sAMOTA", "AMOTA", "AMOTP", "MOTA", "MOTP", "IDS", "FP", "FN")
PEERS = [(ego, thresholds) for ego in (False, True) for thresholds in (False, True)]
SMALL = 100  # a sequence with fewer ground-truth boxes of a class is not checked for a collapse (one object, a few frames)


def variant_name(k: int) -> str:
    return "v" + "".join(str(i) for i in VARIANTS[k])


VARIANT_NAMES = [variant_name(k) for k in range(len(VARIANTS))]


def variant_configs(k: int) -> dict:
    """The stage settings of variant ``k`` (both classes; the output policy off)."""
    a, b, c, d = VARIANTS[k]
    per_class = lambda table, i, name: {name: common.PerClass(**{cls: table[cls][i] for cls in CLASSES})}
    return {"tracklets": {**per_class(SCORE, a, "score_threshold"), **per_class(DISTANCE, b, "box_distance")},
            "merging": {**per_class(MERGE, c, "threshold"), **per_class(STATIONARY_GAP, d, "max_stationary_gap")},
            "fusion": {"evidence": "boxes"}}


def describe_variant(cls: str, k: int) -> str:
    a, b, c, d = VARIANTS[k]
    gap = STATIONARY_GAP[cls][d]
    return (f"score >= {SCORE[cls][a]:g}, gate {DISTANCE[cls][b]:g} m, merge < {MERGE[cls][c]:g}, stationary links "
            + ("unbounded" if gap >= NO_LIMIT else f"<= {gap} frames"))


def policy(cls: str, base: tuple, gap: int, delay: int = 0):
    """The output policy of one class (the other class's off): ``base`` (min detections, min logit-averaged
    score), fills at most ``gap`` frames from a detection (`NO_FILLS`: none) and the online mode's extra delay."""
    from motsfusion_jax.tracking import ConfirmationConfig

    need, floor = base
    off = common.POLICY_OFF
    fills = {"max_fill_gap": off["max_fill_gap"].replace(cls, gap)} if gap != NO_FILLS else {
        "min_detections_to_fill": off["min_detections_to_fill"].replace(cls, NO_LIMIT)}
    return ConfirmationConfig(**{**off, "score_average": "logit", "min_detections": off["min_detections"].replace(cls, need),
                                 "min_mean_score": off["min_mean_score"].replace(cls, floor), "online_extra_delay": delay, **fills})


def _track_one(kitti_root: str, seq_name: str, out: str) -> tuple[str, dict]:
    """Every variant and mode on one sequence, the policy off: boxes and details under OUT/VARIANT/MODE/."""
    from motsfusion_jax.host.sequence import Sequence
    from motsfusion_jax.tracking import load_config, track_sequence
    from motsfusion_jax.tracking.config import BoxOverlay
    from motsfusion_jax.tracking.result import write_result

    seq = Sequence.load(kitti_root, seq_name)
    base = load_config(None)
    cache: dict = {}
    timings = {}
    for k in range(len(VARIANTS)):
        overrides = {**variant_configs(k), "confirmation": {**common.POLICY_OFF}}
        # the settings box evidence would take from its overlay are the grid's here
        configs = base.replace(boxes=BoxOverlay(), **overrides)
        for mode in MODES:
            result = track_sequence(seq, mode, configs, cache=cache)
            folder = Path(out) / variant_name(k) / mode
            write_result(folder, result, seq, folder / "boxes")
            timings[(variant_name(k), mode)] = {"frames": seq.num_frames, **result.seconds}
    return seq_name, {f"{v}/{m}": t for (v, m), t in timings.items()}


def entry_policy(results: Path, seq_name: str, loaded):
    """``apply(cls, base, gap)``: which of a loaded result's entries (`evaluation.mot.BoxSequence`) a
    class's policy reports, from the run's details (each track's detections and fills)."""
    import numpy as np

    from motsfusion_jax.tracking import TrackEvidence, reported

    tracks = json.loads((results / "details" / f"{seq_name}.json").read_text())["tracks"]
    evidence = {int(tid): TrackEvidence(t["class_id"], np.asarray(t["frames"], int), np.asarray(t["scores"], float))
                for tid, t in tracks.items()}
    fills = {(int(row[0]), int(tid)) for tid, t in tracks.items() for row in t["fills"]}
    at = np.concatenate([np.full(len(ids), t) for t, ids in enumerate(loaded.tracker_ids)]).astype(int)
    ids = np.concatenate(loaded.tracker_ids).astype(int)
    recovered = np.array([(int(f), int(i)) in fills for f, i in zip(at, ids)], bool)
    splits = np.cumsum([len(v) for v in loaded.tracker_ids])[:-1]
    online = results.name == "online"

    def apply(cls: str, base: tuple, gap: int, delay: int = 0):
        keep = reported(at, ids, evidence, policy(cls, base, gap, delay), online=online, recovered=recovered)
        return np.split(keep, splits)

    return apply


def _score_one(kitti_root: str, out: str, seq_name: str, wanted: dict) -> tuple[str, dict]:
    """Raw per-class box metrics of one sequence for every ``wanted[(variant, mode)]`` list of (class, base, gap, delay)."""
    from motsfusion_jax.evaluation.mot import box_sequence_metrics, load_box_sequences, selected_boxes
    from motsfusion_jax.host.formats.kitti import read_poses

    n = len(read_poses(Path(kitti_root) / "poses" / f"{seq_name}.txt"))
    raw = {}
    for (variant, mode), settings in wanted.items():
        results = Path(out) / variant / mode
        loaded = load_box_sequences(kitti_root, results / "boxes", {seq_name: n})[seq_name]
        apply = entry_policy(results, seq_name, loaded)
        for cls, base, gap, delay in settings:
            raw[(variant, mode, cls, base, gap, delay)] = box_sequence_metrics(selected_boxes(loaded, apply(cls, base, gap, delay)), cls)
    return seq_name, raw


def _peer_one(kitti_root: str, out: str, seq_name: str) -> tuple[str, dict, dict]:
    """AB3DMOT's four variants on one sequence: raw per-class metrics and the seconds of its track calls."""
    import ab3dmot

    from motsfusion_jax.evaluation.mot import box_sequence_metrics, load_box_sequences
    from motsfusion_jax.host.formats.kitti import write_tracking_labels

    raw, seconds = {}, {}
    for ego, thresholds in PEERS:
        name = peer_name(ego, thresholds)
        found, spent, frames = {}, 0.0, 0
        for cls in ab3dmot.SETTINGS:
            found[cls], s, frames = ab3dmot.run_sequence(Path(kitti_root), seq_name, cls, ego, thresholds)
            spent += s
        folder = Path(out) / "ab3dmot" / name
        write_tracking_labels(folder / f"{seq_name}.txt", ab3dmot.result_labels(found))
        loaded = load_box_sequences(kitti_root, folder, {seq_name: frames})[seq_name]
        for cls in CLASSES:
            raw[(name, cls)] = box_sequence_metrics(loaded, cls)
        seconds[name] = {"frames": frames, "seconds": spent}
    return seq_name, raw, seconds


def _held_out_file(kitti_root: str, out: str, seq_name: str, key: tuple, dest: str) -> str:
    """Write the entries of result ``key`` (variant, mode, class, base, gap, delay) that its policy reports to
    ``dest/SEQ.txt``, as KITTI tracking results (what the 3D MOT scoring reads)."""
    from motsfusion_jax.evaluation.mot import load_box_sequences
    from motsfusion_jax.host.formats.kitti import read_poses, read_tracking_labels, write_tracking_labels

    variant, mode, cls, base, gap, delay = key
    n = len(read_poses(Path(kitti_root) / "poses" / f"{seq_name}.txt"))
    results = Path(out) / variant / mode
    loaded = load_box_sequences(kitti_root, results / "boxes", {seq_name: n})[seq_name]
    keep = entry_policy(results, seq_name, loaded)(cls, base, gap, delay)
    by_frame: dict[int, list] = {}
    for label in read_tracking_labels(results / "boxes" / f"{seq_name}.txt", results=True):
        by_frame.setdefault(label.frame, []).append(label)
    kept = []
    for t, (ids, k) in enumerate(zip(loaded.tracker_ids, keep)):
        labels = [lab for lab in by_frame.get(t, []) if lab.type.lower() in CLASSES]  # what TrackEval's Kitti2DBox keeps
        if [lab.track_id for lab in labels] != [int(i) for i in ids]:
            raise RuntimeError(f"{seq_name} frame {t}: TrackEval's entries are not the file's, in its order")
        kept += [lab for lab, keep_it in zip(labels, k) if keep_it]
    write_tracking_labels(Path(dest) / f"{seq_name}.txt", kept)
    return seq_name


def scores_3d(kitti_root: Path, folder: Path, seqs: list[str], cls: str) -> dict:
    """AB3DMOT's 3D MOT figures of one class over ``seqs`` pooled (`evaluation.mot3d`), by 3D IoU threshold."""
    from motsfusion_jax.evaluation.mot3d import evaluate_boxes_3d

    return evaluate_boxes_3d(kitti_root, folder, sequences=seqs, classes=(KITTI_CLASS[cls],))["per_class"][cls]


def peer_name(ego: bool, thresholds: bool) -> str:
    return "AB3DMOT" + (" + ego-motion" if ego else "") + (", mean-logit filter" if thresholds else "")


def score(args, root: Path, out: Path, seqs: list[str], wanted: dict, grid: dict, label: str) -> None:
    """Add the raw metrics of every ``wanted`` setting to ``grid[seq]``, one worker per sequence."""
    for s, raw in parallel(args, _score_one, [(str(root), str(out), s, wanted) for s in seqs], label):
        grid[s].update(raw)


def parallel(args, function, items, label: str) -> list:
    with worker_pool(args.workers) as pool:
        jobs = [pool.submit(function, *item) for item in items]
        return [job.result() for job in tqdm(jobs, desc=label, unit="seq")]


def main(argv=None) -> int:
    from motsfusion_jax.evaluation.mot import combined_boxes

    args, seqs = common.fold_arguments(__doc__.split("\n\n")[0], "box_only.py", argv)
    root = args.kitti_root
    missing = [s for s in seqs if not all((root / d / f"{s}.txt").is_file() for d in ("calib", "poses", "label_02"))
               or not (root / "detections" / "pointrcnn" / "Car" / f"{s}.txt").is_file()]
    if missing:
        sys.exit(f"no KITTI sequence {', '.join(missing)} with PointRCNN detections under {root} (docs/data.md)")
    out = args.work / "results" / "box-only"
    start = time.perf_counter()
    done = {s for s in seqs if all((out / variant_name(k) / m / "boxes" / f"{s}.txt").is_file()
                                   for k in range(len(VARIANTS)) for m in MODES)} if args.resume else set()
    tracked = dict(parallel(args, _track_one, [(str(root), s, str(out)) for s in seqs if s not in done], "tracking"))
    grid: dict = {s: {} for s in seqs}
    # first pass: every variant and base on nofill (which has no fills)
    first = {(name, "nofill"): [(cls, base, NO_FILLS, 0) for cls in CLASSES for base in BASES] for name in VARIANT_NAMES}
    score(args, root, out, seqs, first, grid, "scoring settings")
    trains = [[s for s in seqs if s not in fold] for fold in common.FOLDS] + [seqs]

    def best(train, keys):
        def objective(key):
            m = combined_boxes({s: grid[s][key] for s in train})
            return m["HOTA"] + m["MOTA"]
        return max(keys, key=objective)

    # per fold (and on all twelve): the variant and base, then the fills on full, then the online mode's delay
    picks = {cls: [best(train, [(v, "nofill", cls, base, NO_FILLS, 0) for v in VARIANT_NAMES for base in BASES])
                   for train in trains] for cls in CLASSES}
    second = {}
    for cls in CLASSES:
        for variant, _, _, base, _, _ in picks[cls]:
            second.setdefault((variant, "full"), set()).update((cls, base, gap, 0) for gap in FILL_GAPS)
            second.setdefault((variant, "online"), set()).update((cls, base, gap, delay) for gap in FILL_GAPS for delay in ONLINE_DELAYS)
    score(args, root, out, seqs, {k: sorted(v) for k, v in second.items()}, grid, "scoring fills and delays")
    gaps = {cls: [best(train, [(p[0], "full", cls, p[3], gap, 0) for gap in FILL_GAPS])[4] for train, p in zip(trains, picks[cls])]
            for cls in CLASSES}
    delays = {cls: [best(train, [(p[0], "online", cls, p[3], gap, delay) for delay in ONLINE_DELAYS])[5]
                    for train, p, gap in zip(trains, picks[cls], gaps[cls])] for cls in CLASSES}
    peers_raw, peer_seconds = {s: {} for s in seqs}, {}
    for s, raw, seconds in parallel(args, _peer_one, [(str(root), str(args.work / "results"), s) for s in seqs], "AB3DMOT"):
        peers_raw[s].update(raw)
        peer_seconds[s] = seconds

    report = {"command": common.command_line(), "folds": [list(f) for f in common.FOLDS], "variants": VARIANTS,
              "grid": {"score": SCORE, "distance": DISTANCE, "merge": MERGE, "stationary_gap": STATIONARY_GAP, "bases": BASES,
                       "fill_gaps": FILL_GAPS, "online_delays": ONLINE_DELAYS},
              "chosen": {}, "held_out": {}, "per_sequence": {}, "peers": {}, "collapses": [], "timings": tracked,
              "held_out_3d": {}, "peers_3d": {}}
    rows, seq_rows, chosen_rows, rows_3d = [], [], [], []
    peer_names = [peer_name(*p) for p in PEERS]
    for cls in CLASSES:
        peer_pooled = {name: combined_boxes({s: peers_raw[s][(name, cls)] for s in seqs}) for name in peer_names}
        best_peer = max(peer_pooled, key=lambda name: peer_pooled[name]["HOTA"])
        report["peers"][cls] = {"pooled": peer_pooled, "best": best_peer,
                                "per_sequence": {s: {name: combined_boxes({s: peers_raw[s][(name, cls)]}) for name in peer_names} for s in seqs}}
        for name, m in peer_pooled.items():
            rows.append([cls, name + (" (best peer)" if name == best_peer else "")] + [m[c] for c in COLUMNS])
        held_key = {}
        for mode in MODES:
            keys = {}
            for k, fold in enumerate(common.FOLDS):
                variant, _, _, base, _, _ = picks[cls][k]
                gap = NO_FILLS if mode == "nofill" else gaps[cls][k]
                keys.update({s: (variant, mode, cls, base, gap, delays[cls][k] if mode == "online" else 0) for s in fold})
            held_key[mode] = keys
            m = combined_boxes({s: grid[s][keys[s]] for s in seqs})
            report["held_out"].setdefault(cls, {})[mode] = m
            rows.append([cls, f"this project, {mode}, box evidence (chosen on the other folds)"] + [m[c] for c in COLUMNS])
        for s in seqs:
            ours = combined_boxes({s: grid[s][held_key["full"][s]]})
            peer = report["peers"][cls]["per_sequence"][s][best_peer]
            truth = ours["TP"] + ours["FN"]
            report["per_sequence"].setdefault(cls, {})[s] = {**ours, "ground_truth": truth}
            seq_rows.append([cls, s, truth, ours["HOTA"], peer["HOTA"], ours["HOTA"] - peer["HOTA"], ours["MOTA"], peer["MOTA"],
                             ours["IDS*"], peer["IDS*"]])
            if truth >= SMALL and ours["HOTA"] < peer["HOTA"] - 5:
                report["collapses"].append({"class": cls, "sequence": s, "HOTA": ours["HOTA"], "peer": peer["HOTA"]})
        for mode in MODES:  # the held-out entries written out, scored with AB3DMOT's 3D metrics
            dest = args.work / "results" / "box-only-held-out" / cls / mode
            parallel(args, _held_out_file, [(str(root), str(out), s, held_key[mode][s], str(dest)) for s in seqs], f"{cls} {mode} held out")
            report["held_out_3d"].setdefault(cls, {})[mode] = scores_3d(root, dest, seqs, cls)
        report["peers_3d"][cls] = {name: scores_3d(root, args.work / "results" / "ab3dmot" / name, seqs, cls) for name in peer_names}
        for name, by_iou in [*report["peers_3d"][cls].items(), *[(f"this project, {m} (held out)", v) for m, v in report["held_out_3d"][cls].items()]]:
            for iou, m in by_iou.items():
                rows_3d.append([cls, name, iou] + [m[c] for c in COLUMNS_3D])
        all_pick = picks[cls][-1]
        report["chosen"][cls] = {"per_fold": [[p[0], p[3], g, d] for p, g, d in zip(picks[cls][:-1], gaps[cls][:-1], delays[cls][:-1])],
                                 "all_twelve": {"variant": all_pick[0], "base": all_pick[3], "fill_gap": gaps[cls][-1],
                                                "online_extra_delay": delays[cls][-1],
                                                "settings": variant_configs(VARIANT_NAMES.index(all_pick[0]))}}
        for k, (p, g, d) in enumerate(zip(picks[cls], gaps[cls], delays[cls])):
            chosen_rows.append([cls, "all twelve" if k == len(common.FOLDS) else f"without fold {k}", describe_variant(cls, VARIANT_NAMES.index(p[0])),
                                f"{p[3][0]} / {p[3][1]:g}", "none" if g == NO_FILLS else str(g), str(d)])
    total_frames = sum(list(t.values())[0]["frames"] for t in peer_seconds.values())
    peer_ms = {name: 1e3 * sum(peer_seconds[s][name]["seconds"] for s in seqs) / total_frames for name in peer_names}
    report["peer_ms_per_frame"] = peer_ms
    notes = [f"The twelve KITTI training sequences of `{root}` as they are (PointRCNN's 3D boxes, ORB-SLAM3 poses, no images, "
             "nothing rendered), scored on KITTI's labels with TrackEval's Kitti2DBox; both classes; "
             f"folds {', '.join('/'.join(f) for f in common.FOLDS)}.",
             f"Command: `{common.command_line()}` ({time.perf_counter() - start:.0f} s).",
             "This project: box evidence, every setting and policy chosen per fold on the other nine sequences (HOTA + MOTA), "
             "held-out rows pooled over the twelve. AB3DMOT: its published settings, with and without its ego-motion "
             "correction and its mean-logit track filter; the best of the four per class (pooled) is the peer below. "
             "IDS: KITTI's count; IDS*: MOTChallenge's, which also counts a switch across a gap. "
             f"AB3DMOT's track calls: {', '.join(f'{n} {v:.1f}' for n, v in peer_ms.items())} ms/frame (both classes)."]
    extra = ["", "## Per sequence: the default mode (full) held out against the best peer", "",
             "| class | sequence | ground-truth boxes | HOTA | peer HOTA | difference | MOTA | peer MOTA | IDS* | peer IDS* |", "|" + "---|" * 10]
    extra += ["| " + " | ".join(f"{v:.2f}" if isinstance(v, float) else str(v) for v in r) + " |" for r in seq_rows]
    extra += ["", f"Collapses (a sequence with at least {SMALL} ground-truth boxes of the class more than 5 HOTA below the peer): "
              f"{len(report['collapses'])}"
              + "".join(f"; {c['class']} {c['sequence']}: {c['HOTA']:.2f} against {c['peer']:.2f}" for c in report["collapses"]), "",
              "## Settings chosen (stage 1 and merging; policy: min detections / min logit-averaged score; fills: max frames "
              "from a detection; the online mode's extra delay in frames)", "",
              "| class | chosen on | tracker | policy | fills | online delay |", "|---|---|---|---|---|---|"]
    extra += ["| " + " | ".join(str(v) for v in r) + " |" for r in chosen_rows]
    extra += ["", "## 3D MOT: AB3DMOT's metrics on the same results (`eval --boxes --3d`, docs/tracking.md)", "",
              "The held-out entries of each row above and AB3DMOT's four variants, pooled over the twelve sequences; sAMOTA, "
              "AMOTA and AMOTP averaged over 40 recall thresholds, MOTA and MOTP at the threshold that maximises MOTA.", "",
              "| class | tracker | 3D IoU | " + " | ".join(COLUMNS_3D) + " |", "|" + "---|" * (3 + len(COLUMNS_3D))]
    extra += ["| " + " | ".join(f"{v:.2f}" if isinstance(v, float) else str(v) for v in r) + " |" for r in rows_3d]
    common.write_table(args.out / "box_only.md", "Tracking from 3D boxes alone: KITTI PointRCNN, held out, against AB3DMOT",
                       ["class", "tracker", *COLUMNS], rows, notes, extra)
    common.save_json(args.out / "box_only.json", report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
