"""Motion-model files: any trained `core.motion_model.MotionModel` that is an equinox module, saved with the
Python file that builds it, so that ``track --motion-model FILE.eqx`` loads it back without that file.

A model file (``train-prior --model FILE.py``; docs/motion_prior.md) defines ``motion_model(config)``, the
untrained model built from the ``[merging]`` settings (`MergeConfig`), exactly as ``track --motion-model
FILE.py`` expects; its floating-point array leaves are the parameters training changes. Saved, it is one
JSON header line (the format, the file's source text and its sha256, the merge settings it was built with,
how it was trained) followed by equinox's serialised leaves. Loading runs the stored source to build the
skeleton and reads the leaves into it: as with any Python file, load only files you trust.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import types
from pathlib import Path

FORMAT = "motsfusion-jax motion model"
VERSION = 1


def module_from_source(source: str, name: str):
    """The module a model file's source text defines (its ``motion_model``, optionally its ``loss``)."""
    module = types.ModuleType(f"motsfusion_motion_model_{hashlib.sha256(source.encode()).hexdigest()[:12]}")
    module.__file__ = name
    exec(compile(source, name, "exec"), module.__dict__)  # noqa: S102  (the user's own model file)
    if not callable(getattr(module, "motion_model", None)):
        raise ValueError(f"{name} defines no function motion_model(config) returning the motion model")
    return module


def _plain_settings(config) -> dict:
    """The merge settings a model is built from, as JSON (names and numbers, a per-class setting as a dict of
    both; an object in `motion_model` left out)."""
    from .config import PerClass

    plain = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}
    return {name: dataclasses.asdict(value) if isinstance(value, PerClass) else value for name, value in plain.items()
            if isinstance(value, (int, float, str, bool, PerClass))}


def model_file_bytes(model, source: str, source_name: str, config, info: dict | None = None) -> bytes:
    """A trained ``model`` (built by ``source``'s ``motion_model(config)``) as a model file's bytes."""
    import equinox as eqx

    header = {"format": FORMAT, "version": VERSION, "source_name": Path(source_name).name, "source": source,
              "source_sha256": hashlib.sha256(source.encode()).hexdigest(), "merging": _plain_settings(config),
              "info": info or {}}
    buf = io.BytesIO()
    buf.write((json.dumps(header) + "\n").encode())
    eqx.tree_serialise_leaves(buf, model)
    return buf.getvalue()


def read_header(path: str | Path) -> dict | None:
    """The JSON header of a ``.eqx`` file (a model file's or a built-in prior's), None if it has none."""
    try:
        with Path(path).open("rb") as f:
            header = json.loads(f.readline())
    except (OSError, ValueError):
        return None
    return header if isinstance(header, dict) else None


def load_model_file(path: str | Path):
    """The trained model of a model file (a `ValueError` naming the file where it is not one)."""
    import equinox as eqx

    from .config import MergeConfig

    path = Path(path)
    header = read_header(path)
    if header is None or header.get("format") != FORMAT:
        raise ValueError(f"{path}: not a motion model file (its first line is not a '{FORMAT}' header)")
    if header.get("version") != VERSION:
        raise ValueError(f"{path}: a motion model file of version {header.get('version')}; this motsfusion-jax reads {VERSION}")
    module = module_from_source(header["source"], f"{path} (stored {header.get('source_name', 'model file')})")
    known = {f.name for f in dataclasses.fields(MergeConfig)}
    skeleton = module.motion_model(MergeConfig(**{k: v for k, v in header.get("merging", {}).items() if k in known}))
    with path.open("rb") as f:
        f.readline()
        try:
            return eqx.tree_deserialise_leaves(f, skeleton)
        except Exception as err:  # equinox raises several kinds on a truncated or mismatched file
            raise ValueError(f"{path}: the model's weights cannot be read ({type(err).__name__}: {err})") from None
