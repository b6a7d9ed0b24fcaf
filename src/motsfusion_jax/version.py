"""The package's version (its installed metadata), in a module that imports nothing else of the package,
so that every layer may ask for it."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("motsfusion-jax")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0+unknown"
