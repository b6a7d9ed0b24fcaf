"""Paper Table II on the KITTI replay: LiDAR / stereo / monocular / no depth, with EPE and density.

Simulated detections, cars, 3D merging without and with recovery ("none" has
no 3D: it is the 2D tracklets).  Writes ``experiments/results/depth_ablation.md`` and ``.json``.

    python experiments/depth_ablation.py --kitti-root DIR [--seqs ...] [--workers 2]
"""

from __future__ import annotations

import json
import sys

import common

COLUMNS = ("sMOTSA", "MOTSA", "HOTA", "IDS", "FP", "FN")


def main(argv=None) -> int:
    p = common.parser(__doc__.split("\n\n")[0])
    p.add_argument("--depths", default="lidar,stereo,mono,none")
    args = p.parse_args(argv)
    seqs = args.seqs.split(",")
    common.check_root(args.kitti_root, seqs)
    rows, report = [], {"command": common.command_line()}
    for depth in args.depths.split(","):
        data = common.render(args, seqs, depth, "simulated")
        stats = [json.loads((data / "generator" / f"{s}.json").read_text()) for s in seqs]
        frames = [st["frames"] for st in stats]
        epe = sum(st["depth_epe_m"] * f for st, f in zip(stats, frames) if st["depth_epe_m"] is not None) / sum(frames) if depth != "none" else float("nan")
        density = sum(st["depth_density"] * f for st, f in zip(stats, frames)) / sum(frames) if depth != "none" else 0.0
        run = common.track(args, data, seqs, ["nofill", "full"], data.name)
        report[depth] = {"epe_m": epe, "density": density}
        for mode in ("nofill", "full"):
            m = common.score(data, run["results"] / mode, seqs)["per_class"]["car"]
            rows.append([depth, mode, epe, 100 * density] + [m[k] for k in COLUMNS])
            report[depth][mode] = m
    notes = [f"KITTI replay of {len(seqs)} sequences, simulated detections, cars.",
             f"Command: `{common.command_line()}`."]
    common.write_table(args.out / "depth_ablation.md", "Depth ablation (paper Table II) on the KITTI replay",
                       ["depth", "variant", "EPE (m)", "density (%)", *COLUMNS], rows, notes)
    common.save_json(args.out / "depth_ablation.json", report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
