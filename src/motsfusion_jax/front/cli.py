"""The ``motsfusion-jax`` command: one subcommand per job.

Each subcommand lives in a function ``_cmd_<name>(args) -> int`` registered in
`build_parser`; later stages add theirs the same way.
"""

from __future__ import annotations

import argparse
import platform
import sys
from collections.abc import Sequence

from .. import __version__


def _cmd_info(args: argparse.Namespace) -> int:
    """Print versions and the JAX devices this installation will compute on."""
    import jax
    import numpy
    import optimistix
    import scipy

    print(f"motsfusion-jax {__version__}")
    print(f"python         {platform.python_version()} ({sys.executable})")
    print(f"jax            {jax.__version__}, backend {jax.default_backend()}")
    print(f"optimistix     {optimistix.__version__ if hasattr(optimistix, '__version__') else 'installed'}")
    print(f"numpy          {numpy.__version__}")
    print(f"scipy          {scipy.__version__}")
    print(f"float64        {'enabled' if jax.config.jax_enable_x64 else 'off (set JAX_ENABLE_X64=1 to allow it)'}")
    for device in jax.devices():
        print(f"device         {device.platform}:{device.id} {device.device_kind}")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    """Check files or sequence folders; one ``FILE:LINE: message`` line per problem."""
    from ..host.validate import validate

    report = validate(args.paths, progress=(lambda p: print(f"checking {p}", file=sys.stderr)) if args.verbose else None)
    for problem in report.problems:
        print(problem)
    status = "valid" if report.ok else f"{len(report.problems)} problem(s)"
    print(f"{report.files_checked} file(s) checked: {status}", file=sys.stderr)
    return 0 if report.ok else 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="motsfusion-jax",
        description="MOTSFusion multi-object tracking and segmentation on a JAX geometry core.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    info = sub.add_parser("info", help="show versions and the JAX devices in use")
    info.set_defaults(func=_cmd_info)
    validate = sub.add_parser(
        "validate",
        help="check KITTI / KITTI MOTS files or sequence folders",
        description="Check files or whole sequence folders (format by extension and folder, see docs/data.md). "
        "Prints one FILE:LINE: message line per problem; exits 0 when all are valid, 2 otherwise.",
    )
    validate.add_argument("paths", nargs="+", metavar="PATH")
    validate.add_argument("-v", "--verbose", action="store_true", help="name each sequence as it is checked")
    validate.set_defaults(func=_cmd_validate)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help(sys.stderr)
        return 2
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
