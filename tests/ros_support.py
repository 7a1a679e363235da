"""Support for the ROS driver tests: a Zenoh router standing in for rmw_zenohd, a real ROS 1
master from Debian's archive, both on loopback, and the full chain (controller, driver, simulated
arm) running one short trial per strategy through the controller's commands."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from data.analysis.metrics import trial_metrics
from data.config import ProtocolConfig
from data.wire.keys import Keys
from protocols.loader import load_protocol
from tests.console_support import (
    RawViserClient,
    read_closed_trial,
    start_process,
    stop_process,
    wait_until,
)
from tests.helpers_zenoh import (
    ROOT,
    Collector,
    Proc,
    call,
    controller_args,
    free_ports,
    open_client,
    phri_args,
    unique_rig,
    wait_alive,
)

STRATEGIES = ("fla", "fha", "fva", "mpva")
MESSAGES_DIR = ROOT / "tests" / "ros2_msgs"


def router(port: int) -> zenoh.Session:
    """A Zenoh session in router mode on tcp/127.0.0.1:port (multicast scouting off): what
    `ros2 run rmw_zenoh_cpp rmw_zenohd` is to a ROS 2 graph."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", f'["tcp/127.0.0.1:{port}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def ros1_env(master_port: int) -> dict[str, str]:
    """The environment of a ROS 1 process on a loopback master."""
    env = dict(os.environ)
    env.update(
        ROS_MASTER_URI=f"http://127.0.0.1:{master_port}",
        ROS_IP="127.0.0.1",
        ROS_HOME=str(Path(os.environ.get("TMPDIR", "/tmp")) / f"phri-ros-{master_port}"),
    )
    return env


@contextlib.contextmanager
def rosmaster(log: Path) -> Iterator[int]:
    """Debian's rosmaster on a free loopback port for the with-block; yields the port."""
    exe = shutil.which("rosmaster")
    assert exe, "rosmaster (Debian's python3-rosmaster) is not installed: scripts/setup.sh --test"
    (port,) = free_ports(1)
    with open(log, "wb") as fh:
        proc = subprocess.Popen(
            [exe, "--core", "-p", str(port)],
            env=ros1_env(port),
            stdout=fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        try:
            import xmlrpc.client

            master = xmlrpc.client.ServerProxy(f"http://127.0.0.1:{port}")
            deadline = time.monotonic() + 30
            while True:
                try:
                    master.getSystemState("/phri_test")
                    break
                except OSError:
                    assert proc.poll() is None, log.read_text()
                    assert time.monotonic() < deadline, "rosmaster did not come up"
                    time.sleep(0.1)
            yield port
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)


def short_line() -> ProtocolConfig:
    """The shipped straight line, one assist and one resist cycle of 4 s (≈ 9 s a trial)."""
    data = load_protocol("straight_line").model_dump(exclude_unset=True)
    data.update(cycles=["assist", "resist"], period=4.0, settle=1.0)
    return ProtocolConfig.model_validate(data)


def driver_args(middleware: str, rig: str, port: int, *extra: str) -> list[str]:
    """Command line of `phri driver MIDDLEWARE` on a rig and loopback Zenoh port."""
    args = phri_args("driver", rig, port, *extra)
    i = args.index("driver")
    return [*args[: i + 1], middleware, *args[i + 1 :]]


@dataclass
class Chain:
    """A controller (--plant zenoh), a ROS driver and the simulated arm on its middleware."""

    keys: Keys
    port: int
    session: zenoh.Session
    collector: Collector
    controller: Proc
    driver: Proc
    arm: Proc
    tmp: Path
    driver_args: list[str] = field(default_factory=list)
    env: dict[str, str] | None = None


@contextlib.contextmanager
def chain(
    tag: str,
    tmp: Path,
    robot: str,
    driver: list[str],
    arm: list[str],
    env: dict[str, str] | None = None,
) -> Iterator[Chain]:
    """The three processes on a fresh rig and loopback port: `phri controller --plant zenoh
    --robot ROBOT`, `phri driver DRIVER...` and `phri sim-robot ARM...`, up once the controller
    sees the driver's state."""
    (port,) = free_ports(1)
    keys = Keys(unique_rig(tag))
    common = ("--robot", robot)  # real-time where permitted, as `phri demo` runs them
    ctl = Proc(
        controller_args(
            keys.rig,
            port,
            "--plant",
            "zenoh",
            "--no-console-watchdog",
            "--plant-wait",
            "60",
            *common,
        ),
        tmp / "controller.log",
    )
    drv_args = driver_args(driver[0], keys.rig, port, *driver[1:], "--wait", "60", *common)
    drv = Proc(drv_args, tmp / "driver.log", env=env)
    sim = Proc(phri_args("sim-robot", keys.rig, port, *arm, *common), tmp / "arm.log", env=env)
    session = open_client(port)
    collector = Collector(session, keys)
    try:
        wait_alive(session, keys.controller_alive, ctl)
        yield Chain(keys, port, session, collector, ctl, drv, sim, tmp, drv_args, env)
    finally:
        collector.close()
        for p in (ctl, drv, sim):
            p.stop()
        session.close()


def ready(c: Chain, timeout: float = 60) -> None:
    """Wait until the controller has the driver's state; release a hold from a slow start."""
    deadline = time.monotonic() + timeout
    while True:
        status = call(c.session, c.keys, "status").status
        assert status is not None
        if status.plant_ok:
            break
        for p in (c.driver, c.arm):
            assert p.popen.poll() is None, p.output()
        assert time.monotonic() < deadline, c.driver.output() + c.arm.output()
        time.sleep(0.1)
    if status.holding:
        rep = call(c.session, c.keys, "release")
        assert rep.ok, rep.error


#: The protocol the chain's console runs (short_line() under its own name in the data folder).
CHAIN_PROTOCOL = "chain_line"


@contextlib.contextmanager
def console(c: Chain) -> Iterator[tuple[RawViserClient, Path]]:
    """`phri server` on the chain's rig and Zenoh port, its data folder holding the short line
    as `chain_line`, and a raw viser client on its dashboard (the buttons a page would press);
    stopped (exit code 0) on the way out."""
    import yaml

    data = c.tmp / "data"
    folder = data / "protocols"
    folder.mkdir(parents=True, exist_ok=True)
    protocol = short_line().model_copy(update={"name": CHAIN_PROTOCOL})
    (folder / f"{CHAIN_PROTOCOL}.yaml").write_text(
        yaml.safe_dump(protocol.model_dump(mode="json", exclude_none=True), sort_keys=False),
        encoding="utf-8",
    )
    dash, subject = free_ports(2)
    proc = start_process(
        [
            "server",
            "--port",
            str(dash),
            "--subject-port",
            str(subject),
            "--data",
            str(data),
            "--rig",
            c.keys.rig,
            "--zenoh-port",
            str(c.port),
        ],
        c.tmp / "console.log",
        "phri console: dashboard",
    )
    page = None
    try:
        page = RawViserClient(f"ws://127.0.0.1:{dash}")
        yield page, data
    finally:
        if page is not None:
            page.close()
        rc = stop_process(proc)
        assert rc == 0, (c.tmp / "console.log").read_text()[-3000:]


def run_strategies(
    c: Chain, strategies: tuple[str, ...] = STRATEGIES
) -> dict[str, dict[str, float]]:
    """One short straight-line trial per strategy with the virtual subject V02, through the
    console (`phri server`, its buttons pressed as a page presses them: a subject, a session,
    a practice trial per strategy); the Table I metrics of each, from its trial file, which
    also records the rig's time (each frame's plant age and robot-stamp latency) and the
    driver's report."""
    from data.study.ledger import Ledger
    from data.trialfiles.layout import PART_TOPICS

    ready(c)
    out: dict[str, dict[str, float]] = {}
    with console(c) as (page, data):
        page.set(page.find("New subject ID"), "sub-01")
        page.click(page.find("Create subject"))
        with Ledger(data) as ledger:
            wait_until(lambda: "sub-01" in ledger.subjects(), 20)
            page.set(page.find("Protocol"), CHAIN_PROTOCOL)
            time.sleep(0.5)
            page.click(page.find("Plan session"))
            wait_until(lambda: bool(ledger.trials("sub-01")), 20)
            page.set(page.find("Force source"), "virtual subject V02")
            time.sleep(0.5)
            for strategy in strategies:
                page.set(page.find("Practice with"), strategy.upper())
                time.sleep(0.5)
                page.click(page.find("Run practice trial"))

                def ended(s: str = strategy) -> list:
                    return [
                        t
                        for t in ledger.trials("sub-01")
                        if t.practice and t.strategy == s and t.status not in ("planned", "running")
                    ]

                def why(s: str = strategy) -> str:
                    """What the practice trials are and what the processes said last."""
                    trials = [
                        (t.status, t.note) for t in ledger.trials("sub-01") if t.strategy == s
                    ]
                    logs = {
                        name: (c.tmp / f"{name}.log").read_text()[-1500:]
                        for name in ("console", "controller", "driver")
                        if (c.tmp / f"{name}.log").exists()
                    }
                    return f"{s} practice trials {trials}; logs: {logs}"

                deadline = time.monotonic() + 90
                while not ended():
                    assert time.monotonic() < deadline, f"no end within 90 s: {why()}"
                    time.sleep(0.2)

                def done(s: str = strategy) -> list:
                    return [t for t in ended(s) if t.status == "complete"]

                assert done(), f"the practice trial did not complete: {why()}"
                td = read_closed_trial(ledger.mcap_file(done()[0]))
                assert td.trial["virtual_subject"]["name"] == "V02", strategy
                assert td.trial["driver"]["middleware"] in ("ros2", "kinova-ros"), td.trial
                ts = td.timeseries
                ran = ts[ts["trial_state"] == "running"]
                # Each frame recorded the rig's time: how old the controller's sample was and
                # the robot's header stamp to its arrival (the trial file's timing channel).
                timing = [m.data for m in td.channels[PART_TOPICS["timing"]].messages]
                ages = [t["plant_age"] for t in timing]
                assert timing and None not in ages, (strategy, "frames without the sample's age")
                # Never older than the plant watchdog's 150 ms (it would have held the arm).
                assert 0.0 <= min(ages) and max(ages) < 0.15, (strategy, max(ages))
                latency = [t["plant_latency"] for t in timing]
                assert None not in latency, (strategy, "frames without the robot's stamp")
                assert 0.0 <= float(np.median(latency)) < 0.05, (strategy, np.median(latency))
                out[strategy] = trial_metrics(ran)
    return out


def assert_driver_reported(c: Chain, middleware: str) -> None:
    """The controller's status carries the driver's once-a-second report (the dashboard's
    Driver line): its middleware, a state and command stream near the loop's 100 Hz and a
    stamp-to-arrival latency."""
    status = call(c.session, c.keys, "status").status
    assert status is not None and status.driver is not None, "no driver report in the status"
    d = status.driver
    assert d.middleware == middleware, d
    assert 50.0 < d.state_rate_hz < 150.0 and 50.0 < d.command_rate_hz < 150.0, d
    assert d.latency_p50 is not None and 0.0 <= d.latency_p50 < 0.05, d


def assert_table_one_orderings(metrics: dict[str, dict[str, float]]) -> None:
    """What the in-process simulation keeps (tests/test_robots.py): every strategy follows the
    line (the compliant FLA within 0.2 m, as the paper's 0.17 m), FHA tracks better than FLA
    and takes more force."""
    for strategy, m in metrics.items():
        assert m["rmse"] < 0.2, (strategy, m)
    assert metrics["fha"]["rmse"] < metrics["fla"]["rmse"], metrics
    assert metrics["fha"]["force"] > metrics["fla"]["force"], metrics
