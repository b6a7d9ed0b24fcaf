"""Input checks at the public boundary of the core.

They run at trace time (shapes and dtypes are static), so they cost nothing
inside a jitted computation and still work under ``jit`` and ``vmap``.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np


def as_jax(x) -> jax.Array:
    """``x`` as a JAX array without compiling anything.

    NumPy data and Python scalars are transferred with ``jax.device_put``
    (``jnp.asarray`` would compile a program per shape to do it, which every
    process pays again even with the persistent cache); JAX arrays and tracers
    pass as they are.  Dtypes are canonicalised as ``jnp.asarray`` does
    (float64 to float32 unless ``jax_enable_x64``; Python scalars stay weakly typed).
    """
    if isinstance(x, (jax.Array, jax.core.Tracer)):
        return x
    if isinstance(x, (np.ndarray, np.generic, bool, int, float)):
        return jax.device_put(x)
    return jnp.asarray(x)


def _describe(shape: Sequence[int | str | None]) -> str:
    parts = ["..."] + ["*" if s is None else str(s) for s in shape]
    return "(" + ", ".join(parts) + ")"


def real_array(name: str, x, trailing: Sequence[int | None] = (), *, exact_ndim: int | None = None,
               keep_numpy: bool = False) -> jax.Array:
    """``x`` as a floating JAX array whose last dimensions are ``trailing``.

    ``None`` in ``trailing`` matches any length.  Integers are converted to
    the default floating dtype; booleans, complex numbers and non-numeric data
    are refused.  Float64 stays float64 only when ``jax_enable_x64`` is on.
    With ``keep_numpy`` a NumPy array is checked and converted alike but stays
    a NumPy array (for a caller that pads it on the host before transferring it).

    Raises:
        ValueError: naming ``name``, the expected shape and what was given.
    """
    dtype = np.result_type(x) if not hasattr(x, "dtype") else np.dtype(x.dtype)
    if dtype.kind not in "fiu":
        raise ValueError(f"{name} must be a real numeric array, got dtype {dtype}")
    if isinstance(x, np.ndarray) and dtype.kind in "iu":
        x = x.astype(jnp.result_type(float))  # converted here, not by a compiled program
    elif isinstance(x, np.ndarray) and dtype.itemsize < 4:
        x = x.astype(np.float32)
    if keep_numpy and isinstance(x, np.ndarray):
        arr = x.astype(jnp.result_type(float), copy=False) if x.dtype == np.float64 else x  # as a transfer would
    else:
        arr = as_jax(x)
    if not jnp.issubdtype(arr.dtype, jnp.floating):
        arr = arr.astype(jnp.result_type(float))
    elif arr.dtype in (jnp.float16, jnp.bfloat16):
        arr = arr.astype(jnp.float32)
    expected = _describe(trailing) if exact_ndim is None else "(" + ", ".join(
        "*" if s is None else str(s) for s in trailing) + ")"
    n = len(trailing)
    ok = arr.ndim >= n and all(
        want is None or have == want for have, want in zip(arr.shape[arr.ndim - n:], trailing)
    )
    if exact_ndim is not None:
        ok = ok and arr.ndim == exact_ndim
    if not ok:
        raise ValueError(f"{name} must have shape {expected}, got {tuple(arr.shape)}")
    return arr


def bool_array(name: str, x, shape: tuple[int, ...], *, keep_numpy: bool = False) -> jax.Array:
    """``x`` as a boolean JAX array of exactly ``shape`` (a NumPy array stays one with ``keep_numpy``)."""
    arr = x if keep_numpy and isinstance(x, np.ndarray) else as_jax(x)
    if arr.dtype != jnp.bool_:
        raise ValueError(f"{name} must be a boolean array, got dtype {arr.dtype}")
    if tuple(arr.shape) != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(arr.shape)}")
    return arr


def common_float(*arrays: jax.Array) -> list[jax.Array]:
    """Cast arrays to their common floating dtype (float32 unless some are float64)."""
    dtype = jnp.result_type(*arrays)
    return [a.astype(dtype) for a in arrays]


def finite_rows(points: jax.Array) -> jax.Array:
    """True where every coordinate of a point (last axis) is finite."""
    return jnp.all(jnp.isfinite(points), axis=-1)


def check_positive(name: str, value) -> None:
    """ValueError naming ``name`` where a concrete ``value`` is not positive (every entry of an array);
    a traced value (under ``jit``, ``vmap`` or ``grad``) is not checked: it has no value yet."""
    if isinstance(value, jax.core.Tracer):
        return
    if not np.all(np.asarray(value) > 0):
        raise ValueError(f"{name} must be positive, got {value}")
