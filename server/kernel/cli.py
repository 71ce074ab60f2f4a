"""The shape every ``teleop-study`` subcommand shares, for the modules that register them."""

from __future__ import annotations

import argparse
from collections.abc import Callable


def add_command(
    subparsers: argparse._SubParsersAction,
    name: str,
    func: Callable[[argparse.Namespace], int],
    *,
    help: str,
    description: str,
    epilog: str | None = None,
    json_help: str | None = None,
) -> argparse.ArgumentParser:
    """A subcommand run by ``func``: ``epilog`` is printed as written, and ``--json`` (described by
    ``json_help``) is taken when given."""
    parser = subparsers.add_parser(
        name,
        help=help,
        description=description,
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter if epilog else argparse.HelpFormatter,
    )
    if json_help:
        parser.add_argument("--json", action="store_true", help=json_help)
    parser.set_defaults(func=func)
    return parser
