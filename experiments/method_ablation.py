"""Paper Table I on the KITTI replay: oracle / 2D tracklets / no fill / full / online, cars and pedestrians.

Simulated detections with stereo depth (cars and pedestrians), and PointRCNN
detections (cars; masks from their boxes) with stereo depth.  Writes
``experiments/results/method_ablation.md`` and ``.json``.

    python experiments/method_ablation.py --kitti-root DIR [--seqs 0000,0001] [--workers 2]
"""

from __future__ import annotations

import sys

import common

MODES = ("oracle", "2d", "nofill", "full", "online")
NAMES = {"oracle": "oracle association", "2d": "2D tracklets", "nofill": "+ 3D merging (no fill)",
         "full": "+ recovery (full)", "online": "online"}
COLUMNS = ("sMOTSA", "MOTSA", "HOTA", "AssA", "IDS", "FP", "FN")


def main(argv=None) -> int:
    p = common.parser(__doc__.split("\n\n")[0])
    p.add_argument("--sources", default="simulated,pointrcnn", help="detection sources (default simulated,pointrcnn)")
    args = p.parse_args(argv)
    seqs = args.seqs.split(",")
    common.check_root(args.kitti_root, seqs)
    rows, report = [], {"command": common.command_line(), "sequences": seqs}
    for source in args.sources.split(","):
        data = common.render(args, seqs, "stereo", source)
        run = common.track(args, data, seqs, MODES, data.name)
        report[source] = {}
        for mode in MODES:
            scores = common.score(data, run["results"] / mode, seqs)
            spf = common.seconds_per_frame(run["timings"], mode)
            report[source][mode] = {"per_class": scores["per_class"], "seconds_per_frame": spf}
            for cls in (("car", "pedestrian") if source == "simulated" else ("car",)):
                m = scores["per_class"][cls]
                rows.append([source, cls, NAMES[mode]] + [m[k] for k in COLUMNS] + [spf])
    notes = [f"KITTI replay of {len(seqs)} training sequences ({', '.join(seqs)}), stereo depth.",
             f"Command: `{common.command_line()}`.",
             "Seconds per frame: every tracker stage on this 2-core CPU, inputs read from disk."]
    common.write_table(args.out / "method_ablation.md", "Method ablation (paper Table I) on the KITTI replay",
                       ["detections", "class", "variant", *COLUMNS, "s/frame"], rows, notes)
    common.save_json(args.out / "method_ablation.json", report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
