"""``ros.signals.StopSignals``: the one SIGINT/SIGTERM path of the nodes, the supervisor and ``echo``."""

from __future__ import annotations

import signal
import threading

import pytest

from wheelrail_monitor.ros.signals import STOP_SIGNALS, StopSignals, interrupt


def _deliver(sig: signal.Signals) -> None:
    """Send ``sig`` to this (main) thread; its Python handler runs at the loop's next check."""
    signal.pthread_kill(threading.get_ident(), sig)
    for _ in range(100):  # the eval loop runs pending handlers at a backward jump
        pass


def test_first_signal_sets_the_event_a_second_interrupts_then_handlers_are_restored() -> None:
    before = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    with StopSignals() as stop:
        assert not stop.requested
        _deliver(signal.SIGTERM)
        assert stop.requested and stop.signum == signal.SIGTERM
        with pytest.raises(KeyboardInterrupt, match="SIGINT"):
            _deliver(signal.SIGINT)
        assert stop.signum == signal.SIGTERM  # the first one
    assert {s: signal.getsignal(s) for s in STOP_SIGNALS} == before


def test_on_signal_is_told_whether_the_signal_is_repeated() -> None:
    seen: list[tuple[int, bool]] = []
    with StopSignals(lambda s, r: seen.append((s, r)), signals=(signal.SIGUSR1,)) as stop:
        _deliver(signal.SIGUSR1)
        _deliver(signal.SIGUSR1)
        assert stop.requested
    assert seen == [(signal.SIGUSR1, False), (signal.SIGUSR1, True)]


def test_interrupt_raises_at_the_first_signal_and_overrides_an_ignored_sigint() -> None:
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)  # a background job of a shell
    try:
        with StopSignals(interrupt), pytest.raises(KeyboardInterrupt, match="SIGINT"):
            _deliver(signal.SIGINT)
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, old)


def test_off_the_main_thread_nothing_is_installed() -> None:
    before = signal.getsignal(signal.SIGTERM)
    out: dict[str, object] = {}

    def work() -> None:
        s = StopSignals()
        out["installed"] = s.install()
        out["handler"] = signal.getsignal(signal.SIGTERM)
        s.request()
        out["requested"] = s.requested
        s.restore()

    t = threading.Thread(target=work)
    t.start()
    t.join()
    assert out == {"installed": False, "handler": before, "requested": True}


def test_ignore_after_leaves_the_signals_ignored() -> None:
    before = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    try:
        with StopSignals(ignore_after=True) as stop:
            _deliver(signal.SIGINT)
            assert stop.requested
        assert all(signal.getsignal(s) == signal.SIG_IGN for s in STOP_SIGNALS)
        _deliver(signal.SIGTERM)  # ignored: nothing happens
    finally:
        for s, h in before.items():
            signal.signal(s, h)


def test_once_closing_a_repeated_signal_does_not_interrupt() -> None:
    """A node being destroyed (run_node) gets the supervisor's SIGTERM after its SIGINT: noted, no KeyboardInterrupt."""
    with StopSignals() as stop:
        _deliver(signal.SIGINT)
        stop.closing()
        _deliver(signal.SIGTERM)
        _deliver(signal.SIGINT)
        assert stop.requested and stop.signum == signal.SIGINT


def test_a_signal_during_the_handler_is_only_noted() -> None:
    """A second signal that lands inside the first handler (in Event.set(), holding its lock) used
    to deadlock the recorder; it now returns at once."""
    calls: list[bool] = []

    def on_signal(signum: int, repeated: bool) -> None:
        calls.append(repeated)
        stop._handle(signal.SIGTERM, None)  # what a second delivery at this moment does

    with StopSignals(on_signal) as stop:
        _deliver(signal.SIGTERM)
    assert calls == [False] and stop.requested


class _BrokenByTheSignal:
    """What ``EventsExecutor.spin_once`` raises when the signal's ``KeyboardInterrupt`` lands in
    the Python part of a message conversion (pybind11's own words)."""

    def spin_once(self, timeout_sec: float | None = None) -> None:
        raise TypeError("Unable to convert call argument '0' of type 'object' to Python object")


def test_run_takes_a_spin_broken_after_a_stop_signal_for_that_signal() -> None:
    from wheelrail_monitor.app.run.graph import SignalAwareExecutor
    from wheelrail_monitor.app.run.plan import interrupted_by
    from wheelrail_monitor.ros.supervisor import Graph

    graph = Graph([], domain_id=0)
    ex = SignalAwareExecutor(_BrokenByTheSignal(), graph)
    with pytest.raises(TypeError, match="Unable to convert"):  # no signal: the error as it is
        ex.spin_once(timeout_sec=0.0)
    graph.start()  # installs the graph's handlers (no nodes: nothing starts)
    try:
        with pytest.raises(KeyboardInterrupt, match="SIGTERM"):
            _deliver(signal.SIGTERM)
        assert graph.signal_received is signal.SIGTERM
        with pytest.raises(KeyboardInterrupt, match="received SIGTERM") as got:
            ex.spin_once(timeout_sec=0.0)
        assert interrupted_by(got.value) is signal.SIGTERM
        assert isinstance(got.value.__cause__, TypeError)
    finally:
        graph.stop()
