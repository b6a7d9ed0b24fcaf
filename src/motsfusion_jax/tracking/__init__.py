"""The tracker's stages (NumPy bookkeeping around the JAX core; imports only `core` and `host`).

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

import importlib

# where each public name lives; imported on first use, so that reading the configuration
# (`motsfusion-jax config`, `track`'s argument checks) does not pay for importing JAX
_HOME = {
    "TrackletConfig": "config",
    "TrackerConfig": "config",
    "load_config": "config",
    "ConfirmationConfig": "confirmation",
    "TrackEvidence": "confirmation",
    "confirmed_tracks": "confirmation",
    "reported": "confirmation",
    "track_evidence": "confirmation",
    "FusionConfig": "config",
    "TrackletMotion": "fusion",
    "fuse": "fusion",
    "MergeConfig": "config",
    "MergeResult": "merging",
    "merge_tracklets": "merging",
    "track_online": "online",
    "oracle_tracklets": "oracle",
    "to_tracks": "output",
    "MODES": "config",
    "Mode": "config",
    "LinkKind": "config",
    "PerClass": "config",
    "TrackingResult": "pipeline",
    "track_sequence": "pipeline",
    "BoxSilhouetteSegmenter": "recovery",
    "PredictedObject": "recovery",
    "ReconstructionSegmenter": "recovery",
    "RecoveryConfig": "config",
    "Segmenter": "recovery",
    "recover": "recovery",
    "OnlineTracker": "stream",
    "Tracklet": "tracklets",
    "build_tracklets": "tracklets",
}


def __getattr__(name: str):
    if name in _HOME:
        return getattr(importlib.import_module(f".{_HOME[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "BoxSilhouetteSegmenter",
    "ConfirmationConfig",
    "TrackEvidence",
    "confirmed_tracks",
    "reported",
    "track_evidence",
    "FusionConfig",
    "LinkKind",
    "MODES",
    "Mode",
    "PerClass",
    "MergeConfig",
    "MergeResult",
    "OnlineTracker",
    "PredictedObject",
    "ReconstructionSegmenter",
    "RecoveryConfig",
    "Segmenter",
    "TrackingResult",
    "Tracklet",
    "TrackerConfig",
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
