"""The rig check (server/rig_check.py, ui/rig_check_panel.py): state frames of a real in-process
loop on the MuJoCo arm, nobody touching or a push, judged item by item; the tab on a real viser
server shows the result and the trial metadata gets it."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import viser

from controller.arms import load_robot
from controller.force import ForceSource
from controller.loop import ControlLoop
from controller.strategies import make_strategy
from data.config import LoopConfig, StrategyConfig
from data.dry_run import DryRunResult
from data.payload import PayloadFit
from data.wire.events import LoopStats, Status
from data.wire.frames import StateFrame, frame_from_tick
from protocols.loader import load_protocol
from server.rig_check import RigCheckService, check_rig, dry_run_item, filter_traces
from tests.helpers_zenoh import free_ports

FIT = PayloadFit(
    mass=0.35,
    com=(0.0, 0.0, 0.16),
    force_bias=(0.0, 0.0, 0.0),
    torque_bias=(0.0, 0.0, 0.0),
    residual_force=0.01,
    residual_torque=0.001,
    orientations=8,
)

DRY_RUN = DryRunResult(
    protocol="straight_line",
    completed=True,
    duration=33.0,
    speed_scale=0.4,
    max_speed=0.05,
    max_error=0.002,
    max_force=0.3,
    min_joint_margin=0.8,
    closest_joint=6,
)


class Push(ForceSource):
    """A hand pushing the handle along y with a slow sway (a person, not a rig at rest)."""

    name = "push"

    def force(self, t: float, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        self.k = getattr(self, "k", 0) + 1
        return np.array([0.0, 3.0 + 2.0 * np.sin(self.k * 0.05), 0.0])


def idle_frames(
    push: bool, noise: float = 0.05, cutoff_hz: float | None = None
) -> list[StateFrame]:
    """Two seconds of state frames of the idle loop after its tare (its F/T filter at
    `cutoff_hz`)."""
    arm = load_robot("jaco2")
    kin = arm.kinematics()
    plant = arm.plant(ft_noise_std=noise, seed=3)
    protocol = arm.placement(kin).place(load_protocol("straight_line"))
    loop = ControlLoop(
        plant,
        kin,
        make_strategy(StrategyConfig(name="fla"), realtime=False),
        protocol,
        LoopConfig(ft_cutoff_hz=cutoff_hz),
        draw_links=False,
    )
    loop.reset()
    for _ in range(40):  # the tare collects its samples
        loop.tick()
        plant.step(loop.dt)
    frames = []
    hand = Push() if push else None
    for i in range(200):
        rec = loop.tick()
        if hand is not None:  # a hand on the handle: its push reaches the sensor (the loop
            plant.apply_human_force(hand.force(loop.t, rec.p, np.zeros(3)))  # applies none)
        plant.step(loop.dt)
        frames.append(frame_from_tick(rec, t_ns=i * 10_000_000, seq=i + 1, trial_state="idle"))
    return frames


def status(**changes: Any) -> Status:
    stats = LoopStats(
        rate_hz=100.0,
        ticks=1000,
        overruns=0,
        missed=0,
        jitter_p50=0.0,
        jitter_p99=0.0,
        jitter_max=0.0,
        duration_p50=0.001,
        duration_p99=0.002,
        window=1000,
    )
    fields: dict[str, Any] = {
        "t_ns": 1,
        "rig": "sim",
        "trial_state": "idle",
        "t": 0.0,
        "holding": False,
        "strategy": "fla",
        "protocol": "straight_line",
        "force_source": "none",
        "plant": "zenoh",
        "plant_ok": True,
        "console_present": True,
        "console_watchdog": True,
        "loop": stats,
        "payload": FIT,
        "dry_run": DRY_RUN,
    }
    return Status.model_validate({**fields, **changes})


@pytest.fixture(scope="module")
def at_rest() -> list[StateFrame]:
    return idle_frames(push=False)


def verdicts(items: list) -> dict[str, bool]:
    return {i.name: i.passed for i in items}


def test_a_rig_at_rest_passes_every_item(at_rest: list[StateFrame]) -> None:
    items = check_rig(at_rest, status())
    assert all(i.passed for i in items), items
    by_name = {i.name: i for i in items}
    assert by_name["state stream"].value == "100.0 Hz"
    assert "N std" in by_name["F/T noise floor"].value and by_name["F/T noise floor"].limit


def test_a_push_fails_the_noise_floor_and_the_tare() -> None:
    v = verdicts(check_rig(idle_frames(push=True), status()))
    assert not v["tare"] and not v["F/T noise floor"]
    assert v["state stream"] and v["payload identified"]


def test_status_items_fail_with_their_reason(at_rest: list[StateFrame]) -> None:
    v = verdicts(check_rig(at_rest, status(payload=None, plant_ok=False, protocol="")))
    assert not v["payload identified"] and not v["F/T and joint states arriving"]
    assert not v["protocol placed and reachable"]
    v = verdicts(check_rig(at_rest, status(holding=True, trial_state="holding")))
    assert not v["no safety hold"]
    v = verdicts(check_rig(at_rest[::2], status()))  # every other frame lost: 50 Hz
    assert not v["state stream"]
    v = verdicts(check_rig(at_rest, None))  # no controller status at all
    assert not v["F/T and joint states arriving"] and not v["no safety hold"]


def test_the_filter_item_and_plot_show_the_noise_before_and_after_the_filter(
    at_rest: list[StateFrame],
) -> None:
    """Off, "before" and "after" are the same signal (the raw reading turned into the base
    frame is the tared force but for a constant); at 5 Hz the force the controller uses is
    several times quieter than the raw one; a filter slower than the limit fails."""
    t, before, after, _ = filter_traces(at_rest)
    assert t[-1] == 0.0 and t[0] == pytest.approx(-1.99)
    np.testing.assert_allclose(after, before, atol=1e-9)
    filtered = idle_frames(push=False, cutoff_hz=5.0)
    _, before, after, _ = filter_traces(filtered)
    assert after.std() < 0.5 * before.std(), (before.std(), after.std())
    five = status(ft_cutoff_hz=5.0, ft_filter="5 Hz Butterworth", ft_filter_delay=0.045)
    (item,) = [i for i in check_rig(filtered, five) if i.name == "F/T filter"]
    assert item.passed and item.value.startswith("5 Hz Butterworth: ") and "->" in item.value
    slow = status(ft_cutoff_hz=2.0, ft_filter="2 Hz Butterworth", ft_filter_delay=0.11)
    (item,) = [i for i in check_rig(filtered, slow) if i.name == "F/T filter"]
    assert not item.passed and item.limit == "delay <= 50 ms"


def test_the_dry_run_item_holds_the_run_to_its_limits() -> None:
    assert dry_run_item(status()).passed
    assert "2.0 mm from the path, joint 6 0.800 rad" in dry_run_item(status()).value
    missing = dry_run_item(status(dry_run=None))
    assert not missing.passed and missing.value == "not run for straight_line"
    other = dry_run_item(status(protocol="pnf_d2"))  # run for another protocol than loaded
    assert not other.passed and other.value == "not run for pnf_d2"
    near = DRY_RUN.model_copy(update={"min_joint_margin": 0.015})
    assert not dry_run_item(status(dry_run=near)).passed
    astray = DRY_RUN.model_copy(update={"max_error": 0.0117})
    assert not dry_run_item(status(dry_run=astray)).passed
    touched = DRY_RUN.model_copy(update={"completed": False, "reason": "12.0 N on the handle"})
    item = dry_run_item(status(dry_run=touched))
    assert not item.passed and item.value == "stopped: 12.0 N on the handle"


def test_a_frozen_sensor_fails_the_repeat_item(at_rest: list[StateFrame]) -> None:
    held = [
        f.model_copy(update={"wrench": at_rest[i - i % 2].wrench}) for i, f in enumerate(at_rest)
    ]
    v = verdicts(check_rig(held, status()))
    assert not v["F/T samples repeated"]
    constant = [f.model_copy(update={"wrench": at_rest[0].wrench}) for f in at_rest]
    (item,) = [i for i in check_rig(constant, status()) if i.name == "F/T samples repeated"]
    assert not item.passed and "constant" in item.value


def test_the_tab_shows_the_result_and_the_trials_get_it(at_rest: list[StateFrame]) -> None:
    (port,) = free_ports(1)
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    try:
        tabs = server.gui.add_tab_group()
        metadata: dict[str, Any] = {"console": {"data_dir": "x"}}
        service = RigCheckService(server.gui, tabs, lambda: status(payload=None), metadata)
        assert "Not run yet" in service.panel._table.content
        for f in at_rest:
            service.append(f)
        items = service.run()
        assert not all(i.passed for i in items)  # no payload fit
        html = service.panel._table.content
        assert "Rig check FAILED" in html and "not identified (identify_payload)" in html
        rec = metadata["rig_check"]
        assert rec["passed"] is False and len(rec["items"]) == len(items)
        assert {"name", "passed", "value", "limit"} <= set(rec["items"][0])
    finally:
        server.stop()


def test_the_check_is_kept_with_the_session_and_offered_when_one_has_none(
    at_rest: list[StateFrame], tmp_path
) -> None:
    """With a real ledger and viser server: a check run with no session open is stored for the
    next session opened; a session without one is offered it (every dashboard told) and its
    trials carry none; a session's own check goes with its trials."""
    from data.study.ledger import Ledger
    from server.rig_check import RigCheckSessions
    from server.trial_state import ManagerSnapshot

    (port,) = free_ports(1)
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    with Ledger(tmp_path / "data") as ledger:
        ledger.add_subject("sub-01")
        ledger.plan_trials("sub-01", "ses-01", "line", ["fla"])
        ledger.plan_trials("sub-01", "ses-02", "line", ["fla"])
        snap = {"now": ManagerSnapshot()}
        told: list[tuple[str, str]] = []

        def open_session(session: str | None) -> None:  # as the trial manager's listener sees it
            snap["now"] = ManagerSnapshot(subject="sub-01" if session else None, session=session)
            service.on_snapshot(snap["now"])

        try:
            tabs = server.gui.add_tab_group()
            metadata: dict[str, Any] = {}
            sessions = RigCheckSessions(ledger, lambda: snap["now"], lambda *t: told.append(t))
            service = RigCheckService(server.gui, tabs, lambda: status(), metadata, sessions)
            for f in at_rest:
                service.append(f)
            # No session open: kept for the next one opened, and stored there when it opens.
            items = service.run()
            assert "recorded for the next session opened" in service.panel._session.content
            open_session("ses-01")
            (kept,) = ledger.rig_checks("sub-01", "ses-01")
            assert kept.passed == all(i.passed for i in items) and told == []
            assert [i["name"] for i in kept.result["items"]] == [i.name for i in items]
            assert metadata["rig_check"] == kept.result
            # Another session without one: offered on every dashboard; its trials carry none.
            open_session("ses-02")
            assert len(told) == 1 and told[0][0] == "Rig check"
            assert "sub-01 ses-02 has no rig check yet" in told[0][1]
            assert "Rig check tab" in told[0][1] and "rig_check" not in metadata
            assert "no rig check yet" in service.panel._session.content
            # Run for it now: stored with ses-02 at once.
            service.run()
            assert len(ledger.rig_checks("sub-01", "ses-02")) == 1
            assert "recorded for sub-01 ses-02" in service.panel._session.content
            # Back to the first: its own check goes with its trials; nothing offered.
            open_session(None)
            open_session("ses-01")
            assert metadata["rig_check"] == kept.result and len(told) == 1
        finally:
            server.stop()
