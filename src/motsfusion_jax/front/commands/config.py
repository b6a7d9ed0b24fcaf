"""``motsfusion-jax config``: every setting with its default, as a TOML file that --config reads back."""

from __future__ import annotations

import argparse


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("config", help="show the configuration defaults (TOML)",
                            description="Print every threshold with its default, as a TOML file that track --config accepts.")
    parser.add_argument("--print", action="store_true", help="print the defaults (what the bare command does too)")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Print the configuration defaults (a TOML file `--config` accepts)."""
    from ...tracking.config import defaults_toml

    print(defaults_toml(), end="")
    return 0
