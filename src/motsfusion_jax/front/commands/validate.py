"""``motsfusion-jax validate``: every problem of some files or sequence folders as a ``FILE:LINE: message`` line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser(
                            "validate",
                            help="check KITTI / KITTI MOTS files or sequence folders",
                            description="Check files or whole sequence folders (format by extension and folder, see docs/data.md). "
                            "Prints one FILE:LINE: message line per problem; exits 0 when all are valid, 2 otherwise.",
                            )
    parser.add_argument("paths", nargs="+", metavar="PATH",
                        help="a file (its format follows from its name and folder) or a folder of sequences")
    parser.add_argument("-v", "--verbose", action="store_true", help="name each sequence as it is checked")
    parser.add_argument("--seqmap", type=Path, help="also check this seqmap against each folder PATH, as track --seqmap does: "
                        "every sequence it names must be there")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Check files or sequence folders; one ``FILE:LINE: message`` line per problem."""
    from ...host.validate import validate

    if args.verbose:
        report = validate(args.paths, progress=lambda p: print(f"checking {p}", file=sys.stderr))
    else:
        from tqdm import tqdm

        with tqdm(desc="validating", unit="seq", leave=False) as bar:  # a bar over the sequences as they are checked
            report = validate(args.paths, progress=lambda p: (bar.set_postfix_str(p.name), bar.update()))
    problems = list(report.problems)
    if args.seqmap is not None:
        problems += seqmap_problems(args.seqmap, [Path(p) for p in args.paths if Path(p).is_dir()])
    for problem in problems:
        print(problem)
    status = "valid" if not problems else f"{len(problems)} problem(s)"
    print(f"{report.files_checked + (args.seqmap is not None)} file(s) checked: {status}", file=sys.stderr)
    return 0 if not problems else 2


def seqmap_problems(seqmap: Path, roots: list[Path]) -> list:
    """The seqmap's problems for tracking each of ``roots`` with it: unreadable, empty, or naming a sequence a
    root does not hold (its line, the sequences there and the one meant), as `track --seqmap` refuses them."""
    from ...host.errors import FormatError
    from ...host.formats.kitti import read_seqmap
    from ...host.validate import Problem
    from .common import absent_sequences, held_sequences, missing_sequence

    try:
        entries = read_seqmap(seqmap)
    except FormatError as err:
        return [Problem.of(err)]
    if not entries:
        return [Problem(str(seqmap), None, "the seqmap lists no sequence")]
    lines = {}
    for number, line in enumerate(seqmap.read_text(encoding="utf-8-sig").splitlines(), 1):
        if line.split():
            lines.setdefault(line.split()[0], number)
    out = []
    for root in roots:
        there = held_sequences(root)
        for name in absent_sequences(root, [entry.name for entry in entries]):
            out.append(Problem(str(seqmap), lines.get(name), f"sequence {name} is not under {root} ({missing_sequence(name, there)})"))
    return out
