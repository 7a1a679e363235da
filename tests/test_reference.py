"""Reference paths, interpretation (eq. 4) and virtual subjects."""

import numpy as np
import pytest

from controller.interpretation import Interpreter
from controller.reference import ReferenceGenerator, ReferencePath
from controller.subject import VirtualSubject, load_subjects
from data.config import InterpretationConfig, LinePath, PointsPath, ProtocolConfig
from phri.commands.common import SUBJECTS_FILE
from tests.protocol_support import jaco2_protocol


def test_line_goes_there_and_back_at_rest_at_the_ends():
    path = ReferencePath(LinePath(start=(0.4, -0.2, 0.3), end=(0.4, 0.2, 0.3)))
    assert np.allclose(path.position(0.0), [0.4, -0.2, 0.3])
    assert np.allclose(path.position(0.5), [0.4, 0.2, 0.3])
    assert np.allclose(path.evaluate(0.0)[1], 0) and np.allclose(path.evaluate(0.5)[1], 0)
    s, h = 0.3, 1e-6
    fd = (path.position(s + h) - path.position(s - h)) / (2 * h)
    assert np.allclose(path.evaluate(s)[1], fd, atol=1e-6)


def test_points_path_is_closed_and_smooth():
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    pts = [(0.45 + 0.1 * np.cos(a), 0.1 * np.sin(a), 0.3) for a in t]
    path = ReferencePath(PointsPath(points=pts))
    assert np.allclose(path.position(0.0), path.position(1.0))
    assert np.allclose(path.evaluate(0.999999)[1], path.evaluate(0.0)[1], atol=1e-3)
    # Constant speed along a circle: |dp/ds| is the circumference.
    speeds = [np.linalg.norm(path.evaluate(s)[1]) for s in np.linspace(0, 1, 50)]
    assert np.allclose(speeds, 2 * np.pi * 0.1, rtol=0.02)


def test_generator_settles_then_runs_cycles_then_holds():
    protocol = jaco2_protocol("straight_line")
    gen = ReferenceGenerator(protocol)
    gen.begin(np.array([0.45, 0.0, 0.25]))
    assert gen.cycle_at(0.0) == (-1, "settle")
    assert gen.cycle_at(gen.settle + 0.1) == (0, "assist")
    assert gen.cycle_at(gen.settle + 2 * protocol.period + 0.1) == (2, "resist")
    assert gen.cycle_at(gen.duration + 0.1)[1] == "hold"
    assert np.allclose(gen.timed(0.0)[0], [0.45, 0.0, 0.25])
    assert np.allclose(gen.timed(gen.settle)[0], [0.45, -0.2, 0.25])


def test_nearest_mode_only_advances():
    data = jaco2_protocol("straight_line").model_dump()
    data["reference_mode"] = "nearest"
    gen = ReferenceGenerator(ProtocolConfig.model_validate(data))
    gen.begin(np.array([0.45, -0.2, 0.25]))
    t = gen.settle
    ys = []
    for k, y in enumerate(np.r_[np.linspace(-0.2, 0.0, 200), np.linspace(0.0, -0.1, 100)]):
        ys.append(gen.sample(t + 0.01 * k, np.array([0.45, y, 0.25])).p[1])
    assert np.all(np.diff(ys) >= -1e-12)  # never goes back while the hand pulls back
    assert ys[199] > -0.1  # followed the hand forward
    assert ys[-1] == pytest.approx(ys[199], abs=0.01)  # and waited when it went back


def test_interpretation_sign_deadband_and_hold():
    config = InterpretationConfig(force_deadband=1.0, f_min=0.0, f_max=20.0, mode_dwell=0.0)
    interp = Interpreter(config)
    v = np.array([0.0, 0.1, 0.0])
    a = interp.interpret(np.array([0.0, 10.0, 0.0]), v)
    assert a.mode == "assist" and a.cos_theta == pytest.approx(1.0) and a.force_norm[1] == 0.5
    r = interp.interpret(np.array([0.0, -30.0, 0.0]), v)
    assert r.mode == "resist" and r.cos_theta == pytest.approx(-1.0) and r.force_norm[1] == 1.0
    quiet = interp.interpret(np.array([0.5, 0.2, 0.0]), v)  # inside the deadband
    assert quiet.mode == "resist" and not quiet.active and quiet.force_norm.sum() == 0
    interp.interpret(np.array([0.0, 10.0, 0.0]), v)
    ortho = interp.interpret(np.array([5.0, 0.0, 0.0]), v)
    # A force across the path gives no direction along it: cos θ = 0, the mode is held.
    assert ortho.active and ortho.cos_theta == pytest.approx(0.0) and ortho.mode == "assist"


def test_interpretation_holds_the_mode_while_the_reference_rests():
    interp = Interpreter(InterpretationConfig(min_reference_speed=0.04, mode_dwell=0.0))
    moving, turning = np.array([0.0, 0.1, 0.0]), np.array([0.0, 0.01, 0.0])
    assert interp.interpret(np.array([0.0, 8.0, 0.0]), moving).mode == "assist"
    # The reference point turns (1 cm/s): an opposing force does not switch the mode, even
    # where the path near the arm still moves fast.
    held = interp.interpret(np.array([0.0, -8.0, 0.0]), moving, turning)
    assert held.mode == "assist" and held.cos_theta == pytest.approx(-1.0)
    assert interp.interpret(np.array([0.0, -8.0, 0.0]), moving, moving).mode == "resist"


def test_interpretation_needs_a_force_along_the_path_and_a_dwell_to_switch():
    config = InterpretationConfig(decision_force=1.0, mode_dwell=0.05)
    interp = Interpreter(config, dt=0.01)
    v = np.array([0.0, 0.1, 0.0])
    # Above the deadband but mostly across the path: 0.8 N along it does not decide.
    weak = interp.interpret(np.array([3.0, -0.8, 0.0]), v)
    assert weak.active and weak.cos_theta < 0 and weak.mode == "assist"
    # A reversal shorter than the dwell (4 ticks of 10 ms < 50 ms) does not switch ...
    modes = [interp.interpret(np.array([0.0, -5.0, 0.0]), v).mode for _ in range(4)]
    assert modes == ["assist"] * 4
    interp.interpret(np.array([0.0, 5.0, 0.0]), v)  # an agreeing tick restarts the count
    modes = [interp.interpret(np.array([0.0, -5.0, 0.0]), v).mode for _ in range(5)]
    # ... five consecutive ticks (50 ms) do.
    assert modes == ["assist"] * 4 + ["resist"]


def test_nearest_point_takes_the_stroke_further_along():
    protocol = jaco2_protocol("straight_line")
    path = ReferenceGenerator(protocol).path
    period = protocol.period
    p_end = path.position(0.45)  # equal to p(0.55): the line's two strokes meet here
    np.testing.assert_allclose(p_end, path.position(0.55), atol=1e-12)
    v_out = path.evaluate(0.45)[1] / period  # outward stroke's velocity
    # Without a velocity the tie goes to the reference's own stroke.
    assert path.nearest(p_end, 0.47) == pytest.approx(0.45, abs=2e-3)
    assert path.nearest(p_end, 0.53) == pytest.approx(0.55, abs=2e-3)
    # A leading arm already on the way back (reference still outward): the return stroke.
    assert path.nearest(p_end, 0.47, velocity=-v_out, period=period) == pytest.approx(
        0.55, abs=2e-3
    )
    # A lagging arm still moving out after the reference turned: the reference's stroke, the
    # one further along (the arm's force then opposes the reference's new direction).
    assert path.nearest(p_end, 0.53, velocity=v_out, period=period) == pytest.approx(0.55, abs=2e-3)
    # Mid-stroke both agree.
    assert path.nearest(path.position(0.25), 0.2, velocity=v_out, period=period) == (
        pytest.approx(0.25, abs=2e-3)
    )


def test_virtual_subject_pulls_ahead_then_holds_back_and_is_seeded():
    protocol = jaco2_protocol("straight_line")
    params = load_subjects(SUBJECTS_FILE).get("V02")
    a, b = VirtualSubject(params, protocol), VirtualSubject(params, protocol)
    start = np.array([0.45, -0.2, 0.25])
    for s in (a, b):
        s.begin_trial(start)
    settle, T = a.reference.settle, protocol.period
    t_assist, t_resist = settle + 0.25 * T, settle + 2.25 * T  # mid-line, moving in +y
    p, v = a.reference.timed(t_assist)[:2]
    assert a.force(t_assist, p, v)[1] > 2.0  # pulls along the motion
    p, v = a.reference.timed(t_resist)[:2]
    assert a.force(t_resist, p, v)[1] < -2.0  # holds back
    ts = np.linspace(0, 20, 50)
    a.begin_trial(start)
    fa = [a.force(t, start, np.zeros(3)) for t in ts]
    a.begin_trial(start)
    fb = [b.force(t, start, np.zeros(3)) for t in ts]
    fa2 = [a.force(t, start, np.zeros(3)) for t in ts]
    assert np.allclose(fb, fa2) and np.allclose(fa, fa2)
    assert max(np.linalg.norm(f) for f in fa) <= params.force_limit + 1e-9
