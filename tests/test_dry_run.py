"""The dry run of a protocol's path (controller/dry_run.py) on the loop and the MuJoCo arm: it
goes the whole way slowly and leaves the arm at rest at the path start, ready for a trial; a
touch on the way holds the arm where it is; a hold ends it; trials and the payload wait for it."""

from __future__ import annotations

import numpy as np
import pytest

from controller.arms import load_robot
from controller.dry_run import MAX_FORCE, SPEED, PathRehearsal
from controller.loop import ControlLoop
from controller.mujoco_plant import MujocoPlant
from controller.payload import PayloadExcursion
from controller.strategies import make_strategy
from controller.subject import VirtualSubject, load_subjects
from data.config import StrategyConfig
from protocols.loader import load_protocol

SUBJECTS = "protocols/subjects/virtual_subjects.yaml"


class TouchedPlant(MujocoPlant):
    """The simulated arm with a hand that pushes the handle from `touch_at` steps on (a
    bystander, a cable): added to whatever the loop applies."""

    touch_at: int | None = None
    push = np.array([0.0, 0.0, -15.0])
    steps = 0

    def step(self, dt: float) -> None:
        self.steps += 1
        if self.touch_at is not None and self.steps >= self.touch_at:
            self._f_human = self._f_human + self.push
        super().step(dt)


def make_loop(protocol_name: str = "straight_line", subject: bool = False):
    """The idle loop on the Jaco-2 after its tare (a virtual subject's hand resting on the
    handle when `subject`), and its plant."""
    arm = load_robot("jaco2")
    kin = arm.kinematics()
    v_max = kin.v_max if arm.description.joints.velocity else None
    plant = TouchedPlant(ft_noise_std=0.05, seed=4, v_max=v_max)  # the Jaco-2's MJCF
    protocol = arm.placement(kin).place(load_protocol(protocol_name))
    source = None
    if subject:
        source = VirtualSubject(load_subjects(SUBJECTS).get("V01"), protocol)
    loop = ControlLoop(
        plant,
        kin,
        make_strategy(StrategyConfig(name="fla"), realtime=False),
        protocol,
        force_source=source,
        draw_links=False,
    )
    loop.reset()
    run(loop, 40)
    return loop, plant


def run(loop: ControlLoop, ticks: int) -> list:
    records = []
    for _ in range(ticks):
        records.append(loop.tick())
        loop.plant.step(loop.dt)
    return records


def rehearse(loop: ControlLoop) -> PathRehearsal:
    kin = loop.kinematics
    rehearsal = PathRehearsal(loop.protocol, loop.hold_point, kin.q_lower, kin.q_upper)
    loop.start_dry_run(rehearsal)
    return rehearsal


def test_a_dry_run_travels_the_path_slowly_and_rests_at_its_start() -> None:
    """With a virtual hand resting on the handle beforehand (it lets go for the run)."""
    loop, plant = make_loop(subject=True)
    rehearsal = rehearse(loop)
    assert "straight_line" in rehearsal.plan() and f"{SPEED:g} m/s" in rehearsal.plan()
    records = []
    while loop.rehearsal is not None:
        assert len(records) < 10_000, loop.dry_run_message
        records += run(loop, 1)
    result = loop.dry_run
    assert result is not None and result.completed, result
    assert result.duration == pytest.approx(rehearsal.duration, abs=0.02)
    assert result.max_speed <= SPEED + 1e-6
    assert result.max_error < 0.005 and result.max_force < 1.0
    assert result.min_joint_margin > 0.5 and 1 <= result.closest_joint <= 7
    assert loop.dry_run_message.startswith("dry run done: ")
    # The arm went along the path: its measured positions span the line's length.
    p = np.array([r.p for r in records])
    line = loop.protocol.path
    length = float(np.linalg.norm(np.subtract(line.end, line.start)))
    assert np.ptp(p @ np.subtract(line.end, line.start) / length) == pytest.approx(length, rel=0.05)
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / loop.dt
    assert speed.max() < 1.2 * SPEED
    # At rest at the path start afterwards, idle; a trial starts from there.
    after = run(loop, 200)
    assert loop.trial_state == "idle"
    assert np.linalg.norm(after[-1].p - rehearsal.end_point) < 0.002
    assert np.ptp([r.p for r in after[100:]], axis=0).max() < 5e-4  # still
    loop.start()
    assert loop.trial_state == "running"


def test_a_touch_holds_the_arm_where_the_dry_run_is() -> None:
    loop, plant = make_loop()
    rehearse(loop)
    run(loop, 600)  # on the way to the path start
    plant.touch_at = plant.steps + 1
    while loop.rehearsal is not None:
        run(loop, 1)
    result = loop.dry_run
    assert result is not None and not result.completed
    assert result.max_force > MAX_FORCE and "someone or something touched it" in result.reason
    assert loop.trial_state == "holding" and loop.hold_reason.startswith("dry_run_touch")
    plant.touch_at = None
    held = run(loop, 100)
    # The hold keeps the arm where it was touched (not back where the dry run began).
    assert np.linalg.norm(held[-1].p - held[0].p) < 0.01


def test_a_hold_ends_the_dry_run_and_trials_and_the_payload_wait_for_one() -> None:
    loop, _ = make_loop()
    rehearse(loop)
    run(loop, 300)
    with pytest.raises(RuntimeError, match="rig check moves the arm"):
        loop.start()
    with pytest.raises(RuntimeError, match="dry run"):
        loop.identify_payload(PayloadExcursion([]))
    before = run(loop, 1)[0]
    loop.hold("operator_stop: STOP pressed on the dashboard")
    held = run(loop, 100)
    assert loop.rehearsal is None and loop.dry_run is not None
    assert loop.dry_run.reason == "stopped (operator_stop: STOP pressed on the dashboard)"
    assert np.linalg.norm(held[-1].p - before.p) < 0.01
    with pytest.raises(RuntimeError, match="only when idle"):
        rehearse(loop)
