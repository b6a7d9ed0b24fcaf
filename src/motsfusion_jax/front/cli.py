"""The ``motsfusion-jax`` command: one subcommand per module of `front.commands`."""

from __future__ import annotations

import _thread
import argparse
import contextlib
import importlib
import sys
import threading
from collections.abc import Sequence

from ..version import __version__
from .commands import COMMANDS


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="motsfusion-jax",
        description="MOTSFusion multi-object tracking and segmentation on a JAX geometry core.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        module = importlib.import_module(f".commands.{name}", __package__)
        module.add_parser(sub).set_defaults(module=module)
    return parser


#: seconds after which a swallowed Ctrl-C is raised again (`_interrupts_not_swallowed`)
AGAIN_AFTER_S = 0.05


@contextlib.contextmanager
def _interrupts_not_swallowed():
    """Ctrl-C that lands in a garbage-collector callback (JAX registers one) or a destructor is not lost.

    Python cannot raise there: it prints "Exception ignored in ..." and goes on, so the command would run
    until its next Ctrl-C.  While the command runs, such an interrupt is raised again in the main thread
    instead, silently, a moment later (from another thread: raised at once it would land in the same
    callback)."""
    previous, running = sys.unraisablehook, [True]

    def interrupt() -> None:
        if running[0]:  # not once the command has returned
            _thread.interrupt_main()

    def hook(unraisable) -> None:
        if unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt):
            again = threading.Timer(AGAIN_AFTER_S, interrupt)
            again.daemon = True
            again.start()
            return
        previous(unraisable)

    sys.unraisablehook = hook
    try:
        yield
    finally:
        running[0] = False
        sys.unraisablehook = previous


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    parser.set_defaults(argv=list(sys.argv[1:] if argv is None else argv))  # what made a result (train-prior records it)
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help(sys.stderr)
        return 2
    try:
        with _interrupts_not_swallowed():
            return int(args.func(args))
    except KeyboardInterrupt:
        # every file is written atomically, so what is there is whole; a command says what is not
        said = getattr(args.module, "interrupted", None)
        if said is not None:
            said(args)
        else:
            print(f"motsfusion-jax {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
