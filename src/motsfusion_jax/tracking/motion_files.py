"""Motion models by name or file: `load` one, `save` a trained one (docs/core.md, "The motion-model seam").

What a user names (``track --motion-model``, ``eval-prior --model``, ``[merging] motion_model``):

* a built-in name: ``constant-turn`` (the paper's model, the default) or ``stationary``, built from the
  ``[merging]`` settings (`MergeConfig`); ``learned``, the prior trained on the KITTI replay that ships
  with the package (docs/motion_prior.md);
* a Python file (``.py``) defining ``motion_model(config)``, which returns a `core.motion_model.MotionModel`
  built from the ``[merging]`` settings (and optionally ``loss(model, state, targets, mask, backward)``,
  what ``train-prior --model`` minimises);
* a model file (``.eqx``) that `save` (``train-prior``) wrote.

A model file is one JSON header line, then equinox's serialised leaves of the model.  The header names how
the model's skeleton is built before the leaves are read into it: ``"builder": "learned-prior"`` (the
built-in network, `core.learned_prior.new_prior`, its sizes in the header) or ``"builder": "source"`` (the
Python file's text, stored in the header, run again: as with any Python file, load only files you trust),
and carries the merge settings it was built with and how it was trained (``info``).  Files of the two
earlier formats (a ``motion prior`` file of version 1, a ``motion model`` file of version 1) still load.

Every problem is a `MotionModelError` (a `host.errors.FormatError`) naming the file, and for a Python file
the line where it went wrong.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import sys
import traceback
import types
from pathlib import Path

from ..host.errors import FormatError
from .config import MergeConfig, PerClass

FORMAT = "motsfusion-jax motion model"
VERSION = 2
#: the headers of earlier files that `load` still reads: the built-in prior's, and a model file's of version 1
PRIOR_FORMAT, PRIOR_VERSION = "motsfusion-jax motion prior", 1
BUILT_IN = ("constant-turn", "stationary", "learned")
SHIPPED_PRIOR = Path(__file__).resolve().parent.parent / "data" / "learned_prior.eqx"


class MotionModelError(FormatError):
    """A motion model that cannot be loaded: the file (and line) and what is wrong with it."""


def load(spec, config: MergeConfig | None = None):
    """The motion model ``spec`` names (module docstring), built from ``config``'s ``[merging]`` settings
    (default `MergeConfig()`); a `core.motion_model.MotionModel` object is returned as it is."""
    from ..core.motion_model import MOTION_MODELS, MotionModel

    config = config or MergeConfig()
    if isinstance(spec, MotionModel):
        return spec
    if isinstance(spec, Path):
        spec = str(spec)
    if not isinstance(spec, str):
        raise ValueError(f"motion_model must be a name, a file or a MotionModel (summarise and predict), got {type(spec).__name__}")
    if spec in MOTION_MODELS:
        return MOTION_MODELS[spec](config)
    if spec == "learned":
        return shipped_prior()
    if spec.endswith(".eqx"):
        return load_file(spec)
    if spec.endswith(".py"):
        return load_source(spec, config)[1]
    raise ValueError(f"unknown motion model {spec!r} (known: {', '.join(BUILT_IN)}; or a .eqx file from train-prior, "
                     "or a .py file defining motion_model(config))")


@functools.cache
def shipped_prior():
    """The prior that ships with the package (``learned``), read once."""
    return load_file(SHIPPED_PRIOR)


def module_of(source: str, path: str | Path):
    """The module a model file's Python text defines, registered in ``sys.modules`` (equinox's and the
    dataclasses' annotation handling look a module up there) and compiled with nothing inherited from
    this package (a plain annotation such as ``scale: float`` stays a type).  A `MotionModelError` naming
    the file and line where the text does not compile or its top level fails."""
    name = f"motsfusion_motion_model_{hashlib.sha256(source.encode()).hexdigest()[:12]}"
    module = types.ModuleType(name)
    module.__file__ = str(path)
    try:
        code = compile(source, str(path), "exec", dont_inherit=True)
    except SyntaxError as err:
        raise MotionModelError(path, f"not valid Python: {err.msg}", err.lineno) from None
    sys.modules[name] = module
    try:
        exec(code, module.__dict__)  # noqa: S102  (the user's own model file)
    except Exception as err:
        sys.modules.pop(name, None)
        raise _error_in(path, err, "running the file") from None
    if not callable(getattr(module, "motion_model", None)):
        raise MotionModelError(path, "defines no function motion_model(config) returning the motion model")
    return module


def _error_in(path: str | Path, err: Exception, doing: str) -> MotionModelError:
    """A `MotionModelError` at the file's deepest line in ``err``'s traceback (the file alone where none)."""
    line = None
    for frame in traceback.extract_tb(err.__traceback__):
        if frame.filename == str(path):
            line = frame.lineno
    return MotionModelError(path, f"{doing}: {type(err).__name__}: {err}", line)


def built_from(module, path: str | Path, config: MergeConfig):
    """``module.motion_model(config)``, checked to be a motion model (`MotionModelError` where it fails or is not)."""
    from ..core.motion_model import MotionModel

    try:
        model = module.motion_model(config)
    except Exception as err:
        raise _error_in(path, err, "motion_model(config) failed") from None
    if not isinstance(model, MotionModel):
        raise MotionModelError(path, f"motion_model(config) returned {type(model).__name__}, which has no summarise and predict")
    return model


def load_source(path: str | Path, config: MergeConfig | None = None):
    """A Python model file's module and the model its ``motion_model(config)`` builds."""
    path = Path(path)
    if not path.is_file():
        raise MotionModelError(path, "no such motion model file")
    try:
        source = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise MotionModelError(path, f"cannot read the file: {err}") from None
    module = module_of(source, path)
    return module, built_from(module, path, config or MergeConfig())


def plain_settings(config: MergeConfig) -> dict:
    """The merge settings a model is built from, as JSON (a per-class setting as a dict of both classes;
    a motion model given as an object left out)."""
    plain = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}
    return {name: dataclasses.asdict(value) if isinstance(value, PerClass) else value for name, value in plain.items()
            if isinstance(value, (int, float, str, bool, PerClass))}


def model_bytes(model, *, source: str | Path | None = None, config: MergeConfig | None = None, info: dict | None = None) -> bytes:
    """A model as its file holds it (module docstring).  The built-in network (`core.learned_prior.LearnedPrior`)
    needs nothing else; any other model needs ``source``, the Python file whose ``motion_model(config)`` built it."""
    import equinox as eqx

    from ..core.learned_prior import FEATURES, LearnedPrior

    header: dict = {"format": FORMAT, "version": VERSION}
    if isinstance(model, LearnedPrior):
        details = model.details
        header.update(builder="learned-prior", features=list(FEATURES), process_noise=model.process_noise,
                      width=details["width"], depth=details["depth"],
                      info={**{k: v for k, v in details.items() if k not in ("width", "depth")}, **(info or {})})
    else:
        if source is None:
            raise ValueError(f"a {type(model).__name__} is saved with the Python file that builds it (source=)")
        text = Path(source).read_text()
        header.update(builder="source", source_name=Path(source).name, source=text,
                      source_sha256=hashlib.sha256(text.encode()).hexdigest(), merging=plain_settings(config or MergeConfig()),
                      info=info or {})
    buf = io.BytesIO()
    buf.write((json.dumps(header) + "\n").encode())
    eqx.tree_serialise_leaves(buf, model)
    return buf.getvalue()


def save(model, path: str | Path, *, source: str | Path | None = None, config: MergeConfig | None = None,
         info: dict | None = None) -> None:
    """Write `model_bytes` to ``path`` atomically (what `load` reads back)."""
    from ..host.textfile import write_bytes_atomic

    write_bytes_atomic(path, model_bytes(model, source=source, config=config, info=info))


def read_header(path: str | Path) -> dict | None:
    """The JSON header of a model file (of any of the formats `load` reads), None if its first line is none."""
    try:
        with Path(path).open("rb") as f:
            header = json.loads(f.readline())
    except (OSError, ValueError):
        return None
    return header if isinstance(header, dict) else None


def _skeleton(path: Path, header: dict):
    """The untrained model a header describes, which the file's leaves are read into."""
    import jax

    from ..core.learned_prior import FEATURES, new_prior

    fmt, version = header.get("format"), header.get("version")
    if fmt == PRIOR_FORMAT and version == PRIOR_VERSION:  # the built-in prior's own earlier format
        header = {**header, "builder": "learned-prior",
                  "info": {k: v for k, v in header.items() if k not in ("format", "version", "features", "process_noise")}}
    elif fmt == FORMAT and version == 1:  # a model file of the first version: always its source
        header = {**header, "builder": "source"}
    elif fmt not in (FORMAT, PRIOR_FORMAT):
        raise MotionModelError(path, f"not a motion model file (its first line is not a '{FORMAT}' header)")
    elif version != VERSION:
        raise MotionModelError(path, f"a motion model file of version {version}; this motsfusion-jax reads {VERSION} "
                               "(and the version-1 files before it): train it again with train-prior")
    builder = header.get("builder")
    if builder == "learned-prior":
        if header.get("features") != list(FEATURES):
            raise MotionModelError(path, "a prior over other features than this motsfusion-jax computes: train it again with train-prior")
        info = dict(header.get("info", {}), width=header["width"], depth=header["depth"])
        return new_prior(jax.random.key(0), header["width"], header["depth"], header["process_noise"], info)
    if builder == "source":
        stored = f"{path} (stored {header.get('source_name', 'model file')})"
        module = module_of(header["source"], stored)
        known = {f.name for f in dataclasses.fields(MergeConfig)}
        return built_from(module, stored, MergeConfig(**{k: v for k, v in header.get("merging", {}).items() if k in known}))
    raise MotionModelError(path, f"unknown builder {builder!r} in the header (learned-prior or source)")


def load_file(path: str | Path):
    """The trained model of a model file."""
    import equinox as eqx

    path = Path(path)
    if not path.is_file():
        raise MotionModelError(path, "no such motion model file")
    header = read_header(path)
    if header is None:
        raise MotionModelError(path, f"not a motion model file (its first line is not a '{FORMAT}' header)")
    try:
        skeleton = _skeleton(path, header)
    except KeyError as err:
        raise MotionModelError(path, f"the header lacks {err}") from None
    with path.open("rb") as f:
        f.readline()
        try:
            return eqx.tree_deserialise_leaves(f, skeleton)
        except Exception as err:  # equinox raises several kinds on a truncated or mismatched file
            raise MotionModelError(path, f"the model's weights cannot be read ({type(err).__name__}: {err})") from None


def describe(spec) -> dict:
    """What a configuration names as its motion model, for provenance: ``{"name": ...}``, ``{"file": ...,
    "sha256": ...}`` for a file, ``{"object": type name}`` for a model given as an object."""
    if not isinstance(spec, (str, Path)):
        return {"object": type(spec).__name__}
    path = Path(spec)
    if str(spec).endswith((".py", ".eqx")) and path.is_file():
        return {"file": str(path.resolve()), "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
    return {"name": str(spec)}
