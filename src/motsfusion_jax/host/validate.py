"""Check files and whole sequence folders; every problem as ``FILE:LINE: message``.

A file's format follows from its extension and the folder it sits in (the
layout of docs/data.md, which is KITTI tracking's own); a ``.txt`` file elsewhere is
recognised from its first line.  A folder that holds sequence sub-folders
(``calib/``, ``poses/``, ``instances_txt/`` ...) is checked sequence by
sequence, with cross-checks: frame counts of labels against poses, mask sizes
against the sequence's image size, frame indices inside the sequence.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from .errors import FormatError
from .formats import dense, kitti, mots
from .sequence import FRAME_COVERAGE, POINTRCNN_CLASSES, SequenceFolder, evidence_for, frame_ranges, path_problem

SEQUENCE_PARTS = ("calib", "poses", "label_02", "instances_txt", "detections", "instances", "flow", "depth", "disparity")
_TEXT_SUFFIXES = {".txt", ""}
_KNOWN_SUFFIXES = {".txt", ".png", ".flo", ".npy", ".npz"}


@dataclass(frozen=True)
class Problem:
    path: str
    line: int | None
    message: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.message}" if self.line is not None else f"{self.path}: {self.message}"

    @staticmethod
    def of(err: FormatError) -> "Problem":
        return Problem(err.path, err.line, err.message)


@dataclass
class Report:
    problems: list[Problem]
    files_checked: int

    @property
    def ok(self) -> bool:
        return not self.problems


def _guard(problems: list[Problem], check: Callable[[], object]) -> object | None:
    try:
        return check()
    except FormatError as err:
        problems.append(Problem.of(err))
        return None


def _sniff_text(path: Path) -> str | None:
    """Guess a text file's format from its first non-blank line."""
    try:
        with open(path, "rb") as fh:
            for raw in fh:
                text = raw.decode("utf-8", errors="replace").strip()
                if not text:
                    continue
                if text.startswith(("P0:", "P2:", "R_rect", "R0_rect", "Tr_")):
                    return "calib"
                if "," in text and len(text.split(",")) == 15:
                    return "pointrcnn"
                fields = text.split()
                if len(fields) == 4 and fields[1] == "empty":
                    return "seqmap"
                return {6: "mots", 10: "detections", 12: "poses", 16: "kitti_objects", 17: "labels", 18: "labels"}.get(len(fields))
    except OSError:
        return None
    return None


def file_kind(path: Path) -> str | None:
    """The format of a file, from its extension and folder (None: not a format we know)."""
    suffix = path.suffix.lower()
    parents = [p.name for p in path.parents][:3]
    parent = parents[0] if parents else ""
    grandparent = parents[1] if len(parents) > 1 else ""
    if "seqmap" in path.name:
        return "seqmap"
    if suffix == ".flo":
        return "flo"
    if suffix in (".npy", ".npz"):
        return "depth_array"
    if suffix == ".png":
        return {"flow": "flow_png", "flow_backward": "flow_png", "depth": "depth_png", "disparity": "disparity_png", "instances": "instance_png"}.get(grandparent, "png")
    if suffix == ".txt":
        if len(parents) > 2 and parents[2] == "detections" and parent not in kitti.POINTRCNN_CLASSES.values():
            return "kitti_objects"  # detections/NAME/SEQ/FRAME.txt
        if "pointrcnn" in parents:
            return "pointrcnn"
        by_folder = {"label_02": "labels", "calib": "calib", "poses": "poses", "instances_txt": "mots_gt", "detections": "detections"}
        return by_folder.get(parent) or _sniff_text(path)
    return None


def check_file(path: Path, *, kind: str | None = None, num_frames: int | None = None, image_size=None, calib=None) -> list[Problem]:
    """All problems of one file (an empty list when it is valid)."""
    kind = kind or file_kind(path)
    problems: list[Problem] = []
    if kind is None:
        return [Problem(str(path), None, "unknown file format (see docs/data.md for what goes where)")]
    readers: dict[str, Callable[[], object]] = {
        "seqmap": lambda: kitti.read_seqmap(path),
        "flo": lambda: dense.read_flo(path),
        "depth_array": lambda: dense.read_depth(path),
        "flow_png": lambda: dense.read_kitti_flow_png(path),
        "depth_png": lambda: dense.read_depth_png(path),
        "disparity_png": (
            (lambda: dense.read_disparity_png(path, focal=calib.focal, baseline=calib.baseline))
            if calib is not None
            else (lambda: dense.read_png(path, channels=1, dtype="uint16"))
        ),
        "instance_png": lambda: mots.read_instance_png(path, image_size=image_size),
        "png": lambda: _any_png(path),
        "pointrcnn": lambda: kitti.read_pointrcnn(path, num_frames=num_frames),
        "kitti_objects": lambda: kitti.read_kitti_objects(path, num_frames=num_frames),
        "labels": lambda: kitti.read_tracking_labels(path, num_frames=num_frames),
        "calib": lambda: kitti.read_calibration(path),
        "poses": lambda: kitti.read_poses(path),
        "mots_gt": lambda: mots.read_mots_txt(path, ground_truth=True, image_size=image_size, num_frames=num_frames),
        "mots": lambda: mots.read_mots_txt(path, image_size=image_size, num_frames=num_frames),
        "detections": lambda: mots.read_detections_txt(path, image_size=image_size, num_frames=num_frames),
    }
    result = _guard(problems, readers[kind])
    if result is not None and image_size is not None and kind in ("flo", "depth_array", "flow_png", "depth_png", "disparity_png"):
        shape = (result[0] if isinstance(result, tuple) else result).shape[:2]
        if tuple(shape) != tuple(image_size):
            problems.append(Problem(str(path), None, f"image is {shape[0]}x{shape[1]}, the sequence's is {image_size[0]}x{image_size[1]}"))
    return problems


def _any_png(path: Path):
    data = dense._read_bytes(path)
    dense._check_png_chunks(path, data)


# ----------------------------------------------------------- sequence roots


def is_sequence_root(folder: Path) -> bool:
    return folder.is_dir() and any((folder / part).is_dir() for part in ("calib", "poses", "label_02", "instances_txt"))


def sequence_names(root: Path) -> list[str]:
    """The sequences of a sequence root: every name with a text file under ``calib/``, ``poses/``,
    ``label_02/``, ``instances_txt/``, ``detections/`` or ``detections/pointrcnn/CLASS/``, or a folder of
    per-frame detections ``detections/NAME/SEQ/``."""
    names: set[str] = set()
    for part in ("calib", "poses", "label_02", "instances_txt", "detections", *(f"detections/pointrcnn/{c}" for c in POINTRCNN_CLASSES)):
        folder = root / part
        if folder.is_dir():
            names.update(p.stem for p in folder.glob("*.txt"))
    detections = root / "detections"
    if detections.is_dir():  # per-frame 3D detections: detections/NAME/SEQ/FRAME.txt
        names.update(p.name for p in detections.glob("*/*") if p.is_dir() and p.name not in kitti.POINTRCNN_CLASSES.values())
    return sorted(names)


def _present(path: Path, problems: list[Problem], covered: set[Path], want: str = "file") -> bool:
    """Whether a regular ``want`` is at ``path``; anything else standing there is a problem."""
    problem = path_problem(path, want)
    if problem:
        covered.add(path)
        problems.append(Problem(str(path), None, problem))
        return False
    return path.is_file() if want == "file" else path.is_dir()


def _missing_frame_problems(layout: SequenceFolder, num_frames: int, missing: dict[str, list[int]]) -> list[Problem]:
    """Per-frame inputs without a file for some frames, each named by the file that should be there; where every
    per-frame input stops short of the poses by the same frames, the poses file has rows to spare (its first extra row)."""
    ends = {kind: num_frames + FRAME_COVERAGE[kind][1] for kind in missing}
    tails = {kind: absent for kind, absent in missing.items() if absent == list(range(absent[0], ends[kind]))}
    spare = {ends[k] - absent[0] for k, absent in tails.items()}
    present = [k for k in FRAME_COVERAGE if any(f.is_dir() for f in layout.input_folders(k))]
    if missing and len(tails) == len(present) and len(spare) == 1:
        extra = spare.pop()
        first = num_frames - extra
        return [Problem(str(layout.poses), first + 1, f"{num_frames} poses, but the per-frame inputs "
                        f"({', '.join(missing)}) stop {extra} frame(s) short: one pose per frame, so rows {first + 1}.."
                        f"{num_frames} have no frame (a pose repeated, or the file of another sequence?)")]
    problems = []
    for kind, absent in missing.items():
        first, last = FRAME_COVERAGE[kind]
        folders = [f for f in layout.input_folders(kind) if f.is_dir()]
        suffix = next((q.suffix for f in folders for q in sorted(f.iterdir()) if q.is_file()), ".png")
        for frame in absent[:3]:
            problems.append(Problem(str(folders[0] / f"{frame:06d}{suffix}"), None,
                                    f"missing: {kind} needs a file for each of frames {first}..{num_frames - 1 + last} "
                                    f"({num_frames} poses)"))
        if len(absent) > 3:
            problems.append(Problem(str(folders[0]), None, f"also no {kind} file for frame(s) {frame_ranges(absent[3:])}"))
    return problems


def _first_line_from(path: Path, frame: int) -> int | None:
    """The line of the first record (frame in the first column) at or past ``frame``."""
    from .textfile import lines

    for number, fields in lines(path):
        try:
            if int(fields[0]) >= frame:
                return number
        except (ValueError, IndexError):
            continue
    return None


def _check_sequence(root: Path, name: str, covered: set[Path], frames: str = "all",
                    lengths: dict[str, int | None] | None = None) -> list[Problem]:
    """The problems of one sequence; ``lengths[name]`` gets its frame count (None without valid poses)."""
    layout = SequenceFolder(root, name)
    problems: list[Problem] = []

    def required(path: Path, what: str, read):
        if _present(path, problems, covered):
            covered.add(path)
            return _guard(problems, lambda: read(path))
        if not os.path.lexists(path):  # something broken standing there is already a problem
            problems.append(Problem(str(path), None, f"missing: sequence {name} needs {what} (see docs/data.md)"))
        return None

    calib = required(layout.calib, "its calibration (P2, P3)", kitti.read_calibration)
    boxes_only = _guard(problems, lambda: layout.boxes_only)
    if not os.path.lexists(layout.poses) and boxes_only:  # tracked in the camera frame (`Sequence.load`)
        poses, num_frames = None, _guard(problems, layout.frames_of_detections)
    else:
        poses = required(layout.poses, "its camera poses (one per frame)", kitti.read_poses)
        num_frames = None if poses is None else len(poses)
    if lengths is not None:
        lengths[name] = num_frames
    image_size = layout.infer_image_size()

    if _present(layout.labels, problems, covered):
        covered.add(layout.labels)
        labels = _guard(problems, lambda: kitti.read_tracking_labels(layout.labels))
        if labels and num_frames is not None:
            last = max(l.frame for l in labels)
            if last >= num_frames:
                problems.append(Problem(str(layout.labels), _first_line_from(layout.labels, num_frames),
                                        f"labels reach frame {last}, but {layout.poses} has {num_frames} poses (one per frame)"))
    for path, kind in ((layout.gt_txt, "mots_gt"), (layout.detections, "detections")):
        if _present(path, problems, covered):
            covered.add(path)
            problems += check_file(path, kind=kind, num_frames=num_frames, image_size=image_size)
    for folder in (layout.flow, layout.flow_backward, layout.depth, layout.disparity, layout.gt_png):
        if not _present(folder, problems, covered, "folder"):
            continue
        listed = _guard(problems, lambda: SequenceFolder.frame_files(folder))
        named = set((listed or {}).values())
        deep_left = None if frames == "all" else 1
        for path in sorted(folder.iterdir()):
            if not _present(path, problems, covered):
                continue
            covered.add(path)
            if listed is None:
                continue  # two files for one frame: reported above
            if path not in named:
                problems.append(Problem(str(path), None, "per-frame files must be named FFFFFF.png / .flo / .npy / .npz (6-digit frame)"))
                continue
            frame = int(path.name[:6])
            if num_frames is not None and frame >= num_frames:
                problems.append(Problem(str(path), None, f"frame {frame} is outside the sequence (frames 0..{num_frames - 1})"))
                continue
            if deep_left is not None:
                if deep_left == 0:
                    continue
                deep_left -= 1
            problems += check_file(path, num_frames=num_frames, image_size=image_size, calib=calib)
    if num_frames is not None:
        missing = _guard(problems, lambda: layout.missing_frames(num_frames)) or {}
        problems += _missing_frame_problems(layout, num_frames, missing)
    pointrcnn = root / "detections" / "pointrcnn"
    for path in sorted(pointrcnn.glob(f"*/{name}.txt")) if pointrcnn.is_dir() else []:
        if _present(path, problems, covered):
            covered.add(path)
            problems += check_file(path, kind="pointrcnn", num_frames=num_frames)
    folder = _guard(problems, lambda: layout.frame_detections)
    if folder is not None and _present(folder, problems, covered, "folder"):
        covered.add(folder)
        for path in sorted(folder.iterdir()):
            if _present(path, problems, covered):
                covered.add(path)
                problems += check_file(path, kind="kitti_objects", num_frames=num_frames)
    return problems


def _check_seqmap(path: Path, root: Path | None, problems: list[Problem], lengths: dict[str, int | None] | None = None) -> None:
    """A seqmap in full, and, beside sequences, its names and frame counts against theirs (``lengths``:
    those `_check_sequence` found, else read from the poses here)."""
    entries = _guard(problems, lambda: kitti.read_seqmap(path))
    if not entries:
        if entries is not None:
            problems.append(Problem(str(path), None, "the seqmap lists no sequence"))
        return
    if root is None:
        return
    from .textfile import lines

    known = set(sequence_names(root))
    for (number, _), entry in zip(lines(path), entries):
        if entry.name not in known:
            problems.append(Problem(str(path), number, f"sequence {entry.name} is not in {root}"))
            continue
        poses = SequenceFolder(root, entry.name).poses
        if lengths is not None and entry.name in lengths:
            n = lengths[entry.name]
        else:
            n = _guard([], lambda: len(kitti.read_poses(poses))) if poses.is_file() else None
        if n is not None and entry.end >= n:
            problems.append(Problem(str(path), number, f"sequence {entry.name} ends at frame {entry.end}, "
                                    f"but {poses} has {n} poses (frames 0..{n - 1})"))


def _walk(folder: Path) -> Iterator[Path]:
    """Data files under ``folder`` (by extension; seqmaps by name), and anything broken standing among them."""
    for path in sorted(folder.rglob("*")):
        if any(part.startswith(".") for part in path.relative_to(folder).parts):
            continue  # hidden: an interrupted render's staging folder, editor files
        if path.is_dir() and not path.is_symlink() and "seqmap" not in path.name:
            continue
        if "seqmap" in path.name or path.suffix.lower() in _KNOWN_SUFFIXES:
            yield path


def validate_sequences(root: str | Path, names: Iterable[str]) -> Report:
    """The check `motsfusion-jax track` runs before any work: every text file of the
    named sequences in full, the per-frame files' names and frame numbers, and the
    first file of each per-frame folder in full (the loaders check the rest as they
    read them)."""
    root = Path(root)
    problems: list[Problem] = []
    covered: set[Path] = set()
    for name in names:
        problems += _check_sequence(root, name, covered, frames="first")
    return Report(problems, len(covered))


def validate(paths: Iterable[str | Path], progress: Callable[[Path], None] | None = None) -> Report:
    """Check every given file, and every file under every given folder.

    A folder that holds neither sequences nor data files is a problem (there
    is nothing to call valid), and so is anything that cannot be read."""
    problems: list[Problem] = []
    checked = 0
    for raw in paths:
        path = Path(raw)
        try:
            found, count = _validate_one(path, progress)
        except OSError as err:  # an unreadable folder met while walking, say
            found, count = [Problem(str(err.filename or path), None, f"cannot be read: {err.strerror or err}")], 0
        problems += found
        checked += count
    return Report(problems, checked)


def _validate_one(path: Path, progress) -> tuple[list[Problem], int]:
    problem = path_problem(path, "folder" if path.is_dir() else "file")
    if problem:
        return [Problem(str(path), None, problem)], 0
    if not path.exists():
        return [Problem(str(path), None, "no such file or folder")], 0
    if path.is_file():
        if "seqmap" in path.name:
            found: list[Problem] = []
            _check_seqmap(path, path.parent if is_sequence_root(path.parent) else None, found)
            return found, 1
        return check_file(path), 1
    problems: list[Problem] = []
    covered: set[Path] = set()
    lengths: dict[str, int | None] = {}  # of the sequences checked here, for the seqmaps beside them
    if is_sequence_root(path):
        for part in sorted(path.iterdir()):  # a folder of inputs that cannot be listed hides its sequences' files
            if part.is_dir() and not part.name.startswith(".") and (broken := path_problem(part, "folder")):
                problems.append(Problem(str(part), None, broken))
        for name in sequence_names(path):
            if progress:
                progress(path / name)
            problems += _check_sequence(path, name, covered, lengths=lengths)
    for file in _walk(path):
        if file in covered:
            continue
        covered.add(file)
        broken = path_problem(file)
        if broken:
            problems.append(Problem(str(file), None, broken))
        elif file.is_dir():
            problems.append(Problem(str(file), None, "a folder, where a seqmap file should be"))
        elif "seqmap" in file.name:
            _check_seqmap(file, file.parent if is_sequence_root(file.parent) else None, problems,
                          lengths if file.parent == path else None)
        elif (kind := file_kind(file)) is not None:
            problems += check_file(file, kind=kind)
        else:
            covered.discard(file)  # a README or picture beside the data
    if not covered and not problems:
        problems.append(Problem(str(path), None, "no sequences and no data files here (see docs/data.md for the layout)"))
    return problems, len(covered)


#: What each tracking mode reads from depth evidence (docs/tracking.md); the rest is optional.
MODE_NEEDS = {
    "oracle": ("ground truth",),
    "2d": ("detections",),
    "nofill": ("detections", "depth", "flow"),
    "full": ("detections", "depth", "flow"),
    "online": ("detections", "depth", "flow"),
}


def check_mode_inputs(root: str | Path, name: str, mode: str, evidence: str = "auto") -> tuple[list[Problem], list[str]]:
    """The inputs ``mode`` needs that sequence ``name`` lacks (problems), and what it will do without an
    optional one (notes, one line each), under ``evidence`` (`FusionConfig.evidence`: box evidence reads the
    3D detections alone)."""
    layout = SequenceFolder(Path(root), name)
    inputs = layout.inputs()
    # a 3D-detection file that is there but cannot be read (a symlink loop, a folder) would silently drop a class
    broken = [Problem(str(path), None, f"{problem} (the {cls} 3D detections of sequence {name})")
              for cls, path in layout.pointrcnn.items() if (problem := path_problem(path))]
    if evidence_for(evidence, inputs) == "boxes":
        problems = broken
        if not layout.has_boxes3d:
            problems.append(Problem(str(layout.root / "detections" / "pointrcnn"), None,
                                    f"missing: box evidence needs the sequence's 3D detections (detections/pointrcnn/CLASS/{name}.txt, "
                                    f"or per-frame files detections/NAME/{name}/FRAME.txt)"))
        if mode == "oracle":
            problems.append(Problem(str(layout.root), None, f"sequence {name}: mode oracle associates masks to the ground "
                                    "truth's and box evidence has none (choose another mode, or --evidence depth)"))
        return problems, []
    present = {
        "detections": layout.detections.is_file(),
        "ground truth": layout.gt_txt.is_file() or layout.gt_png.is_dir(),
        "depth": "depth" in inputs,
        "flow": "flow" in inputs,
    }
    where = {
        "detections": str(layout.detections),
        "ground truth": f"{layout.gt_txt} (or {layout.gt_png}/)",
        "depth": f"{layout.depth}/ or {layout.disparity}/",
        "flow": f"{layout.flow}/ (fusion follows points from frame to frame by it)",
    }
    problems = broken + [Problem(where[need], None, f"missing: mode {mode} needs the sequence's {need}")
                         for need in MODE_NEEDS[mode] if not present[need]]
    if evidence == "both" and not layout.has_boxes3d:
        problems.append(Problem(str(layout.root / "detections" / "pointrcnn"), None,
                                f"missing: evidence both needs the sequence's 3D detections (detections/pointrcnn/CLASS/{name}.txt)"))
    notes = []
    if mode == "2d" and not present["flow"]:
        notes.append(f"{name}: no {layout.flow}/: stage 1 compares masks without warping them by the optical flow")
    if mode == "oracle" and not present["depth"]:
        notes.append(f"{name}: no depth: mode oracle does not use it")
    if mode == "2d" and not present["depth"]:
        notes.append(f"{name}: no depth: stage 1 associates without its depth test")
    return problems, notes
