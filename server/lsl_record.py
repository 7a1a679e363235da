"""Recording the lab's LSL streams (EMG, EEG, motion capture, ...) with every trial.

``phri server --lsl-record QUERY`` (repeatable; an LSL predicate such as ``type='EMG'``) makes
the console look for matching streams all the time; the dashboard lists every stream found,
each with a "record with trials" switch (on for the streams a query matches). Each stream
recorded has its own reader thread: it pulls chunks (about every 0.1 s) and, while a trial's
recorder is attached, writes them on ``/lsl/<stream name>`` with their LSL timestamps and the
offsets to the recording clock (:mod:`data.trialfiles.lsl_channels`), and the stream's
description as a metadata record. Nothing here ever waits on the trial recorder (its
``write`` only queues).

Faults: a stream that vanishes is noted (a console event in the trial's file and a message on
the dashboard) and the trial goes on; when a stream of that name comes back it is picked up.
A stream over ``max_values_per_s`` (channels x nominal rate; default 20 000 values/s) is
refused; one whose measured rate goes over it is decimated (one sample in k kept, noted in
every chunk). A stream that comes back with another channel count or format than it first had
is refused and named.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

from data.trialfiles.lsl_channels import (
    CHUNK_SCHEMA,
    SCHEMA_NAME,
    finite_row,
    metadata_name,
    stream_topic,
)
from data.trialfiles.writer import TrialRecorder
from ui.lsl_panel import StreamStatus

from .lsl_out import ClockMap, load_pylsl

log = logging.getLogger("phri.console.lsl")

#: Default bound [values/s] on one stream (channels x samples per second).
MAX_VALUES_PER_S = 20_000.0
_PULL = 0.1  # [s] one chunk per pull
_TC_EVERY = 2.0  # [s] between time-correction reads


def _describe(info: Any) -> dict[str, Any]:
    """A stream's description for its metadata record (labels and units from XDF's
    ``desc/channels`` when the stream gives them)."""
    labels, units = [], []
    ch = info.desc().child("channels").child("channel")
    while not ch.empty():
        labels.append(ch.child_value("label"))
        units.append(ch.child_value("unit"))
        ch = ch.next_sibling()
    return {
        "name": info.name(),
        "type": info.type(),
        "channel_count": info.channel_count(),
        "nominal_srate": info.nominal_srate(),
        "channel_format": _FORMATS.get(info.channel_format(), str(info.channel_format())),
        "source_id": info.source_id(),
        "hostname": info.hostname(),
        "uid": info.uid(),
        "created_at": info.created_at(),
        "labels": labels,
        "units": units,
        "xml": info.as_xml(),
    }


_FORMATS = {1: "float32", 2: "double64", 3: "string", 4: "int32", 5: "int16", 6: "int8", 7: "int64"}


class _Reader:
    """One stream's reader thread (ends when the stream is lost or the recorder stops)."""

    def __init__(self, owner: LslRecorder, info: Any, status: StreamStatus) -> None:
        self.owner = owner
        self.info = info
        self.uid = info.uid()
        self.name = status.name
        self.status = status
        self.index = owner._next_index.get(self.name, 0)
        self.thread = threading.Thread(target=self._run, name=f"lsl:{self.name}", daemon=True)
        self.stop = threading.Event()
        self.description: dict[str, Any] = {}
        self.last_unix = 0.0  # [s] Unix time of the last sample pulled

    def _run(self) -> None:
        pylsl = self.owner.pylsl
        try:
            inlet = pylsl.StreamInlet(self.info, max_buflen=30, recover=False)
            inlet.open_stream(timeout=5.0)
            self.description = _describe(inlet.info(timeout=5.0))
            tc = inlet.time_correction(timeout=5.0)
        except Exception as exc:  # liblsl: timeout or lost while opening
            self.owner._ended(self, f"LSL stream {self.name} could not be opened: {exc}")
            return
        self.owner._started(self)
        nominal = self.status.nominal_rate
        # (last timestamp of a chunk, samples so far): the rate from the samples' own clock,
        # so the backlog an outlet sends to a new inlet does not look like a fast stream.
        window: deque[tuple[float, int]] = deque()
        count = 0
        rate = 0.0
        last_ts: float | None = None
        next_tc = time.monotonic() + _TC_EVERY
        drops = 0
        decimation = 1
        try:
            while not self.stop.is_set():
                samples, stamps = inlet.pull_chunk(timeout=_PULL, max_samples=1 << 16)
                now = time.monotonic()
                if now >= next_tc:
                    tc = inlet.time_correction(timeout=1.0)
                    next_tc = now + _TC_EVERY
                n = len(stamps)
                if n == 0:
                    continue
                count += n
                window.append((stamps[-1], count))
                while len(window) > 2 and stamps[-1] - window[1][0] >= 1.0:
                    window.popleft()
                spans = stamps[-1] - window[0][0] >= 1.0
                if len(window) > 1 and stamps[-1] > window[0][0]:
                    rate = (count - window[0][1]) / (stamps[-1] - window[0][0])
                if nominal > 0 and last_ts is not None:
                    gaps = [stamps[0] - last_ts] + [
                        b - a for a, b in zip(stamps, stamps[1:], strict=False)
                    ]
                    drops += sum(round(g * nominal) - 1 for g in gaps if g > 1.5 / nominal)
                last_ts = stamps[-1]
                over = rate * self.status.channels / self.owner.max_values_per_s
                if spans and over > 1.2 and decimation == 1:
                    decimation = math.ceil(over)
                    self.owner._note(
                        f"LSL stream {self.name}: {rate:.0f} samples/s x {self.status.channels} "
                        f"channels is over the bound of {self.owner.max_values_per_s:.0f} "
                        f"values/s: recording one sample in {decimation}",
                        True,
                    )
                first = self.index
                self.index += n
                self.last_unix = stamps[-1] + tc + self.owner.clock.lsl_to_unix()
                if decimation > 1:
                    keep = range((-first) % decimation, n, decimation)
                    samples = [samples[i] for i in keep]
                    stamps = [stamps[i] for i in keep]
                    first += (-first) % decimation
                if stamps and not self.owner._write(self, first, samples, stamps, tc, decimation):
                    drops += len(stamps)
                self.status = replace(
                    self.status,
                    state="recording",
                    rate=rate,
                    samples=self.status.samples + n,
                    drops=drops,
                    decimation=decimation,
                )
        except Exception as exc:  # pylsl's LostError: the outlet went away
            self.owner._ended(self, f"LSL stream {self.name} was lost ({type(exc).__name__})")
            return
        finally:
            self.owner._next_index[self.name] = self.index
        self.owner._ended(self, "")


class LslRecorder:
    """Finds the lab's streams and records the chosen ones into the open trial's file.

    queries: LSL predicates whose streams are recorded by default; max_values_per_s: the bound
    on one stream; on_note(text, error): a message for the experimenter (a stream lost, back,
    refused), called from the recorder's threads.
    """

    def __init__(
        self,
        queries: Sequence[str],
        *,
        max_values_per_s: float = MAX_VALUES_PER_S,
        on_note: Callable[[str, bool], None] | None = None,
    ) -> None:
        if max_values_per_s <= 0:
            raise ValueError(f"max_values_per_s must be > 0, got {max_values_per_s}")
        for q in queries:
            if not q.strip():
                raise ValueError("an LSL query must not be empty (e.g. type='EMG')")
        self.pylsl = load_pylsl()
        self.clock = ClockMap(self.pylsl.local_clock)
        self.queries = tuple(queries)
        self.max_values_per_s = float(max_values_per_s)
        self.on_note = on_note
        self._lock = threading.Lock()
        self._status: dict[str, StreamStatus] = {}
        self._first: dict[str, tuple[int, str]] = {}  # name -> (channels, format) first seen
        self._switch: dict[str, bool] = {}  # the dashboard's choice, by name
        self._readers: dict[str, _Reader] = {}
        self._lost_uids: set[str] = set()
        self._next_index: dict[str, int] = {}
        self._recorder: TrialRecorder | None = None
        self._described: set[str] = set()  # streams described in the attached recorder
        self._quit = threading.Event()
        self._all = self.pylsl.ContinuousResolver(forget_after=3.0)
        self._matching = [self.pylsl.ContinuousResolver(pred=q, forget_after=3.0) for q in queries]
        self._thread = threading.Thread(target=self._supervise, name="lsl-resolve", daemon=True)

    # ------------------------------------------------------------ lifecycle and control

    def start(self) -> None:
        """Start looking for streams."""
        self._thread.start()

    def close(self) -> None:
        """Stop every reader and the search."""
        self._quit.set()
        if self._thread.is_alive():
            self._thread.join(3.0)
        with self._lock:
            readers = list(self._readers.values())
        for r in readers:
            r.stop.set()
        for r in readers:
            r.thread.join(2.0)

    def streams(self) -> list[StreamStatus]:
        """Every stream found so far, by name."""
        with self._lock:
            out = dict(self._status)
            for name, r in self._readers.items():
                out[name] = r.status
            return [replace(out[k], record=self._switch.get(k, False)) for k in sorted(out)]

    def set_recording(self, name: str, on: bool) -> None:
        """The dashboard's switch: record stream `name` with trials or not."""
        with self._lock:
            if name not in self._status and name not in self._readers:
                raise ValueError(f"no LSL stream named {name!r} was found")
            self._switch[name] = on
            reader = self._readers.get(name)
        if reader is not None and not on:
            reader.stop.set()

    def attach(self, recorder: TrialRecorder) -> None:
        """Record into this trial's file from now on (its recorder)."""
        with self._lock:
            self._recorder = recorder
            self._described = set()
            readers = [r for r in self._readers.values() if r.description]
        for r in readers:
            self._describe_in(recorder, r)

    def detach(self, recorder: TrialRecorder, grace: float = 0.5) -> None:
        """Stop recording into this trial's file (it is closing), once every stream has
        delivered its samples up to now (waiting at most `grace` seconds: the samples of the
        trial's last moments are still on their way when it ends)."""
        now = time.time()
        end = time.monotonic() + grace
        while time.monotonic() < end:
            with self._lock:
                late = [r for r in self._readers.values() if r.description and r.last_unix < now]
            if not late:
                break
            time.sleep(0.02)
        with self._lock:
            if self._recorder is recorder:
                self._recorder = None

    # ------------------------------------------------------------ the readers' side

    def _note(self, text: str, error: bool, **data: Any) -> None:
        log.warning(text) if error else log.info(text)
        rec = self._recorder
        if rec is not None:
            rec.console_event("note", "lsl", message=text, **data)
        if self.on_note is not None:
            try:
                self.on_note(text, error)
            except Exception:  # noqa: BLE001 - a faulty callback must not stop a reader
                log.exception("LSL note callback failed")

    def _describe_in(self, rec: TrialRecorder, reader: _Reader) -> None:
        with self._lock:
            if reader.name in self._described or self._recorder is not rec:
                return
            self._described.add(reader.name)
        rec.register_channel(stream_topic(reader.name), SCHEMA_NAME, CHUNK_SCHEMA)
        rec.add_metadata(metadata_name(reader.name), reader.description)

    def _started(self, reader: _Reader) -> None:
        rec = self._recorder
        if rec is not None:
            self._describe_in(rec, reader)
        back = reader.name in self._next_index
        self._note(
            f"LSL stream {reader.name} {'is back' if back else 'found'}: recording it "
            f"({reader.status.channels} ch at {reader.status.nominal_rate:g} Hz)",
            False,
            stream=reader.name,
            state="recording",
        )

    def _ended(self, reader: _Reader, why: str) -> None:
        with self._lock:
            if self._readers.get(reader.name) is reader:
                del self._readers[reader.name]
            self._status[reader.name] = replace(
                reader.status, state="lost" if why else "found", rate=0.0, message=why
            )
            if why:
                self._lost_uids.add(reader.uid)
        if why and not self._quit.is_set():
            self._note(why + "; the trial goes on", True, stream=reader.name, state="lost")

    def _write(
        self,
        reader: _Reader,
        first: int,
        samples: list[Any],
        stamps: list[float],
        tc: float,
        decimation: int,
    ) -> bool:
        rec = self._recorder
        if rec is None:
            return True  # between trials nothing is recorded, and nothing is lost
        if reader.name not in self._described:
            self._describe_in(rec, reader)
        to_unix = self.clock.lsl_to_unix()
        msg = {
            "stream": reader.name,
            "first_index": first,
            "timestamps": list(stamps),
            "samples": [finite_row(s) for s in samples],
            "time_correction": tc,
            "lsl_to_unix": to_unix,
            "decimation": decimation,
        }
        t_ns = int((stamps[0] + tc + to_unix) * 1e9)
        return rec.write(stream_topic(reader.name), msg, t_ns)

    # ------------------------------------------------------------ the search

    def _supervise(self) -> None:
        while not self._quit.wait(0.5):
            try:
                self._scan()
            except Exception:  # noqa: BLE001 - keep looking whatever one scan hit
                log.exception("LSL stream search failed")

    def _scan(self) -> None:
        found = self._all.results()
        matched = {i.uid() for res in self._matching for i in res.results()}
        for info in found:
            name, uid = info.name(), info.uid()
            shape = (info.channel_count(), _FORMATS.get(info.channel_format(), "?"))
            with self._lock:
                if name in self._readers or uid in self._lost_uids:
                    continue
                old = self._status.get(name)
                if name not in self._switch and uid in matched:
                    self._switch[name] = True
                record = self._switch.get(name, False)
                status = StreamStatus(
                    name=name,
                    type=info.type(),
                    channels=shape[0],
                    nominal_rate=info.nominal_srate(),
                    channel_format=shape[1],
                    host=info.hostname(),
                    state="found",
                    record=record,
                    samples=old.samples if old else 0,
                    drops=old.drops if old else 0,
                )
                first = self._first.setdefault(name, shape)
                refusal = ""
                if first != shape:
                    refusal = (
                        f"LSL stream {name} refused: it had {first[0]} {first[1]} channels and "
                        f"now has {shape[0]} {shape[1]}"
                    )
                elif shape[0] * info.nominal_srate() > self.max_values_per_s:
                    refusal = (
                        f"LSL stream {name} refused: {shape[0]} channels x "
                        f"{info.nominal_srate():g} Hz = {shape[0] * info.nominal_srate():.0f} "
                        f"values/s is over the bound of {self.max_values_per_s:.0f}"
                    )
                if refusal:
                    self._lost_uids.add(uid)  # never try this one again
                    self._status[name] = replace(status, state="refused", message=refusal)
                elif record:
                    reader = _Reader(self, info, status)
                    self._readers[name] = reader
                    reader.thread.start()
                    continue
                else:
                    self._status[name] = status
                    continue
            self._note(refusal, True, stream=name, state="refused")
        names = {i.name() for i in found}
        with self._lock:
            for name, st in list(self._status.items()):
                if name not in names and st.state == "found":
                    self._status[name] = replace(st, state="gone", rate=0.0)
