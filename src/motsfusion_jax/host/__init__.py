"""The NumPy host layer (file formats, the sequence model, masks, result files, worker pools); it imports no
other part of the package.

It never computes geometry itself: it gathers work into padded arrays for
`motsfusion_jax.core` and reads and writes what the user brings.
"""

from .errors import FormatError

__all__ = ["FormatError"]
