"""One console trial with LSL streams around it, run inside a loopback-only network namespace
(by tests/test_lsl.py through :func:`tests.lsl_support.run_isolated`; every process here is
born inside it).

``python -m tests.lsl_scenario ROOT`` starts a controller and a console with ``--lsl-out`` and
``--lsl-record "type='EMG'"``, a synthetic 8-channel EMG outlet at 2 kHz, a 4-channel one
(``Doomed``, 200 Hz) that is killed mid-trial and comes back, then comes back once more with 2
channels (a changed shape), a 64 x 1 kHz one (``Wide``, over the bound); an inlet on
the console's marker stream and one on its state stream read all along. A practice trial is
driven over viser's WebSocket (again, up to three times, when a safety hold the loaded machine
caused ended it). ROOT/result.json gets what the inlets received and the outlets'
clocks; the test reads it with the trial's file.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

import tests.console_support as support
from data.study.ledger import Ledger
from server.lsl_out import load_pylsl
from tests.console_support import RawViserClient, Stack, wait_until, write_short_protocol
from tests.lsl_support import lsl_to_unix, spawn_outlet, start_outlet, wait_outlet

SUBJECT = "sub-42"
#: Practice trials tried until one completes (a loaded machine may delay the console's
#: heartbeat enough for the controller to hold the arm).
ATTEMPTS = 3
PROTOCOL = "lsl_line"


def _pull(pylsl: object, pred: str, out: dict, key: str, quit: threading.Event) -> None:
    res = pylsl.resolve_bypred(pred, timeout=30.0)  # type: ignore[attr-defined]
    if not res:
        out[key + "_error"] = f"no stream for {pred}"
        return
    inlet = pylsl.StreamInlet(res[0])  # type: ignore[attr-defined]
    out[key + "_xml"] = inlet.info(timeout=10.0).as_xml()
    rows: list = []
    stamps: list = []
    while not quit.is_set():
        s, t = inlet.pull_chunk(timeout=0.2)
        rows += s
        stamps += t
    out[key] = rows
    out[key + "_ts"] = stamps
    out[key + "_tc"] = inlet.time_correction(timeout=5.0)


def _lsl_tab(client: RawViserClient) -> dict:
    """The LSL tab as the client has it: the table's HTML and every switch's value."""
    out: dict = {"switches": {}}
    for el in client.elements().values():
        if el["type"] == "GuiHtmlMessage" and "<th" in str(el["props"].get("content", "")):
            out["table"] = el["props"]["content"]
        if el["type"] == "GuiCheckboxMessage":
            out["switches"][el["props"].get("label")] = el["value"]
    return out


def _latest(data: Path) -> Any:
    with Ledger(data) as led:
        trials = [t for t in led.trials(SUBJECT) if t.mcap_path]
        return max(trials, key=lambda t: t.trial_id) if trials else None


def _trial(root: Path, client: RawViserClient, result: dict, procs: list, attempt: int) -> str:
    """One practice trial; Doomed dies and comes back twice during it. Its status."""
    data = root / "data"
    tag = f"-{attempt}" if attempt else ""
    doomed, result["outlets"]["Doomed" + tag] = start_outlet(
        "Doomed", "EMG", 4, 200.0, root / f"d{tag}.json"
    )
    # Both comebacks wait, started, for their go file (a quick return).
    back = spawn_outlet("Doomed", "EMG", 4, 200.0, root / f"d2{tag}.json", root / f"go2{tag}")
    shifted = spawn_outlet("Doomed", "EMG", 2, 200.0, root / f"d3{tag}.json", root / f"go3{tag}")
    procs += [doomed, back, shifted]
    time.sleep(2.0)  # found and read before the trial
    before = _latest(data)
    practice = client.find("Run practice trial")
    wait_until(lambda: not client.elements()[practice]["props"].get("disabled"), 90)
    client.click(practice)
    wait_until(lambda: _latest(data) is not None and _latest(data) != before, 60)
    time.sleep(3.0)
    doomed.kill()  # mid-trial: the stream vanishes
    doomed.wait()
    time.sleep(1.0)
    (root / f"go2{tag}").touch()  # it comes back
    result["outlets"]["Doomed-2" + tag] = wait_outlet(back, root / f"d2{tag}.json")
    time.sleep(2.5)
    back.kill()
    back.wait()
    time.sleep(0.5)
    (root / f"go3{tag}").touch()  # it comes back with 2 channels
    wait_outlet(shifted, root / f"d3{tag}.json")
    wait_until(lambda: _latest(data).status in ("complete", "aborted", "interrupted"), 90)
    shifted.kill()
    shifted.wait()
    return str(_latest(data).status)


def main(root: Path) -> None:
    pylsl = load_pylsl()
    data = root / "data"
    write_short_protocol(
        data, name=PROTOCOL, period=2.5, cycles=", ".join(["assist", "resist"] * 3)
    )
    result: dict = {"outlets": {}, "lsl_to_unix": lsl_to_unix(pylsl.local_clock)}
    procs = []
    emg, result["outlets"]["EMG-test"] = start_outlet("EMG-test", "EMG", 8, 2000.0, root / "e.json")
    wide, _ = start_outlet("Wide", "EMG", 64, 1000.0, root / "w.json")
    procs += [emg, wide]
    # This test is about LSL, not the console watchdog: its heartbeat may be silent for up to
    # 1 s (not 150 ms) before the controller holds the arm, as the extra outlet processes on a
    # shared 2-core machine delay it (bench/lsl.py measures the recorder's own load).
    safety = root / "safety.yaml"
    safety.write_text("console_timeout: 1.0\n")
    start_controller = support.start_controller
    support.start_controller = lambda *a, **k: start_controller(*a, "--safety", str(safety), **k)
    stack = Stack(root, console_args=("--lsl-out", "--lsl-record", "type='EMG'"))
    quit = threading.Event()
    rig = stack.rig
    readers = [
        threading.Thread(
            target=_pull, args=(pylsl, f"name='phri-markers-{rig}'", result, "markers", quit)
        ),
        threading.Thread(
            target=_pull, args=(pylsl, f"name='phri-state-{rig}'", result, "state", quit)
        ),
    ]
    for r in readers:
        r.start()
    client = RawViserClient(stack.ws_url(stack.port))
    try:
        client.set(client.find("New subject ID"), SUBJECT)
        client.click(client.find("Create subject"))
        with Ledger(data) as led:
            wait_until(lambda: SUBJECT in led.subjects(), 30)
        client.set(client.find("Protocol"), PROTOCOL)
        time.sleep(0.5)
        client.click(client.find("Plan session"))
        with Ledger(data) as led:
            wait_until(lambda: led.sessions(SUBJECT), 30)
        time.sleep(3.0)  # the streams are found and their readers open before the trial
        result["attempts"] = []
        for attempt in range(ATTEMPTS):
            status = _trial(root, client, result, procs, attempt)
            result["attempts"].append(status)
            if status == "complete":
                break
            # A safety hold the loaded machine caused (the console's heartbeat late): again.
            client.click(client.find("Release safety hold"))
            time.sleep(2.0)
        time.sleep(1.0)  # the last markers reach the inlet
        # The dashboard's LSL tab: the table, then EMG-test switched off there.
        result["lsl_tab"] = _lsl_tab(client)
        client.set(client.find("EMG-test", "GuiCheckboxMessage"), False)
        time.sleep(2.5)
        result["lsl_tab_off"] = _lsl_tab(client)
    finally:
        quit.set()
        for r in readers:
            r.join(10)
        client.close()
        result["console_rc"], result["controller_rc"] = stack.close()
        for p in procs:
            p.kill()
            p.wait()
        (root / "result.json").write_text(json.dumps(result))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
