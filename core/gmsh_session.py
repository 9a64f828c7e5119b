"""A gmsh session that leaves the process's signal handlers as it found them.

``gmsh.initialize`` replaces the handler of SIGINT (with ``interruptible = True``, its
default, by ``SIG_DFL``) and the C++ library installs its own SIGTERM handler behind
Python's back (``signal.getsignal`` still reports the Python handler, but SIGTERM then
kills the process with status 143); ``gmsh.finalize`` restores neither. After one mesh,
Ctrl-C or SIGTERM would no longer raise ``KeyboardInterrupt`` (and the commands' exit
status 130, and the partial results they write, would be lost).

:func:`gmsh_session` records the SIGINT and SIGTERM handlers before it initialises gmsh
and reinstalls them, unconditionally, after ``gmsh.finalize``. Inside the session gmsh's
own handling stands, on purpose: SIGTERM (and SIGINT with ``interruptible = True``) during
a gmsh call ends the process at once (killed by the signal: a shell reports 143, or 130),
since a Python handler would run only once the call returns, and a large mesh could then
not be stopped for minutes. With ``interruptible = False`` Python's SIGINT handler stays
and raises once the gmsh call returns. Outside a session (the solves, where the partial
results are) the commands' handlers raise at once.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any

__all__ = ["gmsh_session"]

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def gmsh_session(**initialize: Any) -> Iterator[Any]:
    """Initialise gmsh, yield the ``gmsh`` module, finalise it and restore the handlers.

    Parameters
    ----------
    **initialize
        Keyword arguments of ``gmsh.initialize`` (``readConfigFiles``, ``interruptible``).

    If gmsh is already initialised (the caller holds a session), the module is yielded
    as it is: nothing is initialised, finalised or restored here. Handlers are restored
    from the main thread only (the only one that may set them; gmsh, too, sets them
    only there).
    """
    import gmsh

    if gmsh.isInitialized():
        yield gmsh
        return
    before = {sig: signal.getsignal(sig) for sig in _SIGNALS}
    gmsh.initialize(**initialize)
    try:
        yield gmsh
    finally:
        gmsh.finalize()
        _restore(before)


def _restore(handlers: dict[signal.Signals, Any]) -> None:
    """Reinstall ``handlers`` (from the main thread only, the one that may set them).

    Unconditionally: a handler gmsh's C++ library installed is invisible to
    :func:`signal.getsignal`, so comparing with it would skip the restore.
    """
    if threading.current_thread() is not threading.main_thread():
        return
    for sig, handler in handlers.items():
        if handler is not None:  # None: installed outside Python, nothing to restore
            signal.signal(sig, handler)
