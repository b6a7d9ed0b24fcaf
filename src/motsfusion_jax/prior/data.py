"""Training data for motion priors: the tracker's own tracklet ends, with the ground-truth futures.

For one replayed sequence, stages 1 and 3 run exactly as ``track`` runs them
(the default settings, the rendered detections, flow and depth); every
tracklet end with a trusted motion region (TMR) becomes a sample: its
object-centric TMR steps, its measured bird's-eye centre and covariance and
its class, as `merging.end_geometry` gives them to the motion model.  The
tracklet is matched to the ground-truth object most of its detections near
that end show; the targets are where that object really is 1 .. ``horizon``
frames ahead (after an end) or back (before a start): the measured centre
plus the ground-truth displacement of the object's box centre from the end's
frame (`docs/motion_prior.md` says why displacements and not positions).
The frames need not be visible: KITTI labels objects under occlusion, which
is exactly where merging has to predict.

Each sample also keeps the per-frame measured centres nearest the end (for
the constant-velocity Kalman baseline of ``experiments/motion_prior.py``),
and every candidate pair merging would score (an end, a later start of the
same class within the gap) is kept with whether both belong to the same
object: the data of a loss on the merge decision.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from ..host.formats.mots import CAR, PEDESTRIAN
from ..tracking.config import MergeConfig, TrackerConfig

HORIZON = 20  # frames predicted: merging's largest gap
HISTORY = 10  # measured centres kept per end for the Kalman baseline


@dataclass
class PriorSamples:
    """One row per tracklet end with a TMR; ``pairs`` index rows."""

    steps: np.ndarray  # (n, length, 3) float32 object-centric TMR steps, time order, padded
    valid: np.ndarray  # (n, length) bool
    centre: np.ndarray  # (n, 2) measured bird's-eye centre at the end's frame (world x, z)
    covariance: np.ndarray  # (n, 2, 2) its covariance (`merging.end_covariance`)
    class_id: np.ndarray  # (n,) 1 car, 2 pedestrian
    backward: np.ndarray  # (n,) bool: a tracklet's start, predicted back in time
    targets: np.ndarray  # (n, horizon, 2) true centre 1 .. horizon frames away (see the module text)
    target_valid: np.ndarray  # (n, horizon) bool: the object is labelled in that frame
    history: np.ndarray  # (n, HISTORY, 2) measured centres nearest the end, oldest first in prediction order (NaN: none)
    sequence: np.ndarray  # (n,) sequence name
    tracklet: np.ndarray  # (n,) tracklet id
    truth: np.ndarray  # (n,) ground-truth track id (-1: none)
    frame: np.ndarray  # (n,) the end's reference frame
    pairs: np.ndarray  # (p, 2) rows (earlier end, later start) of every merge candidate between moving ends
    gap: np.ndarray  # (p,) frames between them
    same: np.ndarray  # (p,) bool: both ends show the same ground-truth object

    def __len__(self) -> int:
        return len(self.centre)

    def save(self, path: str | Path) -> None:
        import io

        from ..host.textfile import write_bytes_atomic

        buf = io.BytesIO()
        np.savez_compressed(buf, **{f.name: getattr(self, f.name) for f in fields(self)})
        write_bytes_atomic(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | Path) -> PriorSamples:
        with np.load(path, allow_pickle=False) as data:
            return cls(**{f.name: data[f.name] for f in fields(cls)})

    def select(self, rows: np.ndarray) -> PriorSamples:
        """The samples of some rows (a boolean mask or indices), with the pairs among them."""
        rows = np.flatnonzero(rows) if rows.dtype == bool else np.asarray(rows)
        new = -np.ones(len(self), int)
        new[rows] = np.arange(len(rows))
        keep = (new[self.pairs[:, 0]] >= 0) & (new[self.pairs[:, 1]] >= 0) if len(self.pairs) else np.zeros(0, bool)
        per_row = {f.name: getattr(self, f.name)[rows] for f in fields(self) if f.name not in ("pairs", "gap", "same")}
        return PriorSamples(**per_row, pairs=new[self.pairs[keep]].reshape(-1, 2), gap=self.gap[keep], same=self.same[keep])

    @classmethod
    def concatenate(cls, parts: list[PriorSamples]) -> PriorSamples:
        parts = [p for p in parts if len(p)]
        if not parts:
            raise ValueError("no samples to concatenate")
        length = max(p.steps.shape[1] for p in parts)
        out = {}
        for f in fields(cls):
            arrays = [getattr(p, f.name) for p in parts]
            if f.name in ("steps", "valid"):
                arrays = [np.pad(a, [(0, 0), (0, length - a.shape[1])] + [(0, 0)] * (a.ndim - 2)) for a in arrays]
            if f.name == "pairs":
                offsets = np.cumsum([0] + [len(p) for p in parts[:-1]])
                arrays = [a + o for a, o in zip(arrays, offsets)]
            out[f.name] = np.concatenate(arrays)
        return cls(**out)


def ground_truth_centres(scene) -> dict[int, dict[int, np.ndarray]]:
    """Track id -> frame -> world bird's-eye (x, z) of the box centre, for every labelled car and pedestrian."""
    from ..scenes.scene import class_of

    out: dict[int, dict[int, np.ndarray]] = {}
    for t, boxes in enumerate(scene.boxes):
        pose = scene.poses[t]
        for box in boxes:
            if box.is_background or class_of(box.kind) not in (CAR, PEDESTRIAN):
                continue
            centre = np.asarray(box.location, float) - np.array([0.0, box.dimensions[0] / 2, 0.0])
            world = pose[:3, :3] @ centre + pose[:3, 3]
            out.setdefault(box.track_id, {})[t] = world[[0, 2]]
    return out


def _truth_of(tracklet, source, scene, near: slice) -> int:
    """The ground-truth track most of a tracklet's detections (those in ``near``) show, or -1."""
    ids = []
    for t, d in list(zip(tracklet.frames, tracklet.detections))[near]:
        truth = source.detection_truth.get(t)
        k = truth[d] if truth is not None and d < len(truth) else -1
        ids.append(scene.boxes[t][k].track_id if k >= 0 else -1)
    if not ids:
        return -1
    best, count = Counter(ids).most_common(1)[0]
    return best if best >= 0 and count > len(ids) / 2 else -1


def sequence_samples(scene, source, seq, tracklets, motions, config: MergeConfig | None = None,
                     horizon: int = HORIZON) -> PriorSamples:
    """The samples of one tracked sequence (`module text`); ``source`` is the `scenes.generate` source
    the sequence was rendered from (its ``detection_truth`` matches detections to objects)."""
    from ..tracking.merging import candidate_pairs, end_geometry

    config = config or MergeConfig()
    ends, trusted = end_geometry(tracklets, motions, config)
    truth_centres = ground_truth_centres(scene)
    by_id = {tr.id: tr for tr in tracklets}
    rows: list[dict] = []
    index: dict[tuple[int, str], int] = {}
    keys = trusted.keys if trusted is not None else []
    for r, (tid, name) in enumerate(keys):
        tr, side, mo = by_id[tid], getattr(ends[tid], name), motions[tid]
        backward = name == "start"
        truth = _truth_of(tr, source, scene, slice(0, 10) if backward else slice(-10, None))
        sign = -1 if backward else 1
        targets = np.zeros((horizon, 2), np.float32)
        ok = np.zeros(horizon, bool)
        path = truth_centres.get(truth, {})
        if side.frame in path:
            for k in range(1, horizon + 1):
                at = path.get(side.frame + sign * k)
                if at is not None:
                    targets[k - 1], ok[k - 1] = side.centre + (at - path[side.frame]), True
        j = mo.frames.index(side.frame)
        order = range(j + HISTORY - 1, j - 1, -1) if backward else range(j - HISTORY + 1, j + 1)
        history = np.array([mo.centres[i][[0, 2]] if 0 <= i < len(mo.frames) else [np.nan, np.nan] for i in order], np.float32)
        index[(tid, name)] = len(rows)
        rows.append(dict(steps=trusted.steps[r], valid=trusted.valid[r], centre=side.centre, covariance=side.covariance,
                         class_id=tr.class_id, backward=backward, targets=targets, target_valid=ok, history=history,
                         sequence=seq.name, tracklet=tid, truth=truth, frame=side.frame))
    pairs, gaps, same = [], [], []
    for a, b in candidate_pairs(ends, by_id, config):
        ra, rb = index.get((a.tracklet_id, "end")), index.get((b.tracklet_id, "start"))
        if ra is None or rb is None:  # only pairs of moving ends depend on the motion model's prediction of both
            continue
        pairs.append((ra, rb))
        gaps.append(b.start.frame - a.end.frame)
        same.append(rows[ra]["truth"] >= 0 and rows[ra]["truth"] == rows[rb]["truth"])
    length = trusted.steps.shape[1] if trusted is not None else 8
    stacked = {}
    for f in fields(PriorSamples):
        if f.name in ("pairs", "gap", "same"):
            continue
        values = [row[f.name] for row in rows]
        if values:
            stacked[f.name] = np.stack(values) if isinstance(values[0], np.ndarray) else np.array(values)
        else:
            shape = {"steps": (0, length, 3), "valid": (0, length), "centre": (0, 2), "covariance": (0, 2, 2),
                     "targets": (0, horizon, 2), "target_valid": (0, horizon), "history": (0, HISTORY, 2)}.get(f.name, (0,))
            stacked[f.name] = np.zeros(shape)
    return PriorSamples(**stacked, pairs=np.array(pairs, int).reshape(-1, 2), gap=np.array(gaps, int), same=np.array(same, bool))


def replay_samples(kitti_root: str | Path, seq_name: str, config: TrackerConfig | None = None, frames=None,
                   progress: bool = False) -> PriorSamples:
    """Replay one KITTI sequence in memory (simulated detections, stereo depth: what ``replay``
    writes), run stages 1 and 3 on it and return its samples."""
    from ..core.compilation import enable_compilation_cache

    enable_compilation_cache()
    from ..scenes import replay_kitti
    from ..scenes.generate import generate
    from ..tracking.pipeline import fuse_with_tracklets

    config = config or TrackerConfig()
    scene = replay_kitti(kitti_root, seq_name, frames=frames)
    seq, source = generate(scene, kitti_root=Path(kitti_root))
    # stages 1 and 3 together: each frame's inputs rendered and read once for both
    tracklets, motions, _, _ = fuse_with_tracklets(seq, config.tracklets, config.fusion, progress=progress)
    return sequence_samples(scene, source, seq, tracklets, motions, config.merging)


def samples_folder(root: str | Path | None = None) -> Path:
    """Where `collect_samples` keeps each sequence's samples: ``root``, else the user's cache
    (``$XDG_CACHE_HOME/motsfusion-jax/prior-samples``), one subfolder per tracker version and settings (and
    in it one file per sequence and input data, `samples_file`)."""
    import hashlib
    import os

    from ..version import __version__

    if root is None:
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        root = base / "motsfusion-jax" / "prior-samples"
    settings = TrackerConfig().toml() + __version__ + str(HORIZON)
    return Path(root) / hashlib.sha1(settings.encode()).hexdigest()[:12]


def _samples_job(kitti_root: str, name: str, path: str) -> tuple[str, int]:
    samples = replay_samples(kitti_root, name)
    samples.save(path)
    return name, len(samples)


#: What a sequence's samples are made from (`replay_samples` reads these files and nothing else)
SAMPLE_INPUTS = ("calib", "poses", "label_02")


def samples_file(folder: Path, kitti_root: str | Path, name: str) -> Path:
    """The file of one sequence's samples in ``folder``: named by the sequence and a hash of the input files it is
    made from (`SAMPLE_INPUTS`), so that changed labels, poses or calibration are replayed again, never reused."""
    import hashlib

    digest = hashlib.sha256()
    for part in SAMPLE_INPUTS:
        path = Path(kitti_root) / part / f"{name}.txt"
        digest.update(part.encode() + b"\0" + (path.read_bytes() if path.is_file() else b"") + b"\0")
    return folder / f"{name}-{digest.hexdigest()[:16]}.npz"


def export_samples(samples: dict[str, PriorSamples], names: list[str], path: str | Path) -> int:
    """``names``' samples as one ``.npz`` for other frameworks: every `PriorSamples` array (one row per tracklet
    end; ``pairs``, ``gap``, ``same`` per merge candidate), ``features`` (the built-in prior's inputs,
    `core.learned_prior.end_features`) and ``feature_names``; written atomically. Returns the number of ends."""
    import io

    import jax.numpy as jnp

    from ..core.learned_prior import FEATURES, end_features
    from ..host.textfile import write_bytes_atomic

    rows = PriorSamples.concatenate([samples[n] for n in names])
    features = np.asarray(end_features(jnp.asarray(rows.steps, jnp.float32), jnp.asarray(rows.valid),
                                       jnp.asarray(rows.covariance, jnp.float32), jnp.asarray(rows.class_id, jnp.int32)))
    arrays = {f.name: getattr(rows, f.name) for f in fields(rows)}
    arrays["sequence"] = arrays["sequence"].astype(str)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays, features=features, feature_names=np.array(FEATURES))
    write_bytes_atomic(path, buf.getvalue())
    return len(rows)


def collect_samples(kitti_root: str | Path, names: list[str], folder: Path, workers: int = 1,
                    progress: bool = True, fresh: bool = False) -> dict[str, PriorSamples]:
    """Every sequence's samples, computed in ``workers`` processes (a fresh interpreter each) for the
    sequences not yet in ``folder`` (all with ``fresh``); each written atomically as it finishes."""
    from concurrent.futures import as_completed

    from tqdm import tqdm

    from ..host.workers import worker_pool

    folder.mkdir(parents=True, exist_ok=True)
    files = {n: samples_file(folder, kitti_root, n) for n in names}
    todo = [n for n in names if fresh or not files[n].is_file()]
    if todo:
        bar = tqdm(total=len(todo), desc="replaying and tracking (stages 1-3)", unit="seq", disable=not progress)
        if workers <= 1:
            for n in todo:
                _samples_job(str(kitti_root), n, str(files[n]))
                bar.update()
        else:
            with worker_pool(min(workers, len(todo))) as pool:
                jobs = [pool.submit(_samples_job, str(kitti_root), n, str(files[n])) for n in todo]
                for job in as_completed(jobs):
                    name, _ = job.result()
                    bar.set_postfix_str(name)
                    bar.update()
        bar.close()
    return {n: PriorSamples.load(files[n]) for n in names}
