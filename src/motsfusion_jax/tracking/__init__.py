"""The tracker's stages (host layer: NumPy bookkeeping around the JAX core).

Stage 1 (`build_tracklets`): short 2D tracklets from flow-warped mask IoU and
Hungarian assignment.  Stage 3 (`fuse`): every tracklet's per-frame-pair 3D
motion from one batched se(2) fit, object centres and their covariances.
Stage 4 (`merge_tracklets`, online: `track_online`): tracklets linked through
occlusions by the consistency of their extrapolated 3D motion.  Stage 5
(`recover`): missing detections filled from that motion, masks from a
`Segmenter`.  The output policy (`ConfirmationConfig`) reports only tracks
whose detections confirm them.  `track_sequence` runs any mode end to end; `oracle_tracklets`
associates detections to the ground truth (the upper bound); `to_tracks`
makes non-overlapping masks and renumbered ids, as MOTS result files require.
"""

from .config import TrackletConfig, load_config
from .confirmation import ConfirmationConfig, TrackEvidence, confirmed_tracks, reported, track_evidence
from .fusion import FusionConfig, TrackletMotion, fuse
from .merging import MergeConfig, MergeResult, merge_tracklets
from .online import track_online
from .oracle import oracle_tracklets
from .output import to_tracks
from .pipeline import MODES, TrackingResult, track_sequence
from .recovery import Prediction, ReconstructionSegmenter, RecoveryConfig, Segmenter, recover
from .tracklets import Tracklet, build_tracklets

__all__ = [
    "ConfirmationConfig",
    "TrackEvidence",
    "confirmed_tracks",
    "reported",
    "track_evidence",
    "FusionConfig",
    "MODES",
    "MergeConfig",
    "MergeResult",
    "Prediction",
    "ReconstructionSegmenter",
    "RecoveryConfig",
    "Segmenter",
    "TrackingResult",
    "Tracklet",
    "TrackletConfig",
    "TrackletMotion",
    "build_tracklets",
    "fuse",
    "load_config",
    "merge_tracklets",
    "oracle_tracklets",
    "recover",
    "to_tracks",
    "track_online",
    "track_sequence",
]
