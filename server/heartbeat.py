"""The console's heartbeat to the controller, beaten from a small process of its own.

The controller holds the arm when the console's heartbeat is silent for `console_timeout`
(150 ms): that is how it sees a cut cable long before the Zenoh lease ends. Beaten from a
thread of the console, the heartbeat shares the console's GIL with viser, the plots and the
recorder, and on a loaded machine (ten dashboard tabs rendering in software on two cores,
bench/load.py) it was held up 130-460 ms even at real-time priority: the controller then
stopped trials for nothing. So a child process beats, with its own Zenoh session and its own
interpreter, as long as the console feeds it: the console writes a byte to the child's stdin
every HEARTBEAT_PERIOD, and the child keeps beating while the last byte is at most
`stall_limit` (1 s) old. A cut link still stops the beats at once (the child's link is cut
too); a console that dies closes the pipe and the child stops at once; a console stalled for
longer than `stall_limit` is taken as lost.

Run as ``python -m server.heartbeat SETTINGS_JSON KEY PERIOD STALL_LIMIT PRIORITY`` by
:class:`HeartbeatProcess`, never by hand.
"""

from __future__ import annotations

import logging
import os
import re
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from data.wire.keys import HEARTBEAT_PERIOD, ZenohSettings

log = logging.getLogger("phri.console.heartbeat")

#: How long the console may stall (its feeding thread silent) before the child stops beating [s].
STALL_LIMIT = 1.0

#: SCHED_RR priority of the heartbeat where permitted (below the controller's threads, 5 and
#: 10, when both run on one machine). It sleeps between puts: it costs others nothing.
HEARTBEAT_PRIORITY = 4

#: Zenoh's own runtime threads (a put leaves through them).
_ZENOH_THREAD = re.compile(r"^(net|tx|rx|acc|app)-\d+$")


def realtime_thread(priority: int) -> bool:
    """Give the calling thread, and Zenoh's runtime threads of this process, SCHED_RR
    `priority` (Linux, root or CAP_SYS_NICE); False where refused (normal priority then)."""
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(priority))  # 0: this thread
    except (AttributeError, OSError):
        return False
    try:
        tids = os.listdir("/proc/self/task")
    except OSError:
        return True
    for tid in tids:
        try:
            name = Path(f"/proc/self/task/{tid}/comm").read_text().strip()
            if _ZENOH_THREAD.match(name) and os.sched_getscheduler(int(tid)) == os.SCHED_OTHER:
                os.sched_setscheduler(int(tid), os.SCHED_RR, os.sched_param(priority))
        except (OSError, ValueError):
            continue
    return True


def child_settings(settings: ZenohSettings) -> ZenohSettings | None:
    """The heartbeat process's session: the console's, connecting only (a second listener on
    the console's endpoints would clash). None where that cannot reach the controller: a
    console that only listens, or whose session comes from a Zenoh config file."""
    if not settings.connect or settings.config_file is not None:
        return None
    return settings.model_copy(update={"listen": []})


class HeartbeatProcess:
    """Starts the heartbeat child and feeds it from a thread of the console."""

    def __init__(
        self,
        settings: ZenohSettings,
        key: str,
        period: float = HEARTBEAT_PERIOD,
        stall_limit: float = STALL_LIMIT,
        priority: int = HEARTBEAT_PRIORITY,
    ) -> None:
        self.settings = settings
        self.key = key
        self.period = period
        self.stall_limit = stall_limit
        self.priority = priority
        self._proc: subprocess.Popen | None = None
        self._quit = threading.Event()
        self._feeder: threading.Thread | None = None

    def start(self) -> None:
        """Start the child (it beats within about a second) and the feeding thread."""
        args = [
            sys.executable,
            "-m",
            "server.heartbeat",
            self.settings.model_dump_json(),
            self.key,
            repr(self.period),
            repr(self.stall_limit),
            str(self.priority),
        ]
        root = str(Path(__file__).resolve().parents[1])  # this checkout, whatever the cwd
        path = os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))
        env = {**os.environ, "PYTHONPATH": path}
        self._proc = subprocess.Popen(args, stdin=subprocess.PIPE, env=env, bufsize=0)
        self._feeder = threading.Thread(target=self._feed, name="phri-heartbeat-feed", daemon=True)
        self._feeder.start()

    @property
    def alive(self) -> bool:
        """Whether the child runs."""
        return self._proc is not None and self._proc.poll() is None

    def _feed(self) -> None:
        assert self._proc is not None and self._proc.stdin is not None
        pipe = self._proc.stdin
        while not self._quit.wait(self.period):
            try:
                pipe.write(b".")
            except (BrokenPipeError, ValueError, OSError):
                if not self._quit.is_set():
                    log.error(
                        "the heartbeat process ended (exit code %s): the controller will hold "
                        "a running trial as if the console were lost",
                        self._proc.poll(),
                    )
                return

    def close(self, timeout: float = 5.0) -> None:
        """Stop feeding; the child ends when its pipe closes."""
        self._quit.set()
        if self._feeder is not None:
            self._feeder.join(timeout)
        proc = self._proc
        if proc is None:
            return
        try:
            if proc.stdin is not None:
                proc.stdin.close()
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout)
        except OSError:
            pass


def _die_with_parent() -> None:
    """Linux: SIGKILL this process when the console's process dies (belt and braces: the
    closed pipe ends it too)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def beat(
    settings: ZenohSettings, key: str, period: float, stall_limit: float, priority: int
) -> int:
    """The child's loop: put on `key` every `period` [s] while stdin was fed within
    `stall_limit` [s]; return at end of input (the console closed the pipe or died)."""
    import zenoh

    from data.wire.session import open_session

    session = open_session(settings)
    try:
        pub = session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.DROP, express=True
        )
        realtime_thread(priority)
        stdin = sys.stdin.buffer.raw if hasattr(sys.stdin.buffer, "raw") else sys.stdin.buffer
        fed = time.monotonic()
        next_beat = fed
        while True:
            now = time.monotonic()
            ready, _, _ = select.select([stdin], [], [], max(0.0, next_beat - now))
            if ready:
                if not os.read(stdin.fileno(), 4096):
                    return 0  # the pipe closed: the console is gone or closing
                fed = time.monotonic()
            now = time.monotonic()
            if now >= next_beat:
                if now - fed <= stall_limit:
                    pub.put(b"")
                next_beat += period
                if next_beat < now:  # behind (a stall of this process): beat on from now
                    next_beat = now + period
    finally:
        session.close()


def main(argv: list[str]) -> int:
    """Entry point of the child process (see the module docstring)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C is the console's to handle
    _die_with_parent()
    settings_json, key, period, stall_limit, priority = argv
    settings = ZenohSettings.model_validate_json(settings_json)
    return beat(settings, key, float(period), float(stall_limit), int(priority))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
