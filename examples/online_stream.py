"""Track a sequence folder frame by frame with the streaming API, writing a KITTI MOTS result file.

    python examples/online_stream.py SEQ_ROOT SEQ OUT

The host readers load each frame's inputs (any source of NumPy arrays would do); `OnlineTracker`
gets them one frame at a time and returns each frame's reported tracks once it has decided them.
The file equals `motsfusion-jax track --seq-root SEQ_ROOT --mode online` (docs/api.md).
"""

import sys
from pathlib import Path

import numpy as np

from motsfusion_jax import OnlineTracker
from motsfusion_jax.host.formats.mots import write_mots_txt
from motsfusion_jax.host.sequence import Sequence, Tracks


def main(root: str, name: str, out: str) -> None:
    seq = Sequence.load(root, name)  # reads calibration and poses now, every other input per frame
    tracker = OnlineTracker(seq.calib, seq.image_size, name=name)
    records = []
    for t in range(seq.num_frames):
        dets, depth = seq.detections(t), seq.depth(t)
        flow = seq.flow_forward(t - 1) if t > 0 else None  # from the previous frame to this one
        back = seq.flow_backward(t) if t > 0 else None  # from this frame to the previous one
        records += tracker.step(
            list(dets.masks), dets.class_ids, dets.scores, seq.poses[t], boxes=dets.boxes,
            depth=None if depth is None else np.where(depth.valid, depth.depth, np.nan),
            flow=None if flow is None else np.where(flow.valid[..., None], flow.uv, np.nan),
            flow_backward=None if back is None else np.where(back.valid[..., None], back.uv, np.nan))
        # records holds every frame up to t - tracker.delay: write or send them as they come
    records += tracker.finish()
    write_mots_txt(Path(out) / f"{name}.txt", Tracks(name, seq.num_frames, tuple(records)).to_mots_records())


if __name__ == "__main__":
    main(*sys.argv[1:4])
