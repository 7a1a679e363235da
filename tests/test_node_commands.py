"""Commands sent back to back reach the controller's loop in the order sent, built off the loop
thread, and leave the loop consistent: the reference and the virtual subject follow the protocol
that ends up loaded, whatever the order of protocol and subject changes."""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

from controller.kinematics import Kinematics
from controller.loop import ControlLoop
from controller.mujoco_plant import MujocoPlant
from controller.node import ControllerNode
from controller.safety import SafetyLimits, SafetyMonitor
from controller.strategies import make_strategy
from controller.subject import VirtualSubject, load_subjects
from data.config import LoopConfig, strategy_config
from data.keys import Keys, ZenohSettings
from data.messages import CommandReply, decode
from protocols.loader import load_protocol
from tests.helpers_zenoh import free_ports, unique_rig

SUBJECTS = Path(__file__).resolve().parents[1] / "protocols" / "subjects" / "virtual_subjects.yaml"


def test_back_to_back_commands_run_in_order_on_prepared_objects() -> None:
    (port,) = free_ports(1)
    keys = Keys(unique_rig("cmds"))
    line, pnf = load_protocol("straight_line"), load_protocol("pnf_d2")
    kin = Kinematics.jaco2()
    config = LoopConfig()
    loop = ControlLoop(MujocoPlant(), kin, make_strategy(strategy_config("fla")), line, config)
    loop.reset()
    safety = SafetyMonitor(
        SafetyLimits(console_watchdog=False), kin.q_lower, kin.q_upper, line.workspace, config.dt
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
        subject_factory=VirtualSubject,
    )
    sent = [
        ("force_source", {"kind": "subject", "subject": "S02"}),
        ("load_protocol", {"protocol": pnf.model_dump(mode="json")}),
        ("configure", {"strategy": "fva"}),
        ("force_source", {"kind": "subject", "subject": "S03"}),
        ("force_source", {"kind": "subject", "subject": "nobody"}),
    ]
    try:
        node.start()
        # Every query leaves before any reply is read.
        handlers = [
            client.get(keys.cmd(name), payload=json.dumps(body), timeout=60) for name, body in sent
        ]
        replies = []
        for (name, _), handler in zip(sent, handlers, strict=True):
            reply = next(iter(handler))
            sample = reply.ok if reply.ok is not None else reply.err
            replies.append(decode(CommandReply, sample.payload.to_bytes(), name))
    finally:
        node.close()
        client.close()
        server.close()
    assert [r.ok for r in replies] == [True, True, True, True, False], replies
    assert "unknown subject 'nobody'" in replies[-1].error
    # Each reply's status shows the state after its own command, in the order sent.
    assert [r.status.force_source for r in replies[:4]] == ["subject:S02"] * 3 + ["subject:S03"]
    assert [r.status.protocol for r in replies] == ["straight_line"] + ["pnf_d2"] * 4
    assert [r.status.strategy for r in replies] == ["fla", "fla", "fva", "fva", "fva"]
    # The loop ends consistent: the reference and the subject follow the protocol loaded.
    assert loop.protocol is not line and loop.protocol.name == "pnf_d2"
    assert loop.reference.protocol is loop.protocol
    subject = loop.force_source
    assert isinstance(subject, VirtualSubject)
    assert subject.params.name == "S03" and subject.protocol is loop.protocol
