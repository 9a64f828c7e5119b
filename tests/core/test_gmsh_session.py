"""core.gmsh_session: gmsh is finalised and the signal handlers are as they were."""

from __future__ import annotations

import signal

import pytest

from core.gmsh_session import gmsh_session

gmsh = pytest.importorskip("gmsh")
pytestmark = pytest.mark.gmsh


def _handler(signum, frame):  # pragma: no cover - never called
    raise AssertionError("not to be called")


@pytest.mark.parametrize("interruptible", [True, False])
def test_the_handlers_installed_before_are_restored(interruptible):
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        signal.signal(signal.SIGINT, _handler)
        signal.signal(signal.SIGTERM, _handler)
        with gmsh_session(readConfigFiles=False, interruptible=interruptible) as g:
            assert g.isInitialized()
            g.model.add("probe")
        assert not gmsh.isInitialized()
        assert signal.getsignal(signal.SIGINT) is _handler
        assert signal.getsignal(signal.SIGTERM) is _handler
    finally:
        for sig, h in before.items():
            signal.signal(sig, h)


def test_python_default_sigint_handler_survives_a_session():
    # the handler that turns Ctrl-C into KeyboardInterrupt (so a command exits with 130)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with gmsh_session(readConfigFiles=False):
        pass
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def _nested_then_fail() -> None:
    with gmsh_session(readConfigFiles=False):
        with gmsh_session() as inner:
            assert inner.isInitialized()
        assert gmsh.isInitialized(), "the inner session leaves the outer one's gmsh"
        raise ValueError("inside")


def test_restored_on_error_and_nested_sessions_share_one_gmsh():
    with pytest.raises(ValueError, match="inside"):
        _nested_then_fail()
    assert not gmsh.isInitialized()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
