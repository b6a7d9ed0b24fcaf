"""The tracker (NumPy bookkeeping around the JAX core; imports only `core` and `host`); docs/tracking.md, "The layout".

The stages are sibling modules that one orchestrator (`pipeline`) drives, each given the sequence's evidence
(`evidence`: masks with depth, 3D boxes, or both): stage 1 (`tracklets`), stage 3 (`fusion`), stage 4
(`merging`, offline and online), stage 5 (`recovery`), the output (`output`, `confirmation`).  What travels
between them are the types of `records`; `geometry` holds the host side of the geometry they share; the
settings are one `TrackerConfig` (`config`).  `track_sequence` runs any mode end to end, `OnlineTracker` the
online mode on a live stream, `build_tracklets`, `fuse`, `merge_tracklets` and `recover` one stage each with
the evidence a configuration chooses.
"""

from ..core.exports import lazy_exports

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
    "MergeConfig": "config",
    "RecoveryConfig": "config",
    "MODES": "config",
    "Mode": "config",
    "LinkKind": "config",
    "PerClass": "config",
    "Detection": "records",
    "FillEntry": "records",
    "MergeResult": "records",
    "PairToFit": "records",
    "RecoveredTracklet": "records",
    "Tracklet": "records",
    "TrackletMotion": "records",
    "Evidence": "evidence",
    "resolve": "evidence",
    "oracle_tracklets": "oracle",
    "to_tracks": "output",
    "TrackingResult": "result",
    "track_sequence": "pipeline",
    "build_tracklets": "pipeline",
    "fuse": "pipeline",
    "merge_tracklets": "pipeline",
    "recover": "pipeline",
    "BoxSilhouetteSegmenter": "segmenters",
    "PredictedObject": "segmenters",
    "ReconstructionSegmenter": "segmenters",
    "Segmenter": "segmenters",
    "OnlineTracker": "stream",
}


__getattr__, __all__ = lazy_exports(__name__, _HOME)
