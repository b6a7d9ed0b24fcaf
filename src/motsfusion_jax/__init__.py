"""motsfusion-jax: MOTSFusion multi-object tracking and segmentation on a JAX geometry core.

The package has three layers, each importing only downwards:

* `motsfusion_jax.core`: the JAX core (se(2) geometry, camera model, LOF,
  batched Gauss-Newton fitting);
* the NumPy host layer (association, bookkeeping, I/O);
* `motsfusion_jax.front`: the command line.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("motsfusion-jax")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0+unknown"


def __getattr__(name: str):
    # the streaming tracker at the top level, imported on first use (importing the package imports no JAX)
    if name == "OnlineTracker":
        from .tracking.stream import OnlineTracker

        return OnlineTracker
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["OnlineTracker", "__version__"]
