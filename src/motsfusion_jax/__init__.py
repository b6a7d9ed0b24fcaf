"""motsfusion-jax: MOTSFusion multi-object tracking and segmentation on a JAX geometry core.

Its layers import only downwards (tests/test_layers.py checks it):

* `core` (the JAX geometry: se(2), the camera, LOF, the batched fits, the motion, depth and box
  models) and `host` (the NumPy host layer: file formats, the sequence model, masks, workers)
  import no other part of the package;
* `scenes` (the scene generator), `tracking` (the tracker's stages) and `evaluation` (TrackEval's
  metrics on our files) import only `core` and `host`;
* `prior` (the learned motion prior's data and training) renders scenes and runs the tracker;
* `front` (the command line, its executors, the demo, the pictures) sits on top.
"""

from .version import __version__


def __getattr__(name: str):
    # the streaming tracker at the top level, imported on first use (importing the package imports no JAX)
    if name == "OnlineTracker":
        from .tracking.stream import OnlineTracker

        return OnlineTracker
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["OnlineTracker", "__version__"]
