"""``motsfusion-jax validate``: every problem of some files or sequence folders as a ``FILE:LINE: message`` line."""

from __future__ import annotations

import argparse
import sys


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
    for problem in report.problems:
        print(problem)
    status = "valid" if report.ok else f"{len(report.problems)} problem(s)"
    print(f"{report.files_checked} file(s) checked: {status}", file=sys.stderr)
    return 0 if report.ok else 2
