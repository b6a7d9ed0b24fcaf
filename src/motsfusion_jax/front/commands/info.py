"""``motsfusion-jax info``: the versions of the packages the tracker runs on, JAX's backend and its devices."""

from __future__ import annotations

import argparse
import platform
import sys

from ...version import __version__


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("info", help="show versions and the JAX devices in use",
                            description="Print the versions of the packages the tracker runs on, JAX's backend and its devices.")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Print versions and the JAX devices this installation will compute on."""
    import jax
    import numpy
    import optimistix
    import scipy

    print(f"motsfusion-jax {__version__}")
    print(f"python         {platform.python_version()} ({sys.executable})")
    print(f"jax            {jax.__version__}, backend {jax.default_backend()}")
    print(f"optimistix     {optimistix.__version__ if hasattr(optimistix, '__version__') else 'installed'}")
    print(f"numpy          {numpy.__version__}")
    print(f"scipy          {scipy.__version__}")
    print(f"float64        {'enabled' if jax.config.jax_enable_x64 else 'off (set JAX_ENABLE_X64=1 to allow it)'}")
    for device in jax.devices():
        print(f"device         {device.platform}:{device.id} {device.device_kind}")
    from ...core import cache_folder

    folder = cache_folder()
    print(f"compile cache  {folder if folder else 'off (MOTSFUSION_CACHE is empty)'}")
    return 0
