"""Pictures of a tracking run: MOTS overlays, bird's-eye tracks, an object's dynamic reconstruction.

There are no camera images, so overlays draw the masks over a rendering of the
depth map (near is bright).  Recovered (filled-in) masks are drawn hatched with
a dashed outline and an ``F`` beside the id.  Everything reads a sequence
folder, a KITTI MOTS result file and its ``details/SEQ.json`` (written by
``motsfusion-jax track`` and ``demo``).
"""

from __future__ import annotations

import json
import os
import sys
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np

from ..host.formats.mots import read_mots_txt
from ..host.rle import decode_rle
from ..host.sequence import Sequence


def track_colour(track_id: int) -> tuple[int, int, int]:
    """A stable, well-separated BGR colour per track id (golden-ratio hues)."""
    hue = int((track_id * 0.618033988749895 % 1.0) * 180)
    hsv = np.uint8([[[hue, 200, 255]]])
    return tuple(int(v) for v in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])


def depth_image(seq: Sequence, frame: int) -> np.ndarray:
    """The depth map as a grey BGR picture: near bright, far dark; `NO_DEPTH` (a colour, which no depth takes)
    where there is none."""
    h, w = seq.image_size
    depth = seq.depth(frame)
    if depth is None:
        return np.full((h, w, 3), NO_DEPTH, np.uint8)
    known = depth.valid & (depth.depth > 0)
    inv = np.where(known, 1.0 / np.maximum(depth.depth, 1e-3), 0.0)
    grey = np.clip(inv / NEAR_INVERSE * 255, 0, 255).astype(np.uint8)  # 4 m and nearer is white, linear in 1 / depth
    if depth.valid.mean() < 0.5:  # sparse LiDAR: visible dots
        grey = cv2.dilate(grey, np.ones((3, 3), np.uint8))
        known = cv2.dilate(known.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    else:  # dense stereo or mono: its per-pixel noise and holes smoothed away, edges kept
        grey = cv2.medianBlur(grey, 5)
        known = cv2.medianBlur(known.astype(np.uint8) * 255, 5) > 127
    image = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    image[~known] = NO_DEPTH
    return image


#: the depth rendering's white point: 1 / 4 m
NEAR_INVERSE = 0.25
#: where a frame has no depth (BGR): a dark blue, which the grey depth rendering never takes and no track's
#: colour (full brightness) comes near
NO_DEPTH = (110, 40, 0)
#: height of the band under each overlay: the depth scale and what the outlines mean
LEGEND_HEIGHT = 34


def legend_band(width: int) -> np.ndarray:
    """The strip under an overlay: a depth colour bar with its metres, and the key to outlines, hatching and ``F``."""
    band = np.full((LEGEND_HEIGHT, width, 3), 255, np.uint8)
    x0, bar = 16, min(260, width // 3)
    ramp = np.linspace(255, 0, bar).astype(np.uint8)  # grey falls linearly with 1 / depth
    band[4:16, x0:x0 + bar] = ramp[None, :, None]
    cv2.rectangle(band, (x0, 4), (x0 + bar - 1, 15), (0, 0, 0), 1)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for metres in (4, 8, 16, 40):
        x = x0 + int(round((1 - 4.0 / metres) * (bar - 1)))
        cv2.line(band, (x, 15), (x, 19), (0, 0, 0), 1)
        cv2.putText(band, f"{metres} m", (max(x - 10, 0), 30), font, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(band, "depth", (x0 + bar + 8, 14), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    swatch = x0 + bar + 56
    band[4:16, swatch:swatch + 16] = NO_DEPTH
    cv2.putText(band, "none", (swatch + 20, 14), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    x = x0 + bar + 170
    cv2.rectangle(band, (x, 5), (x + 22, 25), (200, 120, 40), 2)
    cv2.putText(band, "7  detected mask (id)", (x + 28, 21), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    x += 210
    hatch = ((np.add.outer(np.arange(20), np.arange(22)) // 4) % 2).astype(bool)
    band[5:25, x:x + 22][hatch] = (200, 120, 40)
    for k in range(0, 22, 6):
        cv2.line(band, (x + k, 5), (x + min(k + 3, 21), 5), (200, 120, 40), 2)
        cv2.line(band, (x + k, 25), (x + min(k + 3, 21), 25), (200, 120, 40), 2)
    cv2.putText(band, "7 F  recovered (filled in), hatched, dashed", (x + 28, 21), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return band


def _free_spot(size: tuple[int, int], box: tuple[int, int, int, int], taken: list, shape: tuple[int, int]) -> tuple[int, int]:
    """Where a label of ``size`` (w, h) goes for a mask with bounding box ``box`` (x0, y0, x1, y1): above it, below
    it, inside its top, or further up, the first spot inside the image that overlaps no label in ``taken``."""
    tw, th = size
    x0, y0, x1, y1 = box
    h, w = shape
    candidates = [(x0, y0 - 4), (x0, y1 + th + 4), (x0 + 2, y0 + th + 2), (x1 - tw, y0 - 4)]
    candidates += [(x0, y0 - 4 - k * (th + 3)) for k in range(1, 6)]
    best = None
    for cx, cy in candidates:
        cx, cy = int(min(max(cx, 0), w - tw)), int(min(max(cy, th + 1), h - 2))
        rect = (cx, cy - th, cx + tw, cy + 2)
        overlap = sum(max(0, min(rect[2], r[2]) - max(rect[0], r[0])) * max(0, min(rect[3], r[3]) - max(rect[1], r[1])) for r in taken)
        if best is None or overlap < best[0]:
            best = (overlap, (cx, cy), rect)
        if overlap == 0:
            break
    taken.append(best[2])
    return best[1]


def overlay(seq: Sequence, frame: int, records, recovered: set[tuple[int, int]]) -> np.ndarray:
    """One frame: masks coloured by track id over the depth rendering, filled-in masks hatched, labels placed
    where they overlap no other; the legend band (`legend_band`) under it."""
    h, w = seq.image_size
    image = depth_image(seq, frame)
    tint = image.copy()
    hatch = ((np.add.outer(np.arange(h), np.arange(w)) // 4) % 2).astype(bool)
    labels = []
    for r in records:  # KITTI MOTS records (frame, obj_id, class_id, ..., rle)
        mask = decode_rle(r.rle, h, w).astype(bool)
        if not mask.any():
            continue
        colour = track_colour(r.obj_id)
        filled = (r.frame, r.obj_id) in recovered
        tint[mask & (hatch if filled else mask)] = colour
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        labels.append((r.obj_id, colour, filled, contours, mask))
    image = cv2.addWeighted(tint, 0.55, image, 0.45, 0)
    taken = [(0, 0, 110, 26)]  # the frame number's corner
    for track_id, colour, filled, contours, mask in labels:
        for c in contours:
            if filled:
                for k in range(0, len(c), 6):  # dashed outline
                    cv2.polylines(image, [c[k:k + 3]], False, colour, 2)
            else:
                cv2.drawContours(image, [c], -1, colour, 2)
        ys, xs = np.nonzero(mask)
        text = f"{track_id}{' F' if filled else ''}"
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 3)
        org = _free_spot((tw, th), (int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())), taken, (h, w))
        cv2.putText(image, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(image, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    cv2.putText(image, f"frame {frame}", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
    return np.vstack([image, legend_band(w)])


def _load(results: Path, seq_name: str):
    tracks = read_mots_txt(results / f"{seq_name}.txt")
    details_path = results / "details" / f"{seq_name}.json"
    details = json.loads(details_path.read_text()) if details_path.is_file() else None
    recovered = set()
    if details:
        for tid, t in details["tracks"].items():
            recovered.update((f, int(tid)) for f in t["recovered_frames"])
    return tracks, details, recovered


def overlays(seq: Sequence, results: Path, out: Path, frames: list[int] | None = None, video: bool = True) -> list[Path]:
    """PNG overlays of chosen frames (default: six spread over the sequence), a contact sheet, and a video of all frames (`write_video`)."""
    records, details, recovered = _load(results, seq.name)
    by_frame: dict[int, list] = {}
    for r in records:
        by_frame.setdefault(r.frame, []).append(r)
    out.mkdir(parents=True, exist_ok=True)
    if frames is None:
        # prefer frames with filled-in masks, spread over the sequence
        filled = sorted({f for f, _ in recovered})
        spread = list(np.linspace(0, seq.num_frames - 1, 6).astype(int))
        frames = sorted(set(filled[:: max(1, len(filled) // 3)][:3] + spread))[:6]
    written = []
    tiles = []
    for f in frames:
        image = overlay(seq, f, by_frame.get(f, []), recovered)
        path = out / f"overlay_{seq.name}_{f:06d}.png"
        cv2.imwrite(str(path), image)
        written.append(path)
        frame_only = image[: seq.image_size[0]]  # the sheet's one legend is drawn at full size under it
        tiles.append(cv2.resize(frame_only, (frame_only.shape[1] // 2, frame_only.shape[0] // 2), interpolation=cv2.INTER_AREA))
    if tiles:
        while len(tiles) % 2:
            tiles.append(np.zeros_like(tiles[0]))
        sheet = np.vstack([np.hstack(tiles[i:i + 2]) for i in range(0, len(tiles), 2)])
        sheet = np.vstack([sheet, legend_band(sheet.shape[1])])
        path = out / f"overlays_{seq.name}.png"
        cv2.imwrite(str(path), sheet)
        written.append(path)
    if video:
        from tqdm import tqdm

        frames_iter = (overlay(seq, f, by_frame.get(f, []), recovered)
                       for f in tqdm(range(seq.num_frames), desc=f"video of {seq.name}", unit="frame", leave=False))
        path = write_video(out / f"overlay_{seq.name}", frames_iter, (seq.image_size[0] + LEGEND_HEIGHT, seq.image_size[1]))
        if path is not None:
            written.append(path)
    return written


#: Video codecs in order of preference: H.264 in MP4 where the platform's OpenCV has an encoder for it (pip's
#: wheels do not), else VP8 in WebM (both play in browsers; MPEG-4 part 2, OpenCV's usual ``mp4v``, does not).
VIDEO_CODECS = (("avc1", ".mp4"), ("VP80", ".webm"))


@contextmanager
def _quiet_stderr():
    """The process's standard error (file descriptor 2, where C libraries write) sent to the null device."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def write_video(stem: Path, frames, size: tuple[int, int], fps: int = 10) -> Path | None:
    """Write BGR ``frames`` (an iterable) to ``stem`` + the extension of the first codec OpenCV can encode;
    the path, or None when none can.  Written under a temporary name and renamed when complete."""
    h, w = size
    for fourcc, ext in VIDEO_CODECS:
        path = stem.with_name(stem.name + ext)
        tmp = path.with_name(f".{path.stem}.part{ext}")
        with _quiet_stderr():  # FFmpeg and OpenCV print their probing of encoders that are absent
            writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
            opened = writer.isOpened()
        if opened:
            try:
                for image in frames:
                    writer.write(image)
            finally:
                writer.release()
            tmp.replace(path)
            return path
        writer.release()
        tmp.unlink(missing_ok=True)
    return None


def birds_eye(details: dict, out: Path, title: str | None = None) -> Path:
    """All 3D tracks of a sequence from above: trajectories, camera path, merges and recovered detections."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 8))
    cam = np.array(details["camera"])
    ax.plot(cam[:, 0], cam[:, 2], "k-", lw=2, label="camera")
    ax.plot(cam[:1, 0], cam[:1, 2], "k^", ms=8)
    recovered_label = merge_label = unreported_label = False
    centre_at, labels = {}, []
    for tid, t in details["tracks"].items():
        c = np.array(t["centres"]).reshape(-1, 4)
        if len(c) == 0:
            continue
        c = c[np.argsort(c[:, 0])]
        if not t.get("reported", True):  # dropped by the output policy: faint, so a person sees what was left out
            ax.plot(c[:, 1], c[:, 3], ".", color="0.6", ms=2, label=None if unreported_label else "not reported (unconfirmed)")
            unreported_label = True
            continue
        colour = np.array(track_colour(int(tid))[::-1]) / 255
        real = ~np.isin(c[:, 0], t["recovered_frames"])
        ax.plot(c[real, 1], c[real, 3], ".-", color=colour, ms=3, lw=1)
        if (~real).any():  # each track's crosses in its colour; the legend's in grey (`recovered_label`)
            ax.plot(c[~real, 1], c[~real, 3], "x", color=colour, ms=6)
            recovered_label = True
        labels.append((tid, (c[0, 1], c[0, 3]), colour))
        centre_at.update({(int(tid), int(f)): (x, z) for f, x, _, z in c})
    for link in details["links"]:
        a, b = centre_at.get((link["track"], link["end"])), centre_at.get((link["track"], link["start"]))
        if a and b:
            ax.plot([a[0], b[0]], [a[1], b[1]], "--", color="red", lw=1.5, label=None if merge_label else "3D merge")
            merge_label = True
    # clip to where the camera and the reported tracks are (a stray centre must not shrink everything else)
    shown = [np.array(t["centres"]).reshape(-1, 4) for t in details["tracks"].values() if t.get("reported", True)]
    xs = np.concatenate([cam[:, 0]] + [c[:, 1] for c in shown])
    zs = np.concatenate([cam[:, 2]] + [c[:, 3] for c in shown])
    (x0, x1), (z0, z1) = np.percentile(xs, [1, 99]), np.percentile(zs, [1, 99])
    pad = 0.05 * max(x1 - x0, z1 - z0, 10.0)
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(z0 - pad, z1 + pad)
    ax.set_xlabel("x (m, world = first camera)")
    ax.set_ylabel("z (m, forward)")
    ax.set_aspect("equal", adjustable="box")
    ax.grid(alpha=0.3)
    if recovered_label:
        ax.plot([], [], "x", color="0.35", ms=6, label="recovered detection\n(in its track's colour)")
    ax.plot([], [], ".-", color="0.35", ms=3, lw=1, label="a reported track's centres\n(one colour per track, id at its start)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)  # beside the tracks, never over them
    place_labels(ax, labels)
    reported = sum(t.get("reported", True) for t in details["tracks"].values())
    ax.set_title(title or f"{details['sequence']}, {details['mode']} mode: {reported} reported tracks; {len(details['links'])} 3D merges "
                 f"(tracklets joined across a gap, red dashes)", fontsize=10)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out


#: where a label may sit around its point (points of offset), nearest first; then further rings
_LABEL_OFFSETS = [(dx * r, dy * r) for r in (1, 2, 3, 4) for dx, dy in
                  ((3, 3), (3, -9), (-9, 3), (-9, -9), (6, -3), (-12, -3), (-3, 6), (-3, -12))]


def _text_extent(annotation, renderer):
    """An annotation's text in display pixels, a little enlarged, without its leader line."""
    from matplotlib.text import Text

    annotation.update_positions(renderer)
    return Text.get_window_extent(annotation, renderer).expanded(1.1, 1.2)


def place_labels(ax, labels: list[tuple[str, tuple[float, float], object]], fontsize: float = 7) -> list:
    """Annotate each ``(text, (x, y), colour)`` at the first offset around its point where it overlaps no
    label placed before it (nearest points first; a thin leader line when it had to move away).

    With every offset taken the label goes where it overlaps least.  Returns the labels' window
    extents (display pixels), in the order given.
    """
    fig = ax.figure
    fig.canvas.draw()  # the aspect and limits are applied: positions in pixels are final
    renderer = fig.canvas.get_renderer()
    placed, extents = [], [None] * len(labels)
    order = sorted(range(len(labels)), key=lambda k: tuple(ax.transData.transform(labels[k][1])))
    for k in order:
        text, xy, colour = labels[k]
        best = None  # (overlap, annotation, extent, offset index)
        for index, offset in enumerate(_LABEL_OFFSETS):
            ann = ax.annotate(text, xy, xytext=offset, textcoords="offset points", fontsize=fontsize, color=colour)
            box = _text_extent(ann, renderer)
            overlap = sum(max(0.0, min(box.x1, b.x1) - max(box.x0, b.x0)) * max(0.0, min(box.y1, b.y1) - max(box.y0, b.y0))
                          for b in placed)
            if best is None or overlap < best[0]:
                if best is not None:
                    best[1].remove()
                best = (overlap, ann, box, index)
            else:
                ann.remove()
            if overlap == 0:
                break
        _, ann, box, index = best
        if index >= 8:  # beyond the first ring: a leader line shows whose label it is
            ann.remove()
            ann = ax.annotate(text, xy, xytext=_LABEL_OFFSETS[index], textcoords="offset points", fontsize=fontsize,
                              color=colour, arrowprops=dict(arrowstyle="-", color=colour, lw=0.5, alpha=0.7))
            box = _text_extent(ann, renderer)
        placed.append(box)
        extents[k] = box
    return extents


#: metres from a fused object's middle beyond which a point is not the object's (a car is under 5 m long)
STRAY_DISTANCE = 6.0


def stray_points(fused: list[np.ndarray]) -> tuple[float, list[int]]:
    """Of an object-centric cloud (one array per frame): the share of points over `STRAY_DISTANCE` from the
    median of all, in the bird's-eye view, and the frames (indices into ``fused``) that hold most of them."""
    sizes = [len(p) for p in fused]
    if not any(sizes):
        return 0.0, []
    points = np.concatenate([p[:, [0, 2]] for p in fused if len(p)])
    far = np.hypot(*(points - np.median(points, axis=0)).T) > STRAY_DISTANCE
    owner = np.repeat(np.arange(len(fused)), sizes)
    counts = np.bincount(owner[far], minlength=len(fused))
    worst = [int(j) for j in np.argsort(-counts)[:3] if counts[j] > 0]
    return float(far.mean()), sorted(worst)


def reconstruction(motion, out: Path, title: str = "") -> Path:
    """One object's points of every frame in world space beside the object-centric fusion (the paper's Fig. 2)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..tracking.geometry import object_centric_points

    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    cmap = plt.get_cmap("viridis")
    n = len(motion.frames)
    fused = object_centric_points(motion, reference=n - 1)
    for j, (world, centric) in enumerate(zip(motion.points, fused)):
        if len(world) == 0:
            continue
        colour = cmap(j / max(n - 1, 1))
        axes[0].scatter(world[:, 0], world[:, 2], s=2, color=colour)
        axes[1].scatter(centric[:, 0], centric[:, 2], s=2, color=colour)
    axes[0].set_title(f"world space: frames {motion.frames[0]}-{motion.frames[-1]}")
    centric_title = f"object-centric: all frames moved into frame {motion.frames[-1]}"
    share, frames = stray_points(fused)
    if share > 0.01:
        # a fused object is a few metres across: points far from it are background inside its masks, or a drifted fit
        where = ", ".join(str(motion.frames[j]) for j in frames)
        note = (f"{100 * share:.0f} % of these points lie over {STRAY_DISTANCE:g} m from the object, most from frame(s) {where}:\n"
                "background inside those masks (a box's visible part slipping off the object, depth errors at range)\n"
                "or a frame-pair fit that drifted; they are not the object's shape")
        axes[1].text(0.5, -0.13, note, transform=axes[1].transAxes, ha="center", va="top", fontsize=9, color="firebrick")
    axes[1].set_title(centric_title)
    bar = fig.colorbar(plt.cm.ScalarMappable(norm=matplotlib.colors.Normalize(motion.frames[0], motion.frames[-1]), cmap=cmap),
                       ax=axes, fraction=0.025, pad=0.02)
    bar.set_label("frame (colour = time)")
    for ax in axes:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out


def plot_results(seq_root: Path, results: Path, out: Path, seq_names: list[str] | None = None, video: bool = True,
                 say=print) -> list[Path]:
    """Every picture for every sequence of a result folder; ``say`` gets one line for each picture that
    could not be drawn, and why.  FormatError when there is nothing to draw."""
    from ..host.errors import FormatError

    names = seq_names or sorted(p.stem for p in results.glob("*.txt"))
    if not names:
        raise FormatError(results, "no result files (SEQ.txt) here: nothing to draw (motsfusion-jax track writes them)")
    missing = [n for n in names if not (results / f"{n}.txt").is_file()]
    if missing:
        raise FormatError(results, f"no result file for {', '.join(missing)}")
    written = []
    for name in names:
        seq = Sequence.load(seq_root, name)
        written += overlays(seq, results, out, video=video)
        if video and not any(p.name.startswith(f"overlay_{name}.") for p in written):
            say(f"{name}: no video: this OpenCV build encodes none of {', '.join(c for c, _ in VIDEO_CODECS)}")
        _, details, _ = _load(results, name)
        if details:
            written.append(birds_eye(details, out / f"birds_eye_{name}.png"))
        else:
            say(f"{name}: no bird's-eye view: {results / 'details' / (name + '.json')} is missing (track writes it beside the result)")
    return written


def reconstructions(seq_root: Path, results: Path, out: Path, seq_names: list[str] | None, count: int) -> list[Path]:
    """The ``count`` longest tracklets' reconstructions per sequence (stages 1 and 3 are re-run with the defaults).

    Titles name the result's track id (as on the overlays and the bird's-eye view) and its tracklets,
    where ``details/SEQ.json`` has the same tracklet."""
    from tqdm import tqdm

    from ..tracking import TrackerConfig, build_tracklets, fuse
    from ..tracking.evidence import evidence_for, resolve

    names = seq_names or sorted(p.stem for p in results.glob("*.txt"))
    written = []
    for name in names:
        seq = Sequence.load(seq_root, name)
        _, details, _ = _load(results, name)
        owner = {}
        for tid, t in (details or {}).get("tracks", {}).items():
            for tr in t["tracklets"]:
                owner[(tr["id"], tr["start"], tr["end"])] = (int(tid), [x["id"] for x in t["tracklets"] if not x["recovered"]])
        config = TrackerConfig()
        evidence = evidence_for(seq, config, resolve(config), "depth")  # the reconstruction of the masks' depth points
        tracklets = sorted(build_tracklets(seq, evidence=evidence, progress=True), key=lambda tr: -len(tr.frames))[:count]
        for mo in tqdm(fuse(seq, tracklets, evidence=evidence).values(), desc=f"reconstructions of {name}", unit="tracklet", leave=False):
            tr = next(t for t in tracklets if t.id == mo.tracklet_id)
            track = owner.get((tr.id, tr.start, tr.end))
            title = (f"{name}, track {track[0]} (tracklets {', '.join(map(str, track[1]))}; this one {tr.id}): dynamic 3D reconstruction"
                     if track else f"{name}, tracklet {tr.id} (not in this result's tracks): dynamic 3D reconstruction")
            stem = f"reconstruction_{name}_track{track[0]}_{tr.id}" if track else f"reconstruction_{name}_{tr.id}"
            written.append(reconstruction(mo, out / f"{stem}.png", title))
    return written
