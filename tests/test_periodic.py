"""The Ticker's deadline accounting (its window of jitters and durations, their statistics)
and the Sender's hand-over of payloads to a thread of its own."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from controller.periodic import Sender, Ticker


def _run(ticker: Ticker, jitters: list[float], durations: list[float]) -> None:
    """Account ticks with the given jitters and durations, without waiting for them."""
    for j, d in zip(jitters, durations, strict=True):
        ticker.jitter = j
        ticker._jitters.append(j)
        ticker._durations.append(d)
        ticker.ticks += 1


@pytest.mark.parametrize("n", [1, 2, 7, 50, 51, 137])
def test_stats_are_numpys_percentiles_over_the_last_window(n: int) -> None:
    rng = np.random.default_rng(n)
    jitters = (rng.exponential(size=n) * 1e-4).tolist()
    durations = (rng.exponential(size=n) * 2e-3).tolist()
    ticker = Ticker(0.01, window=50)
    _run(ticker, jitters, durations)
    j, d = np.array(jitters[-50:]), np.array(durations[-50:])
    np.testing.assert_array_equal(ticker.jitters, j)
    np.testing.assert_array_equal(ticker.durations, d)
    s = ticker.stats()
    assert s.window == len(d) and s.ticks == n
    assert s.jitter_p50 == pytest.approx(np.percentile(j, 50), rel=1e-12)
    assert s.jitter_p99 == pytest.approx(np.percentile(j, 99), rel=1e-12)
    assert s.jitter_max == j.max()
    assert s.duration_p50 == pytest.approx(np.percentile(d, 50), rel=1e-12)
    assert s.duration_p99 == pytest.approx(np.percentile(d, 99), rel=1e-12)


def test_stats_before_any_tick() -> None:
    s = Ticker(0.01).stats()
    assert (s.window, s.ticks, s.jitter_p99, s.duration_p50) == (0, 0, 0.0, 0.0)
    assert Ticker(0.01).durations.size == 0


def test_ticks_are_timed_at_their_deadlines() -> None:
    ticker = Ticker(0.002, window=10)
    for _ in range(15):
        ticker.done(ticker.wait())
    assert ticker.ticks == 15 and len(ticker.durations) == 10
    assert np.all(ticker.durations >= 0) and np.all(ticker.jitters >= 0)
    assert ticker.stats().window == 10


class _Publisher:
    """Records the payloads put on it; raises on the payload b'fail'."""

    def __init__(self) -> None:
        self.payloads: list[bytes] = []

    def put(self, payload: bytes) -> None:
        if payload == b"fail":
            raise RuntimeError("session closed")
        self.payloads.append(payload)


def test_sender_puts_everything_in_order_and_flushes_on_close() -> None:
    a, b = _Publisher(), _Publisher()
    sender = Sender("test-send")
    sender.start(Ticker(0.002))
    for i in range(50):
        assert sender.put(a if i % 3 else b, str(i).encode())
    sender.close()
    assert a.payloads == [str(i).encode() for i in range(50) if i % 3]
    assert b.payloads == [str(i).encode() for i in range(0, 50, 3)]
    Sender("never-started").close()  # nothing to end


def test_sender_drops_beyond_its_limit_and_reraises_a_failed_put() -> None:
    pub = _Publisher()
    sender = Sender("test-send", limit=5)  # not started: nothing drains the queue
    results = [sender.put(pub, b"x") for _ in range(8)]
    assert results == [True] * 5 + [False] * 3 and sender.dropped == 3
    sender.start(Ticker(0.002))
    sender.close()
    assert pub.payloads == [b"x"] * 5

    failing = Sender("test-send")
    failing.start(Ticker(0.002))
    failing.put(pub, b"fail")
    deadline = time.monotonic() + 5
    while failing._error is None and time.monotonic() < deadline:
        time.sleep(0.001)
    with pytest.raises(RuntimeError, match="session closed"):
        failing.put(pub, b"next")
    assert failing.put(pub, b"after")  # raised once, then the puts go on
    failing.close()
    assert pub.payloads[-1] == b"after"


def test_a_snapshot_reports_the_window_when_it_was_taken() -> None:
    ticker = Ticker(0.01, window=20)
    _run(ticker, [1e-5] * 20, [1e-3] * 20)
    later = ticker.snapshot()
    _run(ticker, [9e-5] * 20, [9e-3] * 20)  # the window is overwritten before the call
    s = later()
    assert (s.ticks, s.duration_p50, s.jitter_max) == (20, 1e-3, 1e-5)
    assert ticker.stats().duration_p50 == 9e-3


def test_sender_calls_a_callable_payload_on_its_thread() -> None:
    pub, threads = _Publisher(), []

    def make() -> bytes:
        threads.append(threading.current_thread().name)
        return b"made"

    sender = Sender("test-send")
    sender.start(Ticker(0.002))
    sender.put(pub, make)
    sender.close()
    assert pub.payloads == [b"made"] and threads == ["test-send"]


def test_sender_puts_half_a_period_after_the_tickers_deadlines() -> None:
    ticker = Ticker(0.02)
    times: list[float] = []

    class Clock:
        def put(self, payload: bytes) -> None:
            times.append(time.perf_counter())

    sender = Sender("test-send")
    sender.start(ticker)
    for _ in range(5):
        sender.put(Clock(), b"t")
        time.sleep(0.02)
    sender.close()
    assert len(times) == 5
    # Each put lies half a period (10 ms) after a deadline: ticker.next plus whole periods.
    phases = [((t - ticker.next) / 0.02) % 1.0 for t in times]
    assert all(0.5 <= p < 0.95 for p in phases), phases  # a late wake-up is not early


def test_flush_puts_what_waits_first_in_the_callers_thread():
    """An event put after a flush follows every frame handed over before it, even though the
    sender's own round is half a period away."""
    sent: list[tuple[str, bytes]] = []

    class Publisher:
        def __init__(self, name: str) -> None:
            self.name = name

        def put(self, payload: bytes) -> None:
            sent.append((self.name, payload))

    frames, events = Publisher("frame"), Publisher("event")
    sender = Sender("test-flush")
    sender.start(Ticker(1.0))  # a round once a second: nothing is put by the thread meanwhile
    try:
        assert sender.put(frames, b"1")
        assert sender.put(frames, lambda: b"2")
        sender.flush()
        events.put(b"done")
        assert sent == [("frame", b"1"), ("frame", b"2"), ("event", b"done")]
    finally:
        sender.close()
