"""Every live-session implementation provides the whole SessionHandle interface, with its signatures."""

from __future__ import annotations

import inspect

import pytest

from server.live.contract import SessionHandle, SessionInput
from server.live.input import InputChannel
from server.live.session import LiveSession
from server.live.snapshot import IDLE, SessionSnapshot
from server.live.remote import RemoteInput
from server.live.worker import SessionProcess

try:  # the cluster extra: a handle on a session in a Ray actor (needs no cluster to be built)
    from server.cluster.sessions import RaySession
except ImportError:  # pragma: no cover - the dev environment has it
    RaySession = None

IMPLEMENTATIONS = [LiveSession, SessionProcess] + ([RaySession] if RaySession is not None else [])
INPUTS = [InputChannel, lambda: RemoteInput(SessionProcess("contract"), 0.1)]
INPUT_IDS = ["InputChannel", "RemoteInput"]
if RaySession is not None:  # the Ray handle's input channel is a RemoteInput too
    INPUTS.append(lambda: RaySession("contract").input)
    INPUT_IDS.append("RaySession.input")


def _members(protocol: type) -> dict[str, object]:
    names = {name for name in vars(protocol) if not name.startswith("_")} | set(protocol.__annotations__)
    return {name: inspect.getattr_static(protocol, name, None) for name in sorted(names)}


def _parameters(function) -> list[str]:
    return [p.name for p in inspect.signature(function).parameters.values()]


@pytest.mark.parametrize("implementation", IMPLEMENTATIONS, ids=lambda c: c.__name__)
def test_a_session_implements_every_member_of_the_handle(implementation):
    instance = implementation("contract", stream=False)
    for name, member in _members(SessionHandle).items():
        assert hasattr(instance, name), f"{implementation.__name__} lacks {name!r}"
        if inspect.isfunction(member):
            implemented = getattr(implementation, name)
            assert _parameters(implemented) == _parameters(member), f"{implementation.__name__}.{name}"
    assert isinstance(instance, SessionHandle)
    assert isinstance(instance.input, SessionInput)
    assert isinstance(instance.snapshot(), SessionSnapshot)


@pytest.mark.parametrize("make", INPUTS, ids=INPUT_IDS)
def test_an_input_implements_every_member_of_the_session_input(make):
    instance = make()
    kind = type(instance)
    for name, member in _members(SessionInput).items():
        assert hasattr(instance, name), f"{kind.__name__} lacks {name!r}"
        if inspect.isfunction(member):
            assert _parameters(getattr(kind, name)) == _parameters(member), f"{kind.__name__}.{name}"


def test_the_idle_snapshot_keeps_its_wire_form():
    assert IDLE.to_json() == {"state": "idle"}
    assert SessionSnapshot(state="idle", connected=False).to_json() == {"state": "idle", "connected": False}


@pytest.mark.parametrize("implementation", IMPLEMENTATIONS, ids=lambda c: c.__name__)
def test_input_to_a_stopped_session_goes_nowhere_without_an_error(implementation):
    """A finished participant's session is stopped while their page may still send input."""
    from server.live.input import Command

    instance = implementation("contract", stream=False)  # never started: what a stopped one looks like
    instance.input.submit(Command(axes=(0.5, 0.0)), received_at=1.0)
    assert instance.input.sample(now=1.05).axes[0] == 0.5
