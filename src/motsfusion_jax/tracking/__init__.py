"""The tracker's stages (host layer: NumPy bookkeeping around the JAX core).

Stage 1 (`build_tracklets`): short 2D tracklets from flow-warped mask IoU and
Hungarian assignment.  Stage 3 (`fuse`): every tracklet's per-frame-pair 3D
motion from one batched se(2) fit, object centres and their covariances.  `oracle_tracks`: detections associated to the ground
truth, the upper bound.  `to_tracks`: non-overlapping masks and renumbered ids,
as MOTS result files require.
"""

from .config import TrackletConfig, load_config
from .fusion import FusionConfig, TrackletMotion, fuse
from .oracle import oracle_tracklets
from .output import to_tracks
from .tracklets import Tracklet, build_tracklets

__all__ = [
    "FusionConfig",
    "Tracklet",
    "TrackletConfig",
    "TrackletMotion",
    "build_tracklets",
    "fuse",
    "load_config",
    "oracle_tracklets",
    "to_tracks",
]
