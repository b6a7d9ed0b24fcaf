"""Compiled once per machine: the persistent compilation cache and the padded sizes it relies on.

Every stage pads its batch to a size from `bucket` (a power of two, at least a
floor), so a handful of shapes serve every sequence, and the compiled programs
are kept on disk by JAX's persistent compilation cache, shared by every
process and worker of a user.  Where the cache lives:

* ``JAX_COMPILATION_CACHE_DIR`` set: JAX's own setting is respected as it is;
* else ``MOTSFUSION_CACHE``: that folder, or no cache when it is empty;
* else ``$XDG_CACHE_HOME/motsfusion-jax/jax`` (``~/.cache/motsfusion-jax/jax``).

A cache already configured through ``jax.config`` is left alone.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

CACHE_ENV = "MOTSFUSION_CACHE"


def cache_folder() -> Path | None:
    """The folder the compilation cache uses under the rules above, or None when it is off."""
    configured = jax.config.jax_compilation_cache_dir
    if configured:
        return Path(configured)
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    value = os.environ.get(CACHE_ENV)
    if value is not None:
        return Path(value).expanduser() if value.strip() else None
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "motsfusion-jax" / "jax"


def enable_compilation_cache() -> Path | None:
    """Point JAX's persistent compilation cache at `cache_folder` (the tracker's entry points call it; importing the core does not).

    Every program is kept, however fast it compiled: the tracker compiles
    several dozen small programs per process, and together they cost more than
    the few large ones.
    """
    folder = cache_folder()
    if folder is None or jax.config.jax_compilation_cache_dir or os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return folder
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return folder


def bucket(n: int, minimum: int = 8) -> int:
    """The padded size for ``n`` entries: the smallest power of two that holds them, at least ``minimum``.

    Geometric steps bound the number of distinct shapes (and so of
    compilations) by the logarithm of the largest batch, at most twice the
    memory of the exact size.
    """
    if n < 0 or minimum < 1:
        raise ValueError(f"bucket needs n >= 0 and minimum >= 1, got {n} and {minimum}")
    size = 1 << max(int(n) - 1, 0).bit_length()
    return max(size, minimum)
