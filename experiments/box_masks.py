"""How well box evidence's recovered masks fit: `BoxSilhouetteSegmenter` on detected boxes, against their masks.

On the PointRCNN replay every detection's mask is its 3D box's silhouette cut where the exact
scene depth shows something nearer (docs/scenes.md).  A fill's mask is the same silhouette cut
with the measured (stereo) depth instead.  Given each detected box as the prediction, the
segmenter's mask is compared with the detection's mask (IoU): what the segmenter loses to the
depth map alone, apart from any error of the predicted box.  Every ``--step``-th frame of the
twelve training sequences; detections scoring at least 0.5.

    python experiments/box_masks.py --kitti-root KITTI [--step 5] [--out DIR | --update-results]
"""

from __future__ import annotations

import common
import numpy as np

from motsfusion_jax.host.workers import worker_pool


def _sequence(data: str, seq: str, step: int, median: int) -> tuple[str, dict]:
    from motsfusion_jax.host.rle import rle_pixels
    from motsfusion_jax.host.sequence import Sequence
    from motsfusion_jax.tracking import load_config
    from motsfusion_jax.tracking.evidence import resolve
    from motsfusion_jax.tracking.evidence.boxes import measure_boxes
    from motsfusion_jax.tracking.segmenters import BoxSilhouetteSegmenter, PredictedObject

    s = Sequence.load(data, seq)
    config = load_config(None).for_evidence("boxes")
    frames = measure_boxes(s, range(s.num_frames), config, resolve(config).box)
    segment = BoxSilhouetteSegmenter(median=median)
    out: dict = {1: [], 2: []}
    for t in range(0, s.num_frames, step):
        for d in frames[t]:
            if d.score < 0.5:
                continue
            found = PredictedObject(t, d.class_id, d.centre, d.heading, np.zeros((0, 3)), np.inf, d.dims)
            pixels = segment(s, t, None, found)
            truth = rle_pixels(d.mask)
            inter = 0 if pixels is None else len(np.intersect1d(pixels, truth))
            out[d.class_id].append(inter / (len(truth) + (0 if pixels is None else len(pixels)) - inter))
    return seq, out


def main(argv=None) -> int:
    from tqdm import tqdm

    p = common.parser(__doc__.split("\n")[0])
    p.add_argument("--step", type=int, default=5, help="every STEP-th frame (default 5)")
    args = p.parse_args(argv)
    seqs = list(common.TRAINING)
    common.check_root(args.kitti_root, seqs)
    data = common.render(args, seqs, "stereo", "pointrcnn")
    rows, report = [], {"command": common.command_line()}
    for median, label in ((5, "median filtered 5 x 5 (the default)"), (1, "unfiltered")):
        with worker_pool(args.workers) as pool:
            jobs = [pool.submit(_sequence, str(data), s, args.step, median) for s in seqs]
            found = dict(job.result() for job in tqdm(jobs, desc=f"segmenting ({label})", unit="seq"))
        for cls, name in ((1, "car"), (2, "pedestrian")):
            iou = np.concatenate([found[s][cls] for s in seqs])
            report.setdefault(label, {})[name] = {"masks": len(iou), "mean_iou": float(iou.mean()),
                                                  "at_least_0.5": float((iou >= 0.5).mean()), "at_least_0.7": float((iou >= 0.7).mean())}
            rows.append([name, label, len(iou), float(iou.mean()), float((iou >= 0.5).mean()), float((iou >= 0.7).mean())])
    args.out.mkdir(parents=True, exist_ok=True)
    common.write_table(args.out / "box_masks.md", "Box evidence's recovered masks against the detections' masks",
                       ["class", "depth for the occlusion test", "masks", "mean IoU", "share IoU >= 0.5", "share IoU >= 0.7"], rows,
                       [f"Command: `{report['command']}`.", __doc__.split("\n\n")[1].replace("\n", " ")])
    common.save_json(args.out / "box_masks.json", report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
