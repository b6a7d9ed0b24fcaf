"""Layer 2: the NumPy host layer (file formats, the sequence model; later association and bookkeeping).

It never computes geometry itself: it gathers work into padded arrays for
`motsfusion_jax.core` and reads and writes what the user brings.
"""

from .errors import FormatError

__all__ = ["FormatError"]
