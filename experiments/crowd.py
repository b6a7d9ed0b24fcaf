"""Pedestrians in crowds: this project and the peers on the synthetic crowd, over several seeds, nothing tuned there.

The crowd (``motsfusion-jax synth --scenario crowd``, docs/scenes.md) is rendered once per seed (the seed
moves the walkers and draws the sensors' noise; stereo depth, the simulated detector) into
``WORK/crowd/``.  This project tracks each with its shipped defaults, in the full and the online mode.
Each peer of ``peers.py`` runs every setting of its grid, and the row of a peer is, on each seed, its
best setting there by HOTA + sMOTSA: chosen on the sequence it is scored on, which favours the peers.
No setting of this project was chosen on the crowd.  Scored with TrackEval per seed and pooled; the
audit (``assa_audit.track_lives``) counts, per ground-truth track, where association is lost, also for
stage 1's tracklets alone (mode ``2d``) and merged without recovery (``nofill``).

    python experiments/crowd.py [--seeds 0,1,2] [--frames 150] [--workers 2] [--work DIR] [--out DIR]
"""

from __future__ import annotations

import argparse
from concurrent.futures import as_completed
from pathlib import Path

import assa_audit
import common
import peers
from tqdm import tqdm

from motsfusion_jax.host.workers import worker_pool

CLASSES = ("pedestrian", "car")
MODES = ("full", "online")
#: the modes audited besides: stage 1's tracklets alone, and merged without recovery (where swaps come in)
STAGES = ("2d", "nofill")
COLUMNS = ("HOTA", "DetA", "AssA", "sMOTSA", "IDS", "FP", "FN")
AUDIT = ("gt_tracks", "gt_frames", "matched", "start", "end", "inside", "switches", "fragments", "swaps", "shared")


def _one_seed(work: str, seed: int, frames: int) -> tuple[int, dict]:
    """Render (once: a crowd already under WORK/crowd is reused), track and score one seed: raw TrackEval results
    and track lives per (tracker, class), and merging's links judged per ``("links", class)``."""
    from motsfusion_jax.evaluation.mots import CLASS_NAMES, load_sequence, sequence_metrics
    from motsfusion_jax.host.sequence import Sequence
    from motsfusion_jax.scenes import SensorConfig, write_sequence
    from motsfusion_jax.scenes.synth import synth_crowd
    from motsfusion_jax.tracking import load_config, track_sequence
    from motsfusion_jax.tracking.result import write_result

    name = f"crowd{seed}"
    data, results = Path(work) / "crowd", Path(work) / "results" / "crowd"
    if not (data / "generator" / f"{name}.json").is_file():
        write_sequence(synth_crowd(seed=seed, num_frames=frames, name=name), SensorConfig(seed=seed), data, progress=False)
    seq = Sequence.load(data, name)
    class_ids = {cls: cid for cid, cls in CLASS_NAMES.items()}
    runs = {}
    cache: dict = {}
    for mode in MODES + STAGES:
        result = track_sequence(seq, mode, load_config(None), cache=cache)
        write_result(results / mode, result, seq)
        if mode == "nofill":
            merged = result
        runs[f"project-{mode}"] = results / mode / f"{name}.txt"
    for peer in peers.PEERS:
        for options in peers.settings(peer):
            setting = peers.setting_name(peer, options)
            tracks, _ = peers.run_peer(seq, peer, options)
            tracks.write_mots(results / setting / f"{name}.txt")
            runs[setting] = results / setting / f"{name}.txt"
    out = {("links", cls): _link_audit(seq, merged, load_config(None), class_ids[cls]) for cls in CLASSES}
    for who, path in runs.items():
        loaded = load_sequence(data / "instances_txt" / f"{name}.txt", path, seq.num_frames)
        for cls in CLASSES:
            out[(who, cls)] = {"metrics": sequence_metrics(loaded, class_ids[cls]), "lives": assa_audit.track_lives(loaded, class_ids[cls])}
    return seed, out


def _link_audit(seq, result, config, class_id: int) -> dict:
    """Stage 4's links of a class judged against the ground truth: each tracklet is the object most of its
    detections match (`oracle.detection_owners`, mask IoU > 0.3), a link is right when both its tracklets are
    the same object; counts of links and wrong links by kind (`config.LinkKind`)."""
    from collections import Counter

    from motsfusion_jax.host.masks import MaskStack
    from motsfusion_jax.tracking.evidence.depth import filtered_detections
    from motsfusion_jax.tracking.oracle import detection_owners

    h, w = seq.image_size
    stack, owner = MaskStack(h * w), {}
    for t in range(seq.num_frames):
        dets = filtered_detections(seq, t, config.tracklets)
        for d, found in zip(dets, detection_owners(dets, seq.ground_truth(t), stack, h, min_iou=0.3)):
            if found is not None:
                owner[(t, tuple(d.box))] = found
    objects = {}
    for tr in result.tracklets:
        found = Counter(owner[key] for key in zip(tr.frames, map(tuple, tr.boxes)) if key in owner)
        objects[tr.id] = found.most_common(1)[0][0] if found else None
    class_of = {tr.id: tr.class_id for tr in result.tracklets}
    counts = Counter()
    for link in result.merge.links:
        if class_of[link.earlier] == class_id:
            counts[str(link.kind)] += 1
            counts[f"{link.kind} wrong"] += objects[link.earlier] is None or objects[link.earlier] != objects[link.later]
    return dict(counts)


def _row(metrics: dict) -> list:
    return [metrics[c] for c in COLUMNS]


def main(argv=None) -> int:
    from motsfusion_jax.evaluation.mots import combined

    p = common.output_parser(__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="0,1,2", help="comma-separated seeds, one crowd each (default 0,1,2)")
    p.add_argument("--frames", type=int, default=150, help="frames per crowd (default 150)")
    p.add_argument("--workers", type=int, default=2, help="parallel worker processes (default 2)")
    p.add_argument("--work", type=Path, default=common.WORK, help=f"rendered crowds and result files (default {common.WORK})")
    args: argparse.Namespace = p.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    with worker_pool(args.workers) as pool:
        jobs = [pool.submit(_one_seed, str(args.work), s, args.frames) for s in seeds]
        per_seed = dict(job.result() for job in tqdm(as_completed(jobs), total=len(jobs), desc="crowds", unit="seed"))
    settings = [peers.setting_name(peer, o) for peer in peers.PEERS for o in peers.settings(peer)]
    raw = {s: {key: v["metrics"] for key, v in per_seed[s].items() if key[0] != "links"} for s in seeds}  # TrackEval results
    report = {"command": common.command_line(), "seeds": seeds, "frames": args.frames, "classes": {}}
    rows, audit_rows, link_rows = [], [], []
    for cls in CLASSES:
        picks = {peer: {s: common.best_setting(raw, [s], [peers.setting_name(peer, o) for o in peers.settings(peer)],
                                               lambda name, cls=cls: (name, cls)) for s in seeds} for peer in peers.PEERS}
        who_runs = {f"this project, {m}": {s: f"project-{m}" for s in seeds} for m in MODES}
        who_runs.update({peer.removesuffix("Tracker"): picks[peer] for peer in peers.PEERS})
        pooled = {who: combined({s: per_seed[s][(run[s], cls)]["metrics"] for s in seeds}) for who, run in who_runs.items()}
        best_peer = max((w for w in who_runs if not w.startswith("this project")), key=lambda w: pooled[w]["HOTA"])
        entry = report["classes"][cls] = {"pooled": pooled, "best_peer": best_peer, "peer_picks": picks, "per_seed": {}}
        rows += [[cls, "pooled", who, *_row(pooled[who])] for who in who_runs]
        for s in seeds:
            per = {who: combined({s: per_seed[s][(run[s], cls)]["metrics"]}) for who, run in who_runs.items()}
            entry["per_seed"][s] = per
            for who in ("this project, full", "this project, online", best_peer):
                flag = " (more than 2 below)" if who.startswith("this") and per[who]["HOTA"] < per[best_peer]["HOTA"] - 2 else ""
                rows.append([cls, f"seed {s}", who + flag, *_row(per[who])])
        stages = {f"this project, {m}": {s: f"project-{m}" for s in seeds} for m in STAGES}
        for who in ("this project, full", "this project, online", *stages, best_peer):
            lives = {s: per_seed[s][({**who_runs, **stages}[who][s], cls)]["lives"] for s in seeds}
            total = {k: sum(v[k] for v in lives.values()) for k in AUDIT}
            entry.setdefault("audit", {})[who] = {"pooled": total, "per_seed": lives}
            audit_rows.append([cls, who, *[total[k] for k in AUDIT]])
        links: dict[str, int] = {}
        for seed in seeds:
            for k, v in per_seed[seed][("links", cls)].items():
                links[k] = links.get(k, 0) + v
        entry["links"] = links
        link_rows += [[cls, kind, links[kind], links.get(f"{kind} wrong", 0)] for kind in sorted(links) if not kind.endswith("wrong")]
    args.out.mkdir(parents=True, exist_ok=True)
    common.save_json(args.out / "crowd.json", {**report, "settings": settings})
    audit_doc = "\n\n".join(assa_audit.__doc__.split("\n\n")[1:3])
    common.write_table(
        args.out / "crowd.md", "Pedestrians in crowds: the synthetic crowd, several seeds, nothing tuned on it",
        ["class", "seeds", "tracker", *COLUMNS], rows,
        [f"Command: `{report['command']}`.", __doc__.split("\n\n")[1].replace("\n", " "),
         (f"Seeds {', '.join(map(str, seeds))}, {args.frames} frames each.  Per-seed rows give this project and the best "
          "peer pooled over the seeds; a project row more than 2 HOTA below that peer is flagged.")],
        ["", "## Where association is lost (pooled over the seeds)", "", audit_doc, "",
         ("| class | tracker | " + " | ".join(AUDIT) + " |"), "|" + "---|" * (len(AUDIT) + 2),
         *("| " + " | ".join(str(v) for v in r) + " |" for r in audit_rows),
         "", "## Merging's links judged against the ground truth (mode nofill, pooled over the seeds)", "",
         ("Each tracklet is the object most of its detections match (mask IoU > 0.3); a link is wrong where its two "
          "tracklets are not the same object.  Kinds: which ends were predicted (`stationary`: neither has a motion "
          "of its own, both held in place)."), "",
         "| class | kind | links | wrong |", "|---|---|---|---|",
         *("| " + " | ".join(str(v) for v in r) + " |" for r in link_rows)])
    print(f"wrote {args.out / 'crowd.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
