"""Commands sent back to back reach the controller's loop in the order sent, built off the loop
thread, and leave the loop consistent: the reference and the virtual subject follow the protocol
that ends up loaded, whatever the order of protocol and subject changes."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import zenoh

from controller.kinematics import Kinematics
from controller.loop import ControlLoop
from controller.mujoco_plant import MujocoPlant
from controller.node import ControllerNode
from controller.safety import SafetyLimits, SafetyMonitor
from controller.strategies import make_strategy
from controller.subject import VirtualSubject, load_subjects
from data.config import LoopConfig, ProtocolConfig, SubjectParams, strategy_config
from data.wire.commands import CommandReply
from data.wire.keys import Keys, ZenohSettings
from data.wire.records import decode
from protocols.loader import load_protocol
from tests.helpers_zenoh import free_ports, unique_rig
from tests.protocol_support import jaco2_protocol

SUBJECTS = Path(__file__).resolve().parents[1] / "protocols" / "subjects" / "virtual_subjects.yaml"


KIN = Kinematics.jaco2()
LINE = jaco2_protocol("straight_line")


class Factory:
    """VirtualSubject, noting the thread that builds each one."""

    def __init__(self) -> None:
        self.threads: list[str] = []

    def __call__(self, params: SubjectParams, protocol: ProtocolConfig) -> VirtualSubject:
        self.threads.append(threading.current_thread().name)
        return VirtualSubject(params, protocol)


@contextmanager
def node_and_client(factory: Factory) -> Iterator[tuple[ControllerNode, zenoh.Session, Keys]]:
    """A running node (FLA, straight line, console watchdog off) and a client on loopback."""
    (port,) = free_ports(1)
    keys = Keys(unique_rig("cmds"))
    config = LoopConfig()
    loop = ControlLoop(MujocoPlant(), KIN, make_strategy(strategy_config("fla")), LINE, config)
    loop.reset()
    safety = SafetyMonitor(
        SafetyLimits(console_watchdog=False), KIN.q_lower, KIN.q_upper, LINE.workspace, config.dt
    )
    server = zenoh.open(ZenohSettings.for_role("controller", port).apply(zenoh.Config()))
    client = zenoh.open(ZenohSettings.for_role("console", port).apply(zenoh.Config()))
    node = ControllerNode(
        server,
        keys,
        loop,
        plant_kind="mujoco",
        safety=safety,
        subjects=load_subjects(SUBJECTS),
        subject_factory=factory,
    )
    try:
        node.start()
        yield node, client, keys
    finally:
        node.close()
        client.close()
        server.close()


def send_all(client: zenoh.Session, keys: Keys, sent: list[tuple[str, dict]]) -> list[CommandReply]:
    """Send every command before reading any reply; the replies in the order sent."""
    handlers = [
        client.get(keys.cmd(name), payload=json.dumps(body), timeout=60) for name, body in sent
    ]
    replies = []
    for (name, _), handler in zip(sent, handlers, strict=True):
        reply = next(iter(handler))
        sample = reply.ok if reply.ok is not None else reply.err
        replies.append(decode(CommandReply, sample.payload.to_bytes(), name))
    return replies


def test_back_to_back_commands_run_in_order_on_prepared_objects() -> None:
    pnf = load_protocol("pnf_d2")
    sent = [
        ("force_source", {"kind": "subject", "subject": "V02"}),
        ("load_protocol", {"protocol": pnf.model_dump(mode="json")}),
        ("configure", {"strategy": "fva"}),
        ("force_source", {"kind": "subject", "subject": "V03"}),
        ("force_source", {"kind": "subject", "subject": "nobody"}),
    ]
    factory = Factory()
    with node_and_client(factory) as (node, client, keys):
        replies = send_all(client, keys, sent)
        loop = node.loop
    # Every subject was built off the loop thread, each for the protocol it would meet.
    assert factory.threads and all(t.startswith("phri-prepare") for t in factory.threads), (
        factory.threads
    )
    assert [r.ok for r in replies] == [True, True, True, True, False], replies
    assert "unknown subject 'nobody'" in replies[-1].error
    # Each reply's status shows the state after its own command, in the order sent.
    assert [r.status.force_source for r in replies[:4]] == ["subject:V02"] * 3 + ["subject:V03"]
    assert [r.status.protocol for r in replies] == ["straight_line"] + ["pnf_d2"] * 4
    assert [r.status.strategy for r in replies] == ["fla", "fla", "fva", "fva", "fva"]
    # The loop ends consistent: the reference and the subject follow the protocol loaded.
    assert loop.protocol is not LINE and loop.protocol.name == "pnf_d2"
    assert loop.reference.protocol is loop.protocol
    subject = loop.force_source
    assert isinstance(subject, VirtualSubject)
    assert subject.params.name == "V03" and subject.protocol is loop.protocol


def test_a_stop_refuses_a_start_sent_before_it_that_is_still_being_prepared() -> None:
    """configure MPVA (its solver takes a while to build), start, stop, without waiting: the
    start, queued behind the build, must not run after the stop."""
    sent = [("configure", {"strategy": "mpva"}), ("start", {}), ("stop", {})]
    with node_and_client(Factory()) as (node, client, keys):
        replies = send_all(client, keys, sent)
        time.sleep(0.2)
        state = node.loop.trial_state
    configure, start, stop = replies
    assert stop.ok and state != "running", (stop, state)
    # A stop cancels every command still pending when it arrives, the configure included.
    assert configure.ok or "configure refused: a stop arrived after it" in configure.error
    # Either the stop came first and refused the start, or the start ran and the stop ended it.
    if start.ok:
        assert "trial stopped" in stop.message, stop
    else:
        assert "start refused: a stop arrived after it" in start.error, start


def test_hold_puts_the_arm_in_the_safety_hold_in_or_out_of_a_trial_and_reports_it() -> None:
    """A person's STOP (hold): held whether or not a trial runs, reported as an operator_stop
    safety event with the delay from the click; a start is refused until the release."""
    from data.wire.events import SafetyEvent

    events: list[SafetyEvent] = []
    with node_and_client(Factory()) as (node, client, keys):
        sub = client.declare_subscriber(
            keys.safety_events,
            lambda s: events.append(decode(SafetyEvent, s.payload.to_bytes(), "safety")),
        )
        try:
            clicked = time.time_ns()
            (idle_hold,) = send_all(
                client, keys, [("hold", {"source": "subject", "clicked_ns": clicked})]
            )
            assert idle_hold.ok and idle_hold.status.trial_state == "holding", idle_hold
            assert "STOP pressed on the subject" in idle_hold.status.hold_reason
            start, release, start2 = send_all(
                client, keys, [("start", {}), ("release", {}), ("start", {})]
            )
            assert not start.ok and "safety hold is active" in start.error
            assert release.ok and start2.ok and start2.status.trial_state == "running"
            (running_hold,) = send_all(client, keys, [("hold", {"source": "dashboard"})])
            assert running_hold.ok and running_hold.status.trial_state == "holding"
            assert "trial was running" in running_hold.message
            (bad,) = send_all(client, keys, [("hold", {"source": "hallway"})])
            assert not bad.ok and "source" in bad.error
            deadline = time.monotonic() + 5
            while len([e for e in events if e.kind == "operator_stop"]) < 2:
                assert time.monotonic() < deadline, events
                time.sleep(0.02)
        finally:
            sub.undeclare()
    stops = [e for e in events if e.kind == "operator_stop"]
    assert [e.holding for e in stops] == [True, True]
    assert "subject" in stops[0].reason and "dashboard" in stops[1].reason
    assert stops[0].value is not None and 0 <= stops[0].value < 1.0
    assert stops[1].value is None
