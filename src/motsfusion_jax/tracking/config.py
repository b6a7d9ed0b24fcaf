"""Every threshold of the tracker, with the released code's defaults, loadable from TOML."""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path

from ..host.errors import FormatError
from ..host.formats.mots import CAR, PEDESTRIAN


@dataclass(frozen=True)
class TrackletConfig:
    """Stage 1, 2D tracklets (the paper, Sec. III "2D Tracklet Generation"; released values for TrackR-CNN scores)."""

    car_score_threshold: float = 0.0
    pedestrian_score_threshold: float = 0.9289
    min_mask_area: int = 10  # masks of this many pixels or fewer are dropped
    car_iou_threshold: float = 0.0328
    pedestrian_iou_threshold: float = 0.0162

    def score_threshold(self, class_id: int) -> float:
        return {CAR: self.car_score_threshold, PEDESTRIAN: self.pedestrian_score_threshold}[class_id]

    def iou_threshold(self, class_id: int) -> float:
        return {CAR: self.car_iou_threshold, PEDESTRIAN: self.pedestrian_iou_threshold}[class_id]


def _sections() -> dict[str, type]:
    from .confirmation import ConfirmationConfig
    from .fusion import FusionConfig
    from .merging import MergeConfig
    from .recovery import RecoveryConfig

    return {"tracklets": TrackletConfig, "fusion": FusionConfig, "merging": MergeConfig, "recovery": RecoveryConfig,
            "confirmation": ConfirmationConfig}


def defaults_toml() -> str:
    """Every setting with its default, as a TOML file `load_config` reads back."""
    lines = []
    for name, cls in _sections().items():
        lines.append(f"[{name}]")
        doc = (cls.__doc__ or "").strip().splitlines()[0]
        lines.append(f"# {doc}")
        for f in dataclasses.fields(cls):
            lines.append(f"{f.name} = {getattr(cls(), f.name)!r}")
        lines.append("")
    return "\n".join(lines)


def load_config(path: str | Path | None) -> dict[str, object]:
    """The stage configurations: defaults, overridden by the tables of a TOML file.

    ``[tracklets]``, ``[fusion]``, ``[merging]``, ``[recovery]`` and ``[confirmation]``
    set the fields of `TrackletConfig`, `FusionConfig`, `MergeConfig`, `RecoveryConfig`
    and `ConfirmationConfig`.  Unknown tables or keys and
    values of the wrong type are FormatErrors naming the file and the key.
    """
    sections = _sections()
    configs = {name: cls() for name, cls in sections.items()}
    if path is None:
        return configs
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as err:
        raise FormatError(path, f"cannot read the file: {err.strerror or err}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise FormatError(path, f"not valid TOML: {err}") from None
    for section, values in data.items():
        if section not in sections or not isinstance(values, dict):
            raise FormatError(path, f"unknown section [{section}] (known: {', '.join(f'[{s}]' for s in sections)})")
        fields = {f.name: f for f in dataclasses.fields(sections[section])}
        for key, value in values.items():
            if key not in fields:
                raise FormatError(path, f"[{section}] has no setting {key!r} (known: {', '.join(fields)})")
            default = getattr(configs[section], key)
            if isinstance(default, str):
                if not isinstance(value, str):
                    raise FormatError(path, f"[{section}] {key} must be a string, got {value!r}")
                continue
            if isinstance(default, bool) or not isinstance(value, (int, float)) or (isinstance(default, int) and not isinstance(value, int)):
                raise FormatError(path, f"[{section}] {key} must be a {type(default).__name__}, got {value!r}")
        try:
            configs[section] = dataclasses.replace(configs[section], **values)
        except ValueError as err:
            raise FormatError(path, f"[{section}] {err}") from None
    return configs
