"""The ``samm`` command: one entry point, one subcommand per pipeline stage.

Each subcommand lives in its own module that defines ``add_parser(subparsers)`` and
``run(args) -> int``; this file only lists them, so a stage adds its command
without touching the others.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from cellfea.provenance import samm_version

__all__ = ["main"]

# (module, subcommand) in the order ``samm --help`` lists them
_SUBCOMMANDS: tuple[str, ...] = (
    "pipelines.cell",
    "pipelines.fit",
    "pipelines.design_map",
    "pipelines.simulate",
    "pipelines.fit_and_simulate",
)


def _configure_logging(level: str) -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper()),
        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
        stream=sys.stderr,
        force=True,
    )


def build_parser() -> argparse.ArgumentParser:
    """Return the top-level parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="samm",
        description=(
            "samm: soft adaptive mechanical metamaterials. From a bistable kirigami cell "
            "(cell FEA) to its double-well energy (fit) to the motion of a structure "
            "(continuum simulation)."
        ),
    )
    parser.add_argument("--version", action="version", version=f"samm {samm_version()}")
    parser.add_argument(
        "--log-level",
        default="INFO",
        choices=["DEBUG", "INFO", "WARNING", "ERROR"],
        help="logging verbosity (default: INFO)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _SUBCOMMANDS:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``samm`` with ``argv`` (default: ``sys.argv[1:]``); return the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    _configure_logging(args.log_level)
    if args.command is None:
        parser.print_help()
        return 0
    return int(args.run(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
