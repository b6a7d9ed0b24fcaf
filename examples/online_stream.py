"""Track a sequence folder frame by frame with the streaming API, writing what ``track --mode online`` writes.

    python examples/online_stream.py SEQ_ROOT SEQ OUT

The host readers load each frame's inputs (any source of NumPy arrays would do); `OnlineTracker`
gets them one frame at a time and returns each frame's reported tracks once it has decided them.
Where the detections have masks, OUT/SEQ.txt is a KITTI MOTS file equal to
`motsfusion-jax track --seq-root SEQ_ROOT --out OUT --mode online`; where they are 3D boxes alone (a
folder of PointRCNN files), a KITTI tracking file equal to `track ... --boxes-out OUT --mode online`
(docs/api.md).
"""

import sys
from pathlib import Path

import numpy as np

from motsfusion_jax import OnlineTracker
from motsfusion_jax.host.formats.mots import write_mots_txt
from motsfusion_jax.host.results import tracking_results_text
from motsfusion_jax.host.sequence import Sequence, Tracks
from motsfusion_jax.host.textfile import write_text_atomic


def main(root: str, name: str, out: str) -> None:
    seq = Sequence.load(root, name)  # reads calibration and poses now, every other input per frame
    tracker = OnlineTracker(seq.calib, seq.image_size, name=name)
    records = []
    for t in range(seq.num_frames):
        dets, depth = seq.detections(t), seq.depth(t)
        flow = seq.flow_forward(t - 1) if t > 0 else None  # from the previous frame to this one
        back = seq.flow_backward(t) if t > 0 else None  # from this frame to the previous one
        boxes3d = None
        if dets.boxes3d is not None:  # the detector's boxes in KITTI's reference frame, as its files give them
            boxes3d = dets.boxes3d.copy()
            boxes3d[:, 3:6] -= seq.calib.reference_offset
        records += tracker.step(
            list(dets.masks) if dets.has_masks else None, dets.class_ids, dets.scores, seq.poses[t], boxes=dets.boxes,
            boxes3d=boxes3d, depth=None if depth is None else np.where(depth.valid, depth.depth, np.nan),
            flow=None if flow is None else np.where(flow.valid[..., None], flow.uv, np.nan),
            flow_backward=None if back is None else np.where(back.valid[..., None], back.uv, np.nan))
        # records holds every frame up to t - tracker.delay: write or send them as they come
    records += tracker.finish()
    tracks = Tracks(name, seq.num_frames, tuple(records))
    if "masks" in seq.inputs:
        write_mots_txt(Path(out) / f"{name}.txt", tracks.to_mots_records())
    else:  # 3D boxes alone: KITTI tracking results, each record with its 3D box
        write_text_atomic(Path(out) / f"{name}.txt", tracking_results_text(tracks))


if __name__ == "__main__":
    main(*sys.argv[1:4])
