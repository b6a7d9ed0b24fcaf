"""``motsfusion-jax demo``: the whole method on the built-in synthetic street, in a few minutes.

Renders the street (seed 0, stereo depth, simulated detections) into
``OUT/data``, tracks it in every mode (oracle, 2D tracklets, 3D merging
without recovery, the full method, the online version), scores every result,
and prints the paper's kind of table.  Writes ``OUT/results/MODE/``, the
metrics (``OUT/metrics.json``, ``OUT/table.md``) and the pictures
(``OUT/pictures/``).  Every file is written atomically, so an interrupted demo
leaves only whole files.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from tqdm import tqdm

from ..tracking.config import MODES

DEMO_MODES = MODES  # every mode, in the ablation's order
MODE_NAMES = {"oracle": "oracle association", "2d": "2D tracklets", "nofill": "+ 3D merging (no fill)",
              "full": "+ recovery (full)", "online": "online"}
COLUMNS = ("sMOTSA", "MOTSA", "HOTA", "AssA", "IDS", "FP", "FN")


def table_rows(metrics: dict) -> list[str]:
    """The paper's Table I layout: one block per class, one row per mode."""
    lines = []
    for cls in ("car", "pedestrian"):
        lines.append(f"| {cls} | " + " | ".join(COLUMNS) + " | s/frame |")
        lines.append("|---|" + "---|" * (len(COLUMNS) + 1))
        for mode, entry in metrics.items():
            m = entry["per_class"][cls]
            cells = [f"{m[k]:.2f}" if isinstance(m[k], float) else str(m[k]) for k in COLUMNS]
            lines.append(f"| {MODE_NAMES[mode]} | " + " | ".join(cells) + f" | {entry['seconds_per_frame']:.3f} |")
        lines.append("")
    return lines


def run_demo(out: Path, frames: int = 100, seed: int = 0, pictures: bool = True, data: Path | None = None,
             scratch: bool = False) -> dict:
    """Every mode on the street, scored; the rendered street in ``data`` (default ``OUT/data``; ``scratch``: a
    temporary folder the caller removes)."""
    from ..evaluation import evaluate_mots
    from ..evaluation.merges import merge_report
    from ..host.sequence import Sequence
    from ..host.textfile import write_text_atomic
    from ..scenes import SensorConfig, synth_street, write_sequence
    from ..tracking import TrackerConfig, track_sequence
    from ..tracking.result import write_result
    from . import plots

    from .commands.common import announce_render

    out = Path(out)
    data = out / "data" if data is None else Path(data)
    scene = synth_street(seed=seed, num_frames=frames)
    announce_render("demo", scene, SensorConfig(seed=seed), data, scratch=scratch)
    stats = write_sequence(scene, SensorConfig(seed=seed), data)
    seq = Sequence.load(data, scene.name).in_memory()
    config = TrackerConfig()
    cache: dict = {}
    metrics, results = {}, {}
    for mode in tqdm(DEMO_MODES, desc="tracking and scoring", unit="mode"):
        start = time.perf_counter()
        result = track_sequence(seq, mode, config, cache=cache)
        seconds = time.perf_counter() - start
        folder = out / "results" / mode
        write_result(folder, result, seq)
        scores = evaluate_mots(data, folder)
        per_stage = dict(result.seconds)
        total = sum(per_stage.values())
        metrics[mode] = {"per_class": scores["per_class"], "seconds": per_stage, "seconds_per_frame": total / seq.num_frames,
                         "wall_seconds_this_run": seconds}
        if result.merge is not None:
            metrics[mode]["merges"] = {k: v for k, v in merge_report(seq, result.tracklets, result.merge.links, result.merge.track_of, stats["gaps"]).items()
                                       if k not in ("wrong", "missed_gaps")}
        results[mode] = result
    lines = [f"# motsfusion-jax demo: synthetic street, seed {seed}, {frames} frames", "",
             f"{stats['full_occlusion_gaps']} full-occlusion gaps; stereo depth; simulated detections. "
             f"Seconds per frame: tracker stages on inputs held in memory.", ""] + table_rows(metrics)
    write_text_atomic(out / "table.md", "\n".join(lines) + "\n")
    write_text_atomic(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    if pictures:
        print(f"drawing the pictures of the full mode into {out / 'pictures'} ...", file=sys.stderr, flush=True)
        pics = out / "pictures"
        full = results["full"]
        plots.overlays(seq, out / "results" / "full", pics)
        details = json.loads((out / "results" / "full" / "details" / f"{seq.name}.json").read_text())
        plots.birds_eye(details, pics / f"birds_eye_{seq.name}.png")
        longest = max((mo for mo in full.motions.values() if mo.valid.sum() >= 5), key=lambda mo: mo.valid.sum(), default=None)
        if longest is not None:
            track = full.track_ids.get(longest.tracklet_id)
            plots.reconstruction(longest, pics / f"reconstruction_{seq.name}_track{track}_{longest.tracklet_id}.png",
                                 f"track {track} (tracklet {longest.tracklet_id}): dynamic 3D reconstruction")
    return metrics
