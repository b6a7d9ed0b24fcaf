"""Paper Table III on the KITTI replay: bounding-box tracking (KITTI MOT metrics, IDS and IDS*).

MOT mode: the tracks' boxes without recovered entries (KITTI boxes are
amodal), for the 2D tracklets and 3D merging, simulated and PointRCNN
detections, cars.  Writes ``experiments/results/box_tracking.md`` and ``.json``.

    python experiments/box_tracking.py --kitti-root DIR [--seqs ...] [--workers 2]
"""

from __future__ import annotations

import sys

import common

MODES = ("2d", "nofill", "online")
COLUMNS = ("MOTA", "MOTA*", "MOTP", "HOTA", "IDS", "IDS*", "FP", "FN")


def main(argv=None) -> int:
    p = common.parser(__doc__.split("\n\n")[0])
    p.add_argument("--sources", default="simulated,pointrcnn")
    args = p.parse_args(argv)
    seqs = args.seqs.split(",")
    common.check_root(args.kitti_root, seqs)
    rows, report = [], {"command": common.command_line()}
    for source in args.sources.split(","):
        data = common.render(args, seqs, "stereo", source)
        run = common.track(args, data, seqs, MODES, data.name, resume=True)  # method_ablation.py tracked these already
        for mode in MODES:
            r = common.score(data, run["results"] / f"{mode}-boxes", seqs, boxes=True)["per_class"]["car"]
            rows.append([source, mode] + [r.get(k, float("nan")) for k in COLUMNS])
            report[f"{source}/{mode}"] = r
    notes = [f"KITTI replay of {len(seqs)} sequences, stereo depth, cars, KITTI MOT on boxes.",
             "IDS: KITTI's count; IDS*: MOTChallenge's, which also counts a switch across a gap.",
             f"Command: `{common.command_line()}`."]
    common.write_table(args.out / "box_tracking.md", "Bounding-box tracking (paper Table III) on the KITTI replay",
                       ["detections", "mode", *COLUMNS], rows, notes)
    common.save_json(args.out / "box_tracking.json", report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
