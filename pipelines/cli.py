"""The ``samm`` command: one entry point, one subcommand per pipeline stage.

Each subcommand lives in its own module that defines ``add_parser(subparsers)`` and
``run(args) -> int``; this file only lists them, so a stage adds its command
without touching the others.

Only the module of the subcommand being run is imported: ``samm --version`` and
``samm --help`` load no solver (they list the subcommands from :data:`SUBCOMMANDS`), and
``samm cell`` does not load the continuum solver.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import re
import sys

from core.provenance import samm_version

__all__ = ["SUBCOMMANDS", "HelpFormatter", "SammParser", "build_parser", "main"]

#: (subcommand, module, one-line help) in the order ``samm --help`` lists them
SUBCOMMANDS: tuple[tuple[str, str, str], ...] = (
    ("cell", "pipelines.cell",
     "finite-strain FEA of one periodic cell: W(eps_vol), its verdict (bistable or not), "
     "plot and mesh"),
    ("fit", "pipelines.fit", "fit the double well chi(eps) = W / 3 to a cell energy curve"),
    ("design-map", "pipelines.design_map",
     "sweep two cell parameters (cell FEA per point) and draw the Fig. 2 design maps"),
    ("simulate", "pipelines.simulate", "run a continuum scene (transition fronts, Eq. 5)"),
    ("run", "pipelines.fit_and_simulate",
     "fit-and-simulate: cell designs -> cell FEA -> fits -> scene -> report"),
    ("design", "pipelines.design", "inverse design: a scene's wells for a target, then the cells"),
)

#: third-party loggers that speak at INFO about their own internals (scikit-fem prints
#: one line per assembly); shown only with ``--log-level DEBUG``
QUIET_LOGGERS: tuple[str, ...] = ("skfem", "matplotlib", "PIL", "distributed", "numba")

EPILOG = (
    "Every subcommand has --help with its defaults and units. Conventions: SI units "
    "(lengths in m, energy densities in Pa); eps_vol = tr(eps) / 2 is the volumetric strain "
    "of the cell (0: closed state); chi = W / 3 is the continuum's double well. "
    "A newcomer's walk-through: docs/tutorial.md."
)


class SammParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` that takes ``-1e-3`` and ``-0.01L`` as values, not as options.

    argparse reads an argument that starts with ``-`` as an option unless it looks like a
    negative number (``-1``, ``-0.5``), so ``--c -0.01L`` (a length in L) or ``--E -1e9``
    failed with "expected one argument" before the value could be checked. With exponents
    and the ``L`` suffix counted as numbers, the value reaches the option's own check,
    which names the option and its range. No samm option looks like a number.
    """

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self._negative_number_matcher = re.compile(
            r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?[lL]?$")


class HelpFormatter(argparse.HelpFormatter):
    """Appends ``(default: X)`` to every option whose help does not state its default."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if ("default" in text or not action.option_strings or d is None or d is False
                or d is argparse.SUPPRESS or (isinstance(d, str | list) and not d)):
            return text
        return text + " (default: %(default)s)"


def _configure_logging(level: str) -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper()),
        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
        stream=sys.stderr,
        force=True,
    )
    if level.upper() != "DEBUG":
        for name in QUIET_LOGGERS:
            logging.getLogger(name).setLevel(logging.WARNING)


def _chosen(argv: list[str]) -> str | None:
    """The subcommand named in ``argv`` (its first word that is not an option)."""
    names = {s[0] for s in SUBCOMMANDS}
    skip = False
    for a in argv:
        if skip:
            skip = False
            continue
        if a == "--log-level":
            skip = True
            continue
        if not a.startswith("-"):
            return a if a in names else None
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """Return the top-level parser.

    Parameters
    ----------
    argv
        The command line about to be parsed: only the subcommand it names gets its full
        parser (its module is imported); the others are listed with their one-line help.
        ``None`` registers every subcommand in full.
    """
    parser = SammParser(
        prog="samm",
        description=(
            "samm: soft adaptive mechanical metamaterials. From a bistable kirigami cell "
            "(cell FEA) to its double-well energy (fit) to the motion of a structure "
            "(continuum simulation)."
        ),
        epilog=EPILOG,
    )
    parser.add_argument("--version", action="version", version=f"samm {samm_version()}")
    parser.add_argument(
        "--log-level",
        default="INFO",
        choices=["DEBUG", "INFO", "WARNING", "ERROR"],
        help="logging verbosity; DEBUG also shows third-party libraries' INFO lines "
        "(default: INFO)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = None if argv is None else _chosen(argv)
    for name, module, text in SUBCOMMANDS:
        if argv is None or name == chosen:
            p = importlib.import_module(module).add_parser(sub)
            p.epilog = p.epilog or EPILOG
            p.formatter_class = HelpFormatter
        else:
            sub.add_parser(name, help=text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``samm`` with ``argv`` (default: ``sys.argv[1:]``); return the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    _configure_logging(args.log_level)
    if args.command is None:
        parser.print_help()
        return 0
    return int(args.run(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
