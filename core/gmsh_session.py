"""A gmsh session that leaves the process's signal handlers as it found them.

``gmsh.initialize`` replaces the handler of SIGINT (with ``interruptible = True``, its
default) and ``gmsh.finalize`` does not put it back: after one mesh, Ctrl-C would no
longer raise ``KeyboardInterrupt`` (and the commands' exit status 130 would be lost).
:func:`gmsh_session` records the SIGINT and SIGTERM handlers before it initialises gmsh
and reinstalls them after it finalises it.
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
        if threading.current_thread() is threading.main_thread():
            for sig, handler in before.items():
                if handler is not None and signal.getsignal(sig) is not handler:
                    signal.signal(sig, handler)
