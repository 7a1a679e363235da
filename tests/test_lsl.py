"""The Lab Streaming Layer around a real console trial, in a loopback-only network namespace.

One scenario (tests/lsl_scenario.py) runs for the whole module in a namespace of its own, all
its processes born inside it (liblsl's threads keep the namespace of the process that made
them): a real controller and console with ``--lsl-out --lsl-record "type='EMG'"``, a synthetic
8-channel EMG outlet at 2 kHz, a 4-channel stream killed mid-trial that comes back, then comes
back with 2 channels, a 64 x 1 kHz stream over the rate bound, and inlets on the console's
marker and state streams; a practice trial driven over viser's WebSocket. The tests read what
the inlets received and the trial's file.
"""

from __future__ import annotations

import gzip
import json
import re
import subprocess
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from data.study.export import export_subject
from data.study.ledger import Ledger
from data.trialfiles.lsl_channels import lsl_recordings, metadata_name
from data.trialfiles.reader import TrialData, read_trial
from server.lsl_out import PHASE_CODES, STATE_CHANNELS
from tests.lsl_support import need_namespace, run_isolated

pytestmark = pytest.mark.slow

SUBJECT = "sub-42"


class Scenario:
    """What the scenario left: its result.json, the trial's ledger row and file."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.result: dict[str, Any] = json.loads((root / "result.json").read_text())
        with Ledger(root / "data") as led:
            self.trial = max(
                (t for t in led.trials(SUBJECT) if t.mcap_path), key=lambda t: t.trial_id
            )
            self.path = led.mcap_file(self.trial)
        self.td: TrialData = read_trial(self.path, validate=True)
        self.streams = lsl_recordings(self.td.channels, self.td.metadata)
        self.frames_ns = np.array([m.log_time for m in self.td.channels["/frame"].messages])

    def notes(self) -> list[str]:
        return [
            str(m.data["data"].get("message", ""))
            for m in self.td.channels["/console/events"].messages
            if m.data["name"] == "lsl"
        ]


@pytest.fixture(scope="module")
def scenario(tmp_path_factory: pytest.TempPathFactory) -> Scenario:
    need_namespace()
    root = tmp_path_factory.mktemp("lsl")
    log = root / "scenario.log"
    try:
        done = run_isolated(["-m", "tests.lsl_scenario", str(root)], 420, log)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"the LSL scenario hung:\n{log.read_text()[-3000:]}") from None
    logs = "\n".join(
        f"{p.name}: {p.read_text(errors='replace')[-2500:]}"
        for p in (log, root / "console.log")
        if p.exists()
    )
    assert done.returncode == 0, f"the LSL scenario failed ({done.returncode}):\n{logs}"
    return Scenario(root)


def test_emg_at_2khz_recorded_through_a_trial(scenario: Scenario) -> None:
    emg = scenario.streams["EMG-test"]
    sent = scenario.result["outlets"]["EMG-test"]
    assert emg.samples.shape[1] == 8 and emg.decimation == 1
    # Sample i of the outlet has LSL time t0 + i / rate: its Unix time is known exactly.
    index = emg.samples[:, 0].astype(np.int64)
    assert np.all(np.diff(index) == 1), "samples missing or repeated in the file"
    assert np.all(np.diff(emg.timestamps) > 0), "timestamps not monotonic"
    truth = sent["t0"] + index / sent["rate"] + sent["lsl_to_unix"]
    err = np.abs(emg.t_unix - truth)
    assert err.max() < 1e-3, f"mapped to the recording clock within {err.max() * 1e3:.3f} ms"
    # Every sample sent while the trial ran (its first to its last frame) is in the file.
    t0, t1 = scenario.frames_ns[0] / 1e9, scenario.frames_ns[-1] / 1e9
    first, last = ((np.array([t0, t1]) - sent["lsl_to_unix"] - sent["t0"]) * sent["rate"]).round()
    expected = last - first + 1
    got = int(np.count_nonzero((emg.t_unix >= t0) & (emg.t_unix <= t1)))
    assert abs(got - expected) <= 0.005 * expected, f"{got} samples recorded of {expected} sent"
    desc = scenario.td.metadata[metadata_name("EMG-test")]
    assert desc["channel_count"] == 8 and desc["nominal_srate"] == 2000.0
    assert desc["labels"][:2] == ["index", "ch1"] and desc["units"][1] == "microvolts"
    assert "<name>EMG-test</name>" in desc["xml"]


def test_marker_stream_has_every_phase_of_the_trial_in_order(scenario: Scenario) -> None:
    every = [json.loads(row[0]) for row in scenario.result["markers"]]
    # The last trial's (the scenario runs another when a hold its load caused ended one).
    last = max(i for i, m in enumerate(every) if m["event"] == "trial_start")
    markers = every[last:]
    events = [m["event"] for m in markers]
    assert events[0] == "trial_start" and events.count("trial_end") == 1, events
    start = markers[0]
    assert (start["subject"], start["session"], start["run"]) == (SUBJECT, "ses-01", 1)
    assert start["strategy"] == scenario.trial.strategy
    (end,) = [m for m in markers if m["event"] == "trial_end"]
    assert end["status"] == scenario.trial.status == "complete"
    phases = [m["phase"] for m in markers if m["event"] == "phase"]
    recorded = [m.data["phase"] for m in scenario.td.channels["/controller/events/phase"].messages]
    assert phases == recorded
    assert phases[:7] == ["settle", *["assist", "resist"] * 3], phases
    # The phase markers carry the controller's tick times: in order, within the trial.
    stamps = np.array(scenario.result["markers_ts"][last:])[[e == "phase" for e in events]]
    unix = stamps + scenario.result["markers_tc"] + scenario.result["lsl_to_unix"]
    assert np.all(np.diff(stamps) > 0)
    assert (
        scenario.frames_ns[0] / 1e9 - 0.05 <= unix[0]
        and unix[-1] <= scenario.frames_ns[-1] / 1e9 + 0.05
    )


def test_state_stream_is_stamped_with_the_tick_times(scenario: Scenario) -> None:
    xml = scenario.result["state_xml"]
    labels = re.findall(r"<label>([^<]*)</label>", xml)
    assert labels == [c[0] for c in STATE_CHANNELS]
    assert "<unit>rad</unit>" in xml and "<unit>N/m</unit>" in xml
    rows = np.array(scenario.result["state"])
    stamps = np.array(scenario.result["state_ts"]) + scenario.result["state_tc"]
    unix = stamps + scenario.result["lsl_to_unix"]
    t_col = [c[0] for c in STATE_CHANNELS].index("trial_time")
    phase_col = [c[0] for c in STATE_CHANNELS].index("phase_code")
    by_t = {round(float(r["t"]), 4): int(r["t_ns"]) for _, r in scenario.td.timeseries.iterrows()}
    t0, t1 = scenario.frames_ns[0] / 1e9 - 0.1, scenario.frames_ns[-1] / 1e9 + 0.1
    running = [
        i for i, r in enumerate(rows) if round(float(r[t_col]), 4) in by_t and t0 <= unix[i] <= t1
    ]
    assert len(running) > 0.9 * len(by_t), "the trial's ticks are on the state stream"
    err = np.array([abs(unix[i] - by_t[round(float(rows[i][t_col]), 4)] / 1e9) for i in running])
    assert np.percentile(err, 99) < 1e-3, f"p99 {np.percentile(err, 99) * 1e3:.3f} ms"
    assert PHASE_CODES["assist"] in set(rows[running, phase_col].astype(int))


def test_a_stream_killed_mid_trial_is_noted_and_picked_up_again(scenario: Scenario) -> None:
    notes = scenario.notes()
    assert any(re.search(r"LSL stream Doomed was lost.*the trial goes on", n) for n in notes)
    assert any("LSL stream Doomed is back" in n for n in notes), notes
    assert scenario.trial.status == "complete"
    assert any(
        "LSL stream Doomed refused: it had 4 float32 channels and now has 2 float32" in n
        for n in notes
    ), notes
    doomed = scenario.streams["Doomed"]
    assert doomed.samples.shape[1] == 4
    # Samples of both outlets: the first one's up to its death, the second one's after.
    tag = f"-{len(scenario.result['attempts']) - 1}" if len(scenario.result["attempts"]) > 1 else ""
    first = scenario.result["outlets"]["Doomed" + tag]
    second = scenario.result["outlets"]["Doomed-2" + tag]
    born2 = second["t0"] + second["lsl_to_unix"]
    assert np.any(doomed.t_unix < born2) and np.any(doomed.t_unix >= born2)
    assert first["t0"] < second["t0"]


def test_a_stream_over_the_rate_bound_is_refused(scenario: Scenario) -> None:
    log = (scenario.root / "console.log").read_text()
    assert "LSL stream Wide refused: 64 channels x 1000 Hz = 64000 values/s" in log
    assert "Wide" not in scenario.streams


def test_the_archive_holds_the_samples(scenario: Scenario, tmp_path: Path) -> None:
    out = tmp_path / "sub.zip"
    export_subject(scenario.root / "data", SUBJECT, out, progress=None)
    emg = scenario.streams["EMG-test"]
    with zipfile.ZipFile(out) as zf:
        suffix = f"{scenario.trial.stem}_recording-EMGtest_physio.tsv.gz"
        (tsv,) = [n for n in zf.namelist() if n.endswith(suffix)]
        sidecar = json.loads(zf.read(tsv.replace(".tsv.gz", ".json")))
        rows = gzip.decompress(zf.read(tsv)).decode().splitlines()
    assert sidecar["SamplingFrequency"] == 2000.0
    assert sidecar["Columns"] == ["time", "index", *(f"ch{i}" for i in range(1, 8))]
    assert len(rows) == len(emg.samples)
    table = np.array([[float(v) for v in r.split("\t")] for r in rows])
    np.testing.assert_array_equal(table[:, 1:], emg.samples.astype(np.float64))
    assert sidecar["StartTime"] == pytest.approx(table[0, 0])


def test_the_dashboard_lists_the_streams_with_a_switch_each(scenario: Scenario) -> None:
    tab = scenario.result["lsl_tab"]
    rows = dict(re.findall(r"<tr><td[^>]*>([^<]+)</td>(.*?)(?=<tr>|</table>)", tab["table"]))
    assert "recording" in rows["EMG-test"] and "8 float32 @ 2000 Hz" in rows["EMG-test"]
    rate = re.search(r">(\d+)/s<", rows["EMG-test"])
    assert rate is not None and 1800 <= int(rate.group(1)) <= 2200, rows["EMG-test"]
    assert "refused" in rows["Wide"]
    assert "64000 values/s is over the bound" in tab["table"]
    assert tab["switches"]["EMG-test"] is True  # the query matched it
    # Switched off on the dashboard: no longer recorded.
    off = scenario.result["lsl_tab_off"]
    rows_off = dict(re.findall(r"<tr><td[^>]*>([^<]+)</td>(.*?)(?=<tr>|</table>)", off["table"]))
    assert "recording" not in rows_off["EMG-test"] and "found" in rows_off["EMG-test"]
