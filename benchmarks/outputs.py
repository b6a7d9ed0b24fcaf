"""Where a benchmark writes its JSON: a scratch folder, unless asked to update the committed results.

Running a benchmark as the README shows leaves the checkout clean; the
figures the README cites are rewritten only with ``--update-results``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
SCRATCH = Path(tempfile.gettempdir()) / "motsfusion-benchmarks"


def add_output_options(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("--out", type=Path, help=f"JSON file to write (default {SCRATCH / (name + '.json')})")
    parser.add_argument("--update-results", action="store_true",
                        help=f"write benchmarks/results/{name}.json, the committed figures the README cites")


def output_path(args: argparse.Namespace, name: str) -> Path:
    if args.out is not None:
        return args.out
    return (RESULTS if args.update_results else SCRATCH) / f"{name}.json"


def command_line(argv) -> str:
    """The command that ran this benchmark, as a user would type it (``argv`` as ``main`` got it)."""
    return "python " + " ".join([Path(sys.argv[0]).as_posix()] + (argv if argv is not None else sys.argv[1:]))


def write_report(path: Path, report: dict) -> None:
    """The report as indented JSON, written atomically, and a line saying where; ``made`` says what made it
    (`tracking.provenance.run_provenance`: git checkout, versions, the command without machine paths)."""
    from motsfusion_jax.host.textfile import write_text_atomic
    from motsfusion_jax.tracking.provenance import public_command, run_provenance

    report = dict(report)
    if "command" in report:
        report["command"] = public_command(report["command"])
    report["made"] = run_provenance(report.get("command") or command_line(None))
    write_text_atomic(path, json.dumps(report, indent=2) + "\n")
    print(f"wrote {path}")
