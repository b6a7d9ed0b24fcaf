"""Every threshold of the tracker, with the released code's defaults, loadable from TOML."""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Generic, Literal, Protocol, TypeVar, get_args, get_origin, get_type_hints

from ..core.settings import BOX_NOISE, PROCESS_NOISE, FitConfig, LofConfig
from ..host.errors import FormatError
from ..host.formats.mots import CAR, PEDESTRIAN, ObjectClass


class Tracklet(Protocol):
    """What recovery's settings judge of a tracklet (`tracklets.Tracklet` is one)."""

    start: int
    end: int
    frames: list[int]

NO_GAP_LIMIT = 1_000_000  # a gap bound that never binds
OFFLINE = "offline"  # an online threshold that is the offline one (`ConfirmationConfig.online_min_detections`), in TOML

T = TypeVar("T")


@dataclass(frozen=True)
class PerClass(Generic[T]):
    """A setting with one value per tracked class: ``config.score_threshold[class_id]``.

    In TOML a table, ``score_threshold = {car = 0.5, pedestrian = 0.2}`` (a class left out keeps its
    value), or one value for both.  A configuration built in Python takes a `PerClass`, one value
    for both, or a ``{"car": ..., "pedestrian": ...}`` dict (a class left out keeps its default)."""

    car: T
    pedestrian: T

    def __getitem__(self, class_id: int) -> T:
        if class_id == CAR:
            return self.car
        if class_id == PEDESTRIAN:
            return self.pedestrian
        raise KeyError(f"no per-class setting for class {class_id!r} (tracked: {CAR} car, {PEDESTRIAN} pedestrian)")

    def replace(self, cls: int | str, value: T) -> "PerClass[T]":
        """These values with one class's changed (``cls``: a class id, or ``"car"`` / ``"pedestrian"``)."""
        return dataclasses.replace(self, **{_class_name(cls): value})

    def items(self) -> tuple[tuple[ObjectClass, T], ...]:
        return ((ObjectClass.CAR, self.car), (ObjectClass.PEDESTRIAN, self.pedestrian))


CLASS_NAMES = tuple(c.label for c in ObjectClass)  # PerClass's fields, the TOML tables' keys


def _class_name(cls: int | str) -> str:
    if cls in CLASS_NAMES:
        return cls
    if not isinstance(cls, str) and cls in (CAR, PEDESTRIAN):
        return ObjectClass(cls).label
    raise KeyError(f"no per-class setting for class {cls!r} (tracked: car, pedestrian)")


def _check_classes(name: str, value: dict) -> None:
    """ValueError where a per-class table has a key that is not a tracked class."""
    unknown = [str(k) for k in value if k not in CLASS_NAMES]
    if unknown:
        raise ValueError(f"{name} has values for car and pedestrian only, got {', '.join(sorted(unknown))}")


def _as_per_class(name: str, value, default: PerClass):
    if isinstance(value, PerClass):
        return value
    if isinstance(value, dict):
        _check_classes(name, value)
        return dataclasses.replace(default, **value)
    return PerClass(value, value)


class Mode(StrEnum):
    """The tracking modes (a str wherever a str is expected: ``track --mode``, file names, JSON)."""

    ORACLE = "oracle"  # ground-truth association (an upper bound)
    TRACKLETS_2D = "2d"  # stage 1's 2D tracklets
    NOFILL = "nofill"  # + 3D merging
    FULL = "full"  # + recovery of missed detections (the default)
    ONLINE = "online"  # forward-only merging and filling


MODES = tuple(m.value for m in Mode)


class LinkKind(StrEnum):
    """Which sides of a merge candidate were extrapolated by their own motion (stage 4, `merging`)."""

    BOTH = "both"  # both ends had trusted motion
    EARLIER = "earlier"  # only the earlier tracklet's end
    LATER = "later"  # only the later tracklet's start
    STATIONARY = "stationary"  # neither: both taken as standing still, their covariance growing with the gap
    OUT_OF_REACH = "out of reach"  # no finite distance (not a candidate)


def check_choices(config) -> None:
    """Raise ValueError naming the field and the allowed values where a `Literal` setting has another value."""
    for name, hint in get_type_hints(type(config)).items():
        if get_origin(hint) is Literal and getattr(config, name) not in get_args(hint):
            allowed = ", ".join(repr(a) for a in get_args(hint))
            raise ValueError(f"{name} must be one of {allowed}, got {getattr(config, name)!r}")


class _Choices:
    """Checks the `Literal` settings when a configuration is built (from Python or from TOML), and makes
    every per-class setting a `PerClass` (from one value for both classes, or a dict of some)."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            if isinstance(f.default, PerClass):
                object.__setattr__(self, f.name, _as_per_class(f.name, getattr(self, f.name), f.default))
        check_choices(self)


@dataclass(frozen=True)
class TrackletConfig(_Choices):
    """Stage 1, 2D tracklets (the paper, Sec. III "2D Tracklet Generation"; released values for TrackR-CNN scores)."""

    score_threshold: PerClass[float] = PerClass(0.0, 0.9289)
    min_mask_area: int = 10  # masks of this many pixels or fewer are dropped
    iou_threshold: PerClass[float] = PerClass(0.0328, 0.0162)
    # A detection continues a tracklet only when its mask's median measured depth is within this fraction of
    # the tracklet's last mask's (inf: no test); chosen by cross-validation, experiments/results/depth_gate.md.
    max_depth_change: PerClass[float] = PerClass(0.15, 0.15)
    # Box evidence (3D detections, docs/tracking.md): a detection continues a tracklet when its centre lies within
    # this many metres (bird's-eye, world) of the tracklet's centre predicted one frame ahead,
    box_distance: PerClass[float] = PerClass(1.5, 0.5)
    # at its mean velocity over this many of its last frames (2: the last two alone; docs/tracking.md, Evidence)
    box_velocity_frames: int = 2
    # and a tracklet missed in a frame claims, for this many frames after, the detections nearest its predicted
    # centre against the other tracklets (they start new tracklets; 0: none; docs/tracking.md, Evidence)
    box_claim_frames: int = 1

    def __post_init__(self):
        super().__post_init__()
        for name, least in (("box_velocity_frames", 2), ("box_claim_frames", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise ValueError(f"{name} must be a whole number of frames, at least {least}, got {value!r}")


@dataclass(frozen=True)
class FusionConfig(_Choices):
    """Stage 3, dynamic 3D object fusion (released values)."""

    max_points: int = 200
    lof: LofConfig = LofConfig()  # the Local Outlier Factor filter of each pair's correspondences (core.LofConfig)
    # how every pair's motion is fitted (core.FitConfig): robust None (the paper: plain least squares), "huber" or
    # "cauchy", its scale (metres of point distance; stereo-whitened: standard deviations) and reweighting rounds;
    # the Gauss-Newton steps of the stereo-whitened fit and where it starts (the plain fit's motion, or "zero")
    fit: FitConfig = FitConfig()
    point_weighting: Literal["none", "stereo"] = "none"  # none: the paper's plain fit; stereo: each residual whitened by its points'
    # stereo covariances (better turns of far objects, but measured no better for merging: docs/tracking.md)
    point_noise: float = 0.05  # metres (each axis) added to a point's stereo std: flow and mask-edge error
    depth_model: Literal["stereo", "lidar", "mono"] = "stereo"  # the uncertainty of a point from the depth map
    # (core.depth_model): whitened residuals and every centre's covariance; set it to the depth source
    seed: int = 0
    # What measures an object in 3D (docs/tracking.md, "Evidence"): depth (masks' pixels through the depth map and
    # the flow, the paper), boxes (a 3D detector's boxes), both (the paper's stages, each centre measured by its
    # detection's 3D box), or auto: boxes where the detections carry 3D boxes (held out better than depth), else depth.
    evidence: Literal["auto", "depth", "boxes", "both"] = "auto"
    # Box evidence: whether a box's heading measures the object's turn (else only its centre moves; PointRCNN's
    # pedestrian headings scatter by about 0.15 rad from frame to frame, its cars' by 0.02).
    box_heading: PerClass[bool] = PerClass(True, False)
    # Box evidence: (sigma at 0 m, growth per metre) along the viewing ray, then across it, of a box centre
    # (core.box_model.RangeBoxNoise; fitted to PointRCNN by experiments/box_noise.py).
    box_noise: PerClass[tuple[float, ...]] = PerClass(*BOX_NOISE)

    def __post_init__(self):
        super().__post_init__()
        for name, cls in (("lof", LofConfig), ("fit", FitConfig)):
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"{name} must be a core.{cls.__name__}, got {type(getattr(self, name)).__name__}")
        noise = {}
        for cls, value in self.box_noise.items():
            value = noise[cls.label] = tuple(float(v) for v in value)
            if len(value) != 4 or any(v < 0 for v in value) or value[0] + value[2] <= 0:
                raise ValueError(f"box_noise's {cls.label} must be four non-negative numbers (sigma at 0 m and per metre along "
                                 f"the ray, then across it), not all zero at 0 m, got {list(value)}")
        object.__setattr__(self, "box_noise", PerClass(**noise))


@dataclass(frozen=True)
class MergeConfig(_Choices):
    """Stage 4, 3D tracklet merging (threshold tuned on the KITTI replay, see experiments/README.md)."""

    residual_threshold: float = 1.0  # TMR transforms have a residual under this (released: 1.6 on the norm)
    residual_measure: Literal["rms", "norm", "chi2"] = "rms"  # rms (metres per point) or norm (released: sqrt of the sum of squares), both
    # under residual_threshold; or chi2, the fit's reduced chi-square under chi2_threshold (for whitened fits)
    chi2_threshold: float = 1.0
    max_turn: float = 0.15  # radians per frame: a fit turning faster is not trusted (few, noisy points)
    turn_weight: float = 1.0  # scales the extrapolated turn rate (0: straight-line extrapolation)
    tmr_min_length: int = 2  # at least this many contiguous trusted transforms
    max_gap: int = 20  # N: candidates start at most this many frames after a tracklet ends
    # merge when the average Mahalanobis distance is under this (pedestrians turn and stop: their extrapolation is weaker)
    threshold: PerClass[float] = PerClass(3.0, 0.7)
    # frames a link between two ends without trusted motion ("stationary": both predicted standing still, their
    # covariance growing with the gap) may bridge
    max_stationary_gap: PerClass[int] = PerClass(NO_GAP_LIMIT, NO_GAP_LIMIT)
    process_noise: float = PROCESS_NOISE  # metres per extrapolated frame added (in quadrature) to the stereo std
    centre_noise: float = 0.5  # metres added (in quadrature) to every centre's stereo std: a partly seen object's centre
    independent_points: int = 20  # the centre's stereo covariance is a point's x (pi/2) / min(points, this); 1: the paper's
    reconstruction_frames: int = 10  # an end's centre comes from the fused points of this many frames
    end_centre: Literal["median", "extent", "clearest"] = "clearest"  # median of the fused points (the paper's centre); extent: the middle of their extent;
    # clearest: the median centre of the frame with the largest mask, moved to the end
    link_rule: Literal["nearest", "hungarian", "closest"] = "nearest"  # nearest (soonest consistent successor first) or hungarian (least total distance)
    motion_model: str = "constant-turn"  # how ends are summarised and predicted: constant-turn (the paper), stationary,
    # or a Python file whose motion_model(config) returns one (docs/core.md, "The motion-model seam")

    def link_threshold(self, class_id: int, kind: str, gap: int) -> float:
        """The distance a candidate of this class, kind (`LinkKind`) and gap (frames from the end to
        the start) must stay under: the class's threshold, or none for a stationary link over too long a gap."""
        too_long = kind == LinkKind.STATIONARY and gap > self.max_stationary_gap[class_id]
        return float("-inf") if too_long else self.threshold[class_id]


@dataclass(frozen=True)
class RecoveryConfig:
    """Stage 5, missing-detection recovery (released values)."""

    weight_interpolated: float = 0.5
    weight_flow: float = 0.4
    weight_projected: float = 0.1
    heading_min_motion: float = 0.7  # metres per frame: slower objects take their heading from PCA
    check_factor: float = 1.8
    check_max: float = 4.0  # metres
    check_end: float = 3.0  # metres, at track ends
    min_spread: float = 0.3  # metres: floor of the measured spread the check scales
    min_aspect_change: float = 0.5  # the box's aspect ratio against the last real box's
    max_aspect_change: float = 2.5
    margin_x: int = 20  # pixels the box keeps from the left and right borders at track ends
    margin_y: int = 10  # and from the top and bottom
    max_extension: int = 20  # frames filled at most beyond a track's end (or before its start)
    depth_tolerance: float = 1.0  # metres; plus relative_tolerance x depth
    relative_tolerance: float = 0.05
    min_visible: float = 0.5  # fraction of the projected object that must be visible
    min_mask_area: int = 10
    min_track_length: int = 5  # only tracks with this many detected frames are filled (one-frame false positives are not)
    min_tracklet_length: int = 3  # and only tracks with a 2D tracklet of at least this many frames

    def extends(self, tracklet: Tracklet) -> bool:
        """Whether a track is extended beyond this, its first or last, tracklet."""
        return tracklet.end - tracklet.start + 1 >= self.min_tracklet_length

    def fills(self, tracklets: list[Tracklet]) -> bool:
        """Whether a track made of these (detected) tracklets is filled at all."""
        return (sum(len(tr.frames) for tr in tracklets) >= self.min_track_length
                and max((tr.end - tr.start + 1 for tr in tracklets), default=0) >= self.min_tracklet_length)


#: the logistic model's inputs: the fill's features, scaled to about unit range, and its track's evidence
FILL_INPUTS = ("gap / 10", "reach / 5 m", "sigma / 1 m", "moving", "visible", "check", "agreement", "mean score",
               "log(detections) / 3")
#: the fill models `experiments/tune.py` fitted on the fills of all twelve training sequences (simulated
#: detections), bias first, then one weight per `FILL_INPUTS`
CAR_FILL_MODEL = (
    -2.760765670438206, -3.040725667224901, -3.4413473834242367,
    -2.113443797903666, 2.482114804097441, 4.560803173055916,
    0.1867188423473866, 2.1169009686314024, 0.7139004635801494,
    0.34653790788904903,
)
PEDESTRIAN_FILL_MODEL = (
    -0.43420827662432754, -5.236167116410422, -0.5882748552091658,
    -4.019346098311425, 0.8993177539541248, 3.1716528485926285,
    0.9590402812355381, 1.4442711231958933, 0.02383486284508738,
    1.069435009317549,
)

#: the entry model's inputs, per detected entry of a track: its detection's score (log-odds, clipped to +-12,
#: over 6); its mask's pixels (log, over 3); the share of its detection's mask it keeps once overlapping masks
#: are shared out; its track's average score (log-odds over 6) and detections (log, over 3), as the thresholds
#: judge them; and its frames from the track's first or last detection, whichever is nearer (at most 9,
#: log(1 + frames) / 2)
ENTRY_INPUTS = ("score", "log(pixels) / 3", "kept", "mean score", "log(detections) / 3", "ends")


@dataclass(frozen=True)
class ConfirmationConfig(_Choices):
    """Output policy: which tracks are reported (chosen by cross-validation, docs/tracking.md)."""

    # Defaults: chosen on the twelve KITTI training sequences (simulated detections, scores in [0, 1]);
    # 1 / 0.0 / 1 / NO_GAP_LIMIT / () / 0.0 (min_detection_score) / 0 (min_mask_area) / () (entry_model) reports
    # every track and every fill.
    min_detections: PerClass[int] = PerClass(3, 2)
    min_mean_score: PerClass[float] = PerClass(0.9, 0.0)  # in the detector's score units
    min_detections_to_fill: PerClass[int] = PerClass(1, 1)  # recovered entries need this many detections in their track
    # frames from a recovered entry to the track's nearest detection (the fill model judges the distance, among the rest)
    max_fill_gap: PerClass[int] = PerClass(NO_GAP_LIMIT, NO_GAP_LIMIT)
    # logistic weights, bias first, over FILL_INPUTS; (): confidence 1
    fill_model: PerClass[tuple[float, ...]] = PerClass(CAR_FILL_MODEL, PEDESTRIAN_FILL_MODEL)
    min_fill_confidence: PerClass[float] = PerClass(0.65, 0.5)  # a fill is reported when its confidence is at least this
    # A confirmed track's detected entry is reported only when its own detection scored at least this (0: every
    # one; fills are judged by the fill rules above): a detector's doubtful detections inside good tracks.
    min_detection_score: PerClass[float] = PerClass(0.7, 0.0)
    # No entry (detected or recovered) whose mask is smaller than this many pixels is reported (0: any size).
    # A small mask is a far or mostly hidden object: a few pixels of error in its box, or a centre a metre off,
    # take its IoU with the object under 0.5, where it counts as a false positive, and the object stays missed.
    min_mask_area: PerClass[int] = PerClass(50, 100)
    # A confirmed track's detected entry with a mask is reported only when the entry model's confidence that it
    # matches an object is at least min_entry_confidence: logistic weights, bias first, over ENTRY_INPUTS
    # (() : no model). It weighs the detection's score against its mask's size and what the track says; under
    # a model, min_mask_area holds for fills only.
    entry_model: PerClass[tuple[float, ...]] = PerClass((), ())
    min_entry_confidence: PerClass[float] = PerClass(0.5, 0.5)
    # How a track's detection scores are averaged: "mean" of the scores, or "logit": the mean of their log-odds
    # mapped back to a probability (naive Bayes over the detections; one confident detection outweighs a doubtful
    # one as the detector's own logits do; AB3DMOT's track filter averages PointRCNN's logits).
    score_average: Literal["mean", "logit"] = "mean"
    # The online mode judges frame t on the track's detections up to t plus its delay: early in a track, its
    # first few, whose scores run lower than a whole track's.  So it has thresholds of its own in place of
    # min_detections and min_mean_score (None, in TOML "offline": the offline one; experiments/tune.py chooses
    # them on the online mode's results at the delay the offline ones give it).  They are settings of their
    # own: a configuration that changes min_detections or min_mean_score for the online mode sets them too.
    online_min_detections: PerClass[int | None] = PerClass(3, None)
    online_min_mean_score: PerClass[float | None] = PerClass(0.7, None)
    # Frames the online mode waits beyond its minimum detections - 1 before it reports a frame: more of the
    # track's detections judged (its average score above all), for a longer delay.
    online_extra_delay: PerClass[int] = PerClass(0, 0)

    def __post_init__(self):
        super().__post_init__()
        for name in ("min_detections", "min_detections_to_fill", "max_fill_gap"):
            for cls, value in getattr(self, name).items():
                if value < 1:
                    raise ValueError(f"{name}'s {cls.label} must be at least 1, got {value}")
        for cls, value in self.min_mask_area.items():
            if value < 0:
                raise ValueError(f"min_mask_area's {cls.label} must be at least 0, got {value}")
        for cls, value in self.online_extra_delay.items():
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"online_extra_delay's {cls.label} must be a whole number of frames, at least 0, got {value!r}")
        for name in ("online_min_detections", "online_min_mean_score"):  # "offline", as in TOML, is None
            object.__setattr__(self, name, PerClass(**{cls.label: None if value == OFFLINE else value
                                                       for cls, value in getattr(self, name).items()}))
        for cls, value in self.online_min_mean_score.items():
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))):
                raise ValueError(f"online_min_mean_score's {cls.label} must be a number (or unset), got {value!r}")
        for cls, value in self.online_min_detections.items():
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ValueError(f"online_min_detections's {cls.label} must be a whole number, at least 1 (or unset), got {value!r}")
        for name, inputs in (("fill_model", FILL_INPUTS), ("entry_model", ENTRY_INPUTS)):
            models = {}
            for cls, model in getattr(self, name).items():
                model = models[cls.label] = tuple(float(v) for v in model)
                if len(model) not in (0, len(inputs) + 1):
                    raise ValueError(f"{name}'s {cls.label} must hold {len(inputs) + 1} weights (bias, then "
                                     f"{', '.join(inputs)}) or none, got {len(model)}")
            object.__setattr__(self, name, PerClass(**models))

    def thresholds(self, class_id: int, online: bool = False) -> tuple[int, float]:
        """The minimum detections and minimum average score of a reported track of this class (``online``: the
        online mode's, ``online_min_*`` where set)."""
        need, floor = self.min_detections[class_id], self.min_mean_score[class_id]
        if online:
            own_need, own_floor = self.online_min_detections[class_id], self.online_min_mean_score[class_id]
            need, floor = need if own_need is None else own_need, floor if own_floor is None else own_floor
        return need, floor

    def online_delay(self, class_id: int) -> int:
        """Frames the online mode waits before it reports a frame of this class."""
        return self.thresholds(class_id, online=True)[0] - 1 + self.online_extra_delay[class_id]


#: the stage sections of a `TrackerConfig` (and the tables of its TOML file)
SECTIONS: dict[str, type] = {"tracklets": TrackletConfig, "fusion": FusionConfig, "merging": MergeConfig, "recovery": RecoveryConfig,
                             "confirmation": ConfirmationConfig}


#: The settings box evidence uses instead of the general defaults (a 3D detector's boxes measure an object
#: far better than a stereo depth map, and PointRCNN's scores and false positives differ from a mask
#: detector's); chosen on folds of the KITTI training sequences by experiments/box_only.py
BOX_DEFAULTS: dict[str, dict[str, object]] = {
    "tracklets": {"score_threshold": PerClass(0.5, 0.2)},
    "merging": {"threshold": PerClass(1.5, 0.5)},
    "confirmation": {"score_average": "logit", "min_detections": PerClass(4, 6), "min_mean_score": PerClass(0.962, 0.9),
                     "max_fill_gap": PerClass(1, 3), "fill_model": PerClass((), ()), "online_extra_delay": PerClass(6, 6),
                     "min_detection_score": PerClass(0.0, 0.0), "min_mask_area": PerClass(0, 0), "entry_model": PerClass((), ()),
                     "online_min_detections": PerClass(None, None), "online_min_mean_score": PerClass(None, None)},
}


@dataclass(frozen=True)
class BoxOverlay:
    """What box evidence sets instead of the stage sections: ``(setting, value)`` pairs per section.

    `load_config` fills it from `BOX_DEFAULTS` and then from the TOML file's ``[boxes.SECTION]``
    tables; `TrackerConfig.for_evidence` applies it to the stage sections when a sequence is tracked
    from 3D boxes (``FusionConfig.evidence``)."""

    tracklets: tuple[tuple[str, object], ...] = ()
    fusion: tuple[tuple[str, object], ...] = ()
    merging: tuple[tuple[str, object], ...] = ()
    recovery: tuple[tuple[str, object], ...] = ()
    confirmation: tuple[tuple[str, object], ...] = ()

    @staticmethod
    def of(overrides: dict[str, dict[str, object]]) -> "BoxOverlay":
        return BoxOverlay(**{name: tuple(sorted(values.items())) for name, values in overrides.items()})

    def updated(self, section: str, values: dict[str, object]) -> "BoxOverlay":
        return dataclasses.replace(self, **{section: tuple(sorted({**dict(getattr(self, section)), **values}.items()))})


@dataclass(frozen=True)
class TrackerConfig:
    """Every setting of the tracker: one typed section per stage, where every default is written, and what
    box evidence uses instead (``boxes``, a `BoxOverlay` on top of `BOX_DEFAULTS`).

    ``load_config(path)`` reads one from TOML (``[tracklets]``, ``[fusion]`` with ``[fusion.fit]`` and
    ``[fusion.lof]``, ``[merging]``, ``[recovery]``, ``[confirmation]``, ``[boxes.SECTION]``); `replace`
    changes sections or settings in Python; `for_evidence` gives the settings a sequence is tracked with.
    `tracking.resolve` turns the names in it (the motion model, the depth and box models) into objects,
    once, at the entry point."""

    tracklets: TrackletConfig = TrackletConfig()
    fusion: FusionConfig = FusionConfig()
    merging: MergeConfig = MergeConfig()
    recovery: RecoveryConfig = RecoveryConfig()
    confirmation: ConfirmationConfig = ConfirmationConfig()
    boxes: BoxOverlay = BoxOverlay.of(BOX_DEFAULTS)

    def replace(self, **changes) -> "TrackerConfig":
        """These settings with sections replaced: ``replace(merging=MergeConfig(...))``, or some of a section's
        settings changed: ``replace(merging={"threshold": PerClass(2.0, 0.5)})``."""
        out = {}
        for name, value in changes.items():
            if name not in SECTIONS and name != "boxes":
                raise ValueError(f"TrackerConfig has no section {name!r} (sections: {', '.join(SECTIONS)}, boxes)")
            out[name] = dataclasses.replace(getattr(self, name), **value) if isinstance(value, dict) and name != "boxes" else value
        return dataclasses.replace(self, **out)

    def for_evidence(self, evidence: str) -> "TrackerConfig":
        """The settings a sequence tracked from this evidence uses: for ``boxes`` each section with its `BoxOverlay`
        settings (box evidence's own defaults, then the file's ``[boxes.SECTION]``), else these."""
        if evidence != "boxes":
            return self
        return dataclasses.replace(self, **{name: dataclasses.replace(getattr(self, name), **dict(getattr(self.boxes, name)))
                                            for name in SECTIONS})

    def toml(self) -> str:
        """These settings as a TOML file that `load_config` reads back: every section's settings, then the
        ``[boxes.SECTION]`` settings box evidence uses instead."""
        lines = []
        for name, cls in SECTIONS.items():
            lines.append(f"[{name}]")
            lines += [f"{f.name} = {_toml_value(getattr(getattr(self, name), f.name), f.name)}" for f in dataclasses.fields(cls)]
            lines.append("")
        for name in SECTIONS:
            values = dict(getattr(self.boxes, name))
            if values:
                lines.append(f"[boxes.{name}]")
                lines += [f"{key} = {_toml_value(value, key)}" for key, value in values.items()]
                lines.append("")
        return "\n".join(lines)


#: how TOML spells a setting whose value is None: an online threshold that is the offline one
#: (`ConfirmationConfig.online_min_detections`, `OFFLINE`), the plain fit (`core.FitConfig.robust`), a fit's default tolerance
NONE_SPELLING = {"online_min_detections": OFFLINE, "online_min_mean_score": OFFLINE, "robust": "none", "rtol": "default",
                 "atol": "default"}
#: what such a setting is when it is not None
NONE_OR = {"online_min_detections": "number", "online_min_mean_score": "number", "robust": "string", "rtol": "number",
           "atol": "number"}
#: settings that moved into a table of their own: the old key, then the table and the key there
MOVED = {"fusion": {"lof_neighbours": ("lof", "neighbours"), "lof_min_points": ("lof", "min_points"),
                    "lof_min_inliers": ("lof", "min_inliers"), "robust": ("fit", "robust"), "robust_scale": ("fit", "robust_scale"),
                    "robust_iterations": ("fit", "robust_iterations"), "max_steps": ("fit", "max_steps"),
                    "fit_init": ("fit", "init")}}


def _is_table(value) -> bool:
    """Whether a setting's value is a table of settings of its own (`FusionConfig.fit` and ``lof``)."""
    return dataclasses.is_dataclass(value) and not isinstance(value, (PerClass, type))


def _toml_value(value, name: str | None = None) -> str:
    if isinstance(value, PerClass):
        return "{" + ", ".join(f"{cls} = {_toml_value(getattr(value, cls), name)}" for cls in CLASS_NAMES) + "}"
    if value is None:
        return f'"{NONE_SPELLING.get(name, OFFLINE)}"'
    if _is_table(value):  # a table of its own (fusion's fit and lof), written inline
        return "{" + ", ".join(f"{f.name} = {_toml_value(getattr(value, f.name), f.name)}" for f in dataclasses.fields(value)) + "}"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return "[" + ", ".join(repr(v) for v in value) + "]"
    if isinstance(value, (int, float, str)):
        return repr(value)
    return repr(f"<{type(value).__name__} object>")  # a motion model given as an object: named, not written out


def defaults_toml() -> str:
    """Every setting with its default, as a TOML file `load_config` reads back; then the settings box
    evidence uses instead (``[boxes.SECTION]``)."""
    lines = []
    defaults = TrackerConfig()
    for name, cls in SECTIONS.items():
        lines.append(f"[{name}]")
        doc = (cls.__doc__ or "").strip().splitlines()[0]
        lines.append(f"# {doc}")
        for f in dataclasses.fields(cls):
            lines.append(f"{f.name} = {_toml_value(getattr(getattr(defaults, name), f.name), f.name)}")
        lines.append("")
    for name, values in BOX_DEFAULTS.items():
        if values:
            lines.append(f"[boxes.{name}]")
            lines.append(f"# what box evidence (3D detections) uses instead of [{name}]'s value")
            lines += [f"{key} = {_toml_value(value, key)}" for key, value in values.items()]
            lines.append("")
    return "\n".join(lines)


def _checked_value(path, where: str, default, value, name: str):
    """One TOML value against its default's type (FormatError naming ``where``, the table and the key); a
    setting that may be None takes its `NONE_SPELLING` for None."""
    if name in NONE_SPELLING:  # the online thresholds, a tolerance, the robust loss (their sections check the rest)
        if value == NONE_SPELLING[name]:
            return None
        if NONE_OR[name] == "string" and not isinstance(value, str):
            raise FormatError(path, f'{where} must be a string ("{NONE_SPELLING[name]}" for none), got {value!r}')
        if NONE_OR[name] == "number" and (isinstance(value, bool) or not isinstance(value, (int, float))):
            raise FormatError(path, f'{where} must be a number or "{NONE_SPELLING[name]}", got {value!r}')
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list) or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
            raise FormatError(path, f"{where} must be a list of numbers, got {value!r}")
        return tuple(float(v) for v in value)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise FormatError(path, f"{where} must be true or false, got {value!r}")
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise FormatError(path, f"{where} must be a string, got {value!r}")
    elif isinstance(value, bool) or not isinstance(value, (int, float)) or (isinstance(default, int) and not isinstance(value, int)):
        raise FormatError(path, f"{where} must be a {type(default).__name__}, got {value!r}")
    return value


def _checked(path, section: str, cls, values: dict, base) -> dict:
    """A TOML table's values for ``cls``'s fields, type-checked (FormatError naming the table and the key).

    A per-class setting is a table of ``car`` and ``pedestrian`` (a class left out keeps ``base``'s value)
    or one value for both; a setting that is a table of its own (``[fusion.fit]``) is a table of its fields."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    defaults = cls()
    out = {}
    for key, value in values.items():
        if key not in fields:
            prefix, _, rest = key.partition("_")
            moved = MOVED.get(section.removeprefix("boxes."), {}).get(key)
            if moved is not None:
                raise FormatError(path, f"[{section}] has no setting {key!r}: it is {moved[1]!r} of the table [{section}.{moved[0]}] "
                                        f"(or {moved[0]} = {{{moved[1]} = ...}} in [{section}])")
            if prefix in CLASS_NAMES and isinstance(getattr(defaults, rest, None), PerClass):
                raise FormatError(path, f"[{section}] has no setting {key!r}: per-class settings are tables, "
                                        f"{rest} = {{{prefix} = ...}} (or {rest} = {{car = ..., pedestrian = ...}})")
            raise FormatError(path, f"[{section}] has no setting {key!r} (known: {', '.join(fields)})")
        default = getattr(defaults, key)
        if _is_table(default):
            if not isinstance(value, dict):
                raise FormatError(path, f"[{section}] {key} must be a table of {', '.join(f.name for f in dataclasses.fields(default))}, "
                                        f"got {value!r}")
            inner = getattr(base, key)
            out[key] = dataclasses.replace(inner, **_checked(path, f"{section}.{key}", type(default), value, inner))
            continue
        if not isinstance(default, PerClass):
            out[key] = _checked_value(path, f"[{section}] {key}", default, value, key)
            continue
        if isinstance(value, dict):
            try:
                _check_classes(key, value)
            except ValueError as err:
                raise FormatError(path, f"[{section}] {err}") from None
            out[key] = dataclasses.replace(getattr(base, key), **{c: _checked_value(path, f"[{section}] {key}.{c}", getattr(default, c), v, key)
                                                                  for c, v in value.items()})
        else:
            out[key] = PerClass(*(_checked_value(path, f"[{section}] {key}", getattr(default, c), value, key) for c in CLASS_NAMES))
    try:
        dataclasses.replace(base, **out)
    except ValueError as err:
        raise FormatError(path, f"[{section}] {err}") from None
    return out


def load_config(path: str | Path | None) -> TrackerConfig:
    """The tracker's settings: defaults, overridden by the tables of a TOML file (`TrackerConfig`).

    Unknown tables or keys and values of the wrong type are FormatErrors naming the file and the key.
    """
    config = TrackerConfig()
    if path is None:
        return config
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as err:
        raise FormatError(path, f"cannot read the file: {err.strerror or err}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise FormatError(path, f"not valid TOML: {err}") from None
    known = ", ".join([f"[{s}]" for s in SECTIONS] + ["[boxes.SECTION]"])
    overlay = config.boxes
    sections = {}
    for section, values in data.items():
        if section == "boxes" and isinstance(values, dict):
            for inner, table in values.items():
                if inner not in SECTIONS or not isinstance(table, dict):
                    raise FormatError(path, f"unknown section [boxes.{inner}] (known: {', '.join(f'[boxes.{s}]' for s in SECTIONS)})")
                base = dataclasses.replace(SECTIONS[inner](), **dict(getattr(overlay, inner)))
                overlay = overlay.updated(inner, _checked(path, f"boxes.{inner}", SECTIONS[inner], table, base))
            continue
        if section not in SECTIONS or not isinstance(values, dict):
            raise FormatError(path, f"unknown section [{section}] (known: {known})")
        base = getattr(config, section)
        sections[section] = dataclasses.replace(base, **_checked(path, section, SECTIONS[section], values, base))
    config = dataclasses.replace(config, boxes=overlay, **sections)
    for name in SECTIONS:  # the overlay on this file's sections must make valid settings too
        try:
            dataclasses.replace(getattr(config, name), **dict(getattr(overlay, name)))
        except ValueError as err:
            raise FormatError(path, f"[boxes.{name}] {err}") from None
    return config
