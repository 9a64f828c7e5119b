"""The error boundary of every ``samm`` command, and the checks that run before any work.

Every command's ``run(args)`` is wrapped by :func:`command`, which turns what can go
wrong into one clear line on the log and an exit status:

======  ==================================================================================
status  meaning
======  ==================================================================================
0       success (each command's own docstring says what else it counts as success)
1       the computation ran and failed (a solve that stopped early, failed sweep points)
2       bad input, found early or late: a value out of range, a malformed or missing file,
        a geometry the mesher refuses, an unwritable ``--out``, a problem too large for
        its limit (:class:`InputError`, and every ``ValueError`` or ``OSError`` that
        escapes the command: its message names the input; an ``ArithmeticError``, the
        overflow of a value far out of scale)
3       internal error: anything else; the traceback goes to a log file
        (``OUT/error.log`` when the output folder exists, else a file in the temporary
        folder) and the one line names it
130     interrupted (Ctrl-C, or SIGTERM while the command runs): the line says what was
        kept (:data:`INTERRUPT_KEPT` per command, or the :class:`Interrupted` message of
        a command that wrote its partial result)
======  ==================================================================================

:func:`check_out_dir` refuses an ``--out`` that is a file, lies under a file or cannot be
written, and :func:`check_no_links` one that holds a symbolic link, before anything is
computed; :func:`command` applies both to ``args.out`` (and ``args.cache``) of every
command. :func:`estimate_cell_elements` is the cost guard of
the cell FEA (``samm cell``, ``samm run``), the continuum's is
:func:`continuum.mesh.estimate_elements`.
"""

from __future__ import annotations

import argparse
import functools
import logging
import math
import os
import signal
import tempfile
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = [
    "CELL_MAX_ELEMENTS",
    "EXIT_INPUT",
    "EXIT_INTERNAL",
    "EXIT_INTERRUPTED",
    "INTERRUPT_KEPT",
    "InputError",
    "Interrupted",
    "SignalInterrupt",
    "available_cores",
    "cap_workers",
    "check_cell_cost",
    "check_cell_job_cost",
    "check_finite",
    "check_no_links",
    "check_out_dir",
    "command",
    "estimate_cell_elements",
    "sigterm_as_interrupt",
]

logger = logging.getLogger(__name__)

EXIT_INPUT = 2
EXIT_INTERNAL = 3
EXIT_INTERRUPTED = 130

# cell FEA cost guard: triangles of a cell mesh ~ A / h_max^2 + B / h_hinge^2 (sizes in
# units of L and c), fitted to the default cell's gmsh meshes at (h_hinge, h_max) = (0.6,
# 0.1) -> 4285 and (0.3, 0.1) -> 12165 triangles (corners at h_hinge / 10); it
# over-estimates (0.6, 0.05) -> 6551 and (0.3, 0.05) -> 15996 by 40 % and 7 %
_CELL_FAR, _CELL_HINGE = 17.0, 950.0
CELL_MAX_ELEMENTS = 100_000  # 23x the default mesh (4285 triangles, 40 s a curve)


#: what an interrupted command leaves behind, when it raised no :class:`Interrupted`
INTERRUPT_KEPT: dict[str, str] = {
    "cell": "no curve was solved, or it was written in full: run.json, written last, is "
            "missing when the folder is incomplete",
    "fit": "the fit is incomplete (rerun the command)",
    "design-map": "every finished point is in the point cache; a rerun resumes from it",
    "simulate": "no history was written (the command stopped before its time loop)",
    "run": "every finished cell FEA is in the cell cache; a rerun takes it from there",
    "design": "every finished evaluation is in the cache; a rerun takes it from there",
}


class InputError(ValueError):
    """Bad input found by a command; the message names the input and what is allowed."""


class Interrupted(KeyboardInterrupt):
    """An interrupt after the command wrote its partial result; the message says what."""


class SignalInterrupt(KeyboardInterrupt):
    """SIGTERM turned into an interrupt (:func:`sigterm_as_interrupt`)."""


def check_finite(name: str, value: float | None, *, positive: bool = False) -> None:
    """Raise :class:`InputError` unless ``value`` is ``None`` or finite (and ``> 0``)."""
    if value is None:
        return
    if not math.isfinite(value):
        raise InputError(f"{name}: must be a finite number, got {value!r}")
    if positive and not value > 0:
        raise InputError(f"{name}: must be > 0, got {value!r}")


def check_out_dir(path: Path, name: str = "--out") -> Path:
    """Create the output folder ``path`` (parents too), or say why it cannot be.

    Raises
    ------
    InputError
        ``path`` is an existing file, lies under a file, or cannot be created or written.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{name}: {str(path)!r} is an existing file, not a folder")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"{name}: {str(path)!r} lies under the file {str(parent)!r}")
            break
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{name}: cannot create the folder {str(path)!r}: "
                         f"{exc.strerror or exc}") from exc
    if not os.access(path, os.W_OK | os.X_OK):
        raise InputError(f"{name}: the folder {str(path)!r} is not writable")
    return path


def check_no_links(path: Path, name: str = "--out") -> None:
    """Refuse a symbolic link anywhere inside the folder ``path`` (``path`` itself may be one).

    Every file a command writes lies inside ``--out`` (or ``--cache``); a link there,
    to a file or a folder, would make the command write outside it (``OUT/report.md ->
    ~/notes.md`` overwritten, ``OUT/cells/q -> /elsewhere`` filled). The folders are
    walked without following links; hidden entries (names starting with ``.``, such as a
    virtual environment's ``.venv`` in an ``--out .``) are skipped: samm writes none (its
    temporary files are created new, with ``O_EXCL``).

    Raises
    ------
    InputError
        Naming the first link found and where it points.
    """
    stack = [Path(path)]
    while stack:
        folder = stack.pop()
        try:
            entries = list(os.scandir(folder))
        except FileNotFoundError:
            continue
        for entry in entries:
            if entry.name.startswith("."):
                continue
            if entry.is_symlink():
                target = os.readlink(entry.path)
                raise InputError(
                    f"{name}: {entry.path!r} is a symbolic link (to {target!r}); samm writes "
                    f"only plain files inside {name}, never through a link: remove it or "
                    f"choose another {name}")
            if entry.is_dir(follow_symlinks=False):
                stack.append(Path(entry.path))


def estimate_cell_elements(h_hinge: float, h_max: float) -> int:
    """Triangles of a cell mesh with these sizes (``h_hinge`` over c, ``h_max`` over L)."""
    n = _CELL_FAR / h_max / h_max + _CELL_HINGE / h_hinge / h_hinge  # no underflow to 0
    return round(min(n, 1e18)) if math.isfinite(n) else 10**18


def check_cell_cost(h_hinge: float, h_max: float, max_elements: int | None = None,
                    flag: str = "--max-elements") -> int:
    """Refuse a cell mesh estimated beyond ``max_elements`` (default :data:`CELL_MAX_ELEMENTS`).

    Returns the estimate; raises :class:`InputError` naming the sizes and ``flag``.
    """
    limit = CELL_MAX_ELEMENTS if max_elements is None else int(max_elements)
    if limit < 1:
        raise InputError(f"{flag}: must be >= 1, got {limit}")
    n = estimate_cell_elements(h_hinge, h_max)
    if n > limit:
        raise InputError(
            f"h_hinge = {h_hinge:g}, h_max = {h_max:g}: the cell mesh would have about {n:,} "
            f"triangles, more than the limit {limit:,} (the default mesh has about 4,300; "
            f"raise the limit with {flag} N if you mean it)")
    return n


def check_cell_job_cost(job: Any, where: str, max_elements: int | None = None,
                        flag: str = "--max-elements") -> int:
    """:func:`check_cell_cost` of a :class:`cellfea.job.CellJob`, the message led by ``where``.

    For every command that builds cell jobs from a file (``samm run``'s ``[[cells]]``
    tables): call it for each job before the first FEA.
    """
    try:
        return check_cell_cost(job.mesh.h_hinge, job.mesh.h_max, max_elements, flag)
    except InputError as exc:
        raise InputError(f"{where}.mesh: {exc}") from exc


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the system has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no affinity (macOS, Windows)
        return max(1, os.cpu_count() or 1)


def cap_workers(n: int, flag: str = "--workers") -> int:
    """``n`` worker processes, at most :func:`available_cores` (a note on the log when capped).

    More processes than cores only share the cores (each cell FEA runs single-threaded)
    and multiply the memory. Raises :class:`InputError` for ``n < 1``.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise InputError(f"{flag}: need an integer >= 1, got {n!r}")
    cores = available_cores()
    if n > cores:
        logger.warning("%s %d: capped at %d, the cores this process may use (more processes "
                       "would only share them)", flag, n, cores)
        return cores
    return n


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """While inside, SIGTERM raises ``KeyboardInterrupt`` in the main thread (as Ctrl-C)."""
    def _handler(signum: int, frame: Any) -> None:
        raise SignalInterrupt(signal.Signals(signum).name)

    try:
        old = signal.signal(signal.SIGTERM, _handler)
    except ValueError:  # not the main thread: leave the signal alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _log_path(args: argparse.Namespace) -> Path:
    out = getattr(args, "out", None)
    if isinstance(out, Path) and out.is_dir() and os.access(out, os.W_OK):
        return out / "error.log"
    fd, name = tempfile.mkstemp(prefix="samm-error-", suffix=".log")
    os.close(fd)
    return Path(name)


def _report_internal(args: argparse.Namespace, exc: BaseException) -> int:
    text = traceback.format_exc()
    try:
        path = _log_path(args)
        path.write_text(f"samm {getattr(args, 'command', '')}: internal error\n{text}")
        where = f"the traceback is in {path}"
    except OSError:  # pragma: no cover - nowhere to write
        where = "no log file could be written"
    logger.error("internal error (a bug in samm, please report it): %s: %s; %s",
                 type(exc).__name__, exc, where)
    return EXIT_INTERNAL


def command(run: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """Wrap a command's ``run(args)`` in the error boundary (see the module docstring).

    Before ``run``: ``args.out`` and ``args.cache`` (when set) are checked and created
    (:func:`check_out_dir`) and must hold no symbolic link (:func:`check_no_links`). Then
    expected failures give one line and status 2, interrupts status 130 (the line says
    what was kept), anything else status 3 with the traceback in a log file.
    """
    @functools.wraps(run)
    def guarded(args: argparse.Namespace) -> int:
        try:
            with sigterm_as_interrupt():
                for attr in ("out", "cache"):
                    p = getattr(args, attr, None)
                    if isinstance(p, Path):
                        check_out_dir(p, f"--{attr}")
                        check_no_links(p, f"--{attr}")
                return int(run(args))
        except KeyboardInterrupt as exc:
            logger.error("interrupted: %s", _kept(args, exc))
            return EXIT_INTERRUPTED
        except MemoryError:
            logger.error("out of memory: the problem is too large for this machine (coarsen "
                         "the mesh or lower the limits)")
            return EXIT_INPUT
        except (ValueError, OSError) as exc:  # bad input found late; the message names it
            logger.error("%s", _one_line(exc))
            return EXIT_INPUT
        except ArithmeticError as exc:  # overflow, division by an underflowed zero
            logger.error("arithmetic error (%s: %s): an input value is far out of scale "
                         "(e.g. 1e-308 m or 1e308 Pa); use values in physical units",
                         type(exc).__name__, exc)
            return EXIT_INPUT
        except Exception as exc:
            return _report_internal(args, exc)

    return guarded


def _kept(args: argparse.Namespace, exc: KeyboardInterrupt) -> str:
    """What an interrupted command kept: its own message, else :data:`INTERRUPT_KEPT`."""
    from continuum.simulate import SimulationInterrupted  # the simulation says what it kept

    said = type(exc) is KeyboardInterrupt or isinstance(exc, SimulationInterrupted)
    if isinstance(exc, Interrupted) or (said and str(exc)):
        return _one_line(exc)  # the command (or the simulation) says what it wrote
    name = str(getattr(args, "command", "") or "")
    return INTERRUPT_KEPT.get(name, "results finished before the interrupt are kept")


def _one_line(exc: BaseException) -> str:
    """The message of ``exc`` (with its file for an ``OSError``) on one line."""
    if isinstance(exc, OSError) and exc.filename is not None:
        msg = f"{exc.filename}: {exc.strerror or exc}"
    else:
        msg = str(exc) or type(exc).__name__
    if isinstance(exc, UnicodeDecodeError):
        msg = f"a file is not UTF-8 text: {exc}"
    return " ".join(msg.split())
