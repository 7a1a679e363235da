"""Bad input, systematically (hypothesis): every parser and command handler gives a clear error
(a known exception type whose message names the file or command and the field), never a crash,
and changes nothing; subject ids never reach the file system as paths; exports carry pseudonyms
only.

Covered: protocol, subject and safety files (data.config.load_model / protocols.loader /
controller.subject), PNF path files and camera transforms (the wrist-CSV and landmark parsers
have their own property tests in test_pnf.py and test_landmarks.py), strategy parameters
(data.config.strategy_config), every command payload (data.wire.commands.decode_request, and a live
controller: random payloads on each queryable), NASA TLX submissions (data.study.tlx, the ledger),
and the ids that name files (data.study.ids, data.study.ledger, data.trialfiles.layout,
data.study.export).
"""

from __future__ import annotations

import copy
import json
import os
import re
import socket
import tempfile
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from controller.safety import SafetyLimits
from controller.subject import load_subjects
from data.config import (
    ConfigError,
    ProtocolConfig,
    StrategyConfig,
    SubjectSet,
    load_model,
    parse_text,
    strategy_config,
)
from data.study.export import ExportError, export_subject
from data.study.ids import (
    UnsafeIdError,
    entity_label,
    trial_stem,
    validate_session_id,
    validate_subject_id,
)
from data.study.ledger import Ledger, LedgerError
from data.study.tlx import PAIRS, SUBSCALES, TlxResponse, score_tlx
from data.synthetic import synthetic_frames
from data.trialfiles.layout import RecorderError, trial_metadata
from data.trialfiles.reader import read_trial
from data.trialfiles.writer import TrialRecorder
from data.wire.commands import COMMAND_REQUESTS, ConfigureRequest, decode_request
from data.wire.events import decode_event
from data.wire.keys import COMMANDS, Keys
from data.wire.records import MessageError
from protocols.loader import PROTOCOL_DIR, load_protocol
from protocols.pnf.calibration import load_calibration
from protocols.pnf.landmark_files import load_landmarks
from protocols.pnf.path_file import load_path_file
from protocols.pnf.settings import CameraTransform, PnfError
from tests.helpers_zenoh import (
    Collector,
    Proc,
    call,
    controller_args,
    free_ports,
    open_client,
    unique_rig,
    wait_alive,
)

T0 = 1_765_000_000_000_000_000
FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
MEDIUM = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])

PROTOCOL = yaml.safe_load((PROTOCOL_DIR / "straight_line.yaml").read_text())
SUBJECTS = yaml.safe_load((PROTOCOL_DIR / "subjects" / "virtual_subjects.yaml").read_text())


@pytest.fixture(scope="module")
def workdir() -> Iterator[Path]:
    """A folder for the files the examples write (module-scoped: hypothesis reuses it)."""
    with tempfile.TemporaryDirectory(prefix="phri-props-") as d:
        yield Path(d)


# --------------------------------------------------------------------------------------------
# Values and documents
# --------------------------------------------------------------------------------------------

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**20), 10**20),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.sampled_from(["assist", "resist", "line", "points", "file", "", "0.5", "-1", "1e400"]),
)
values = st.recursive(
    scalars,
    lambda kids: (
        st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids, max_size=4)
    ),
    max_leaves=12,
)


def _set(doc: Any, path: list[Any], value: Any) -> None:
    node = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def _delete(doc: Any, path: list[Any]) -> None:
    node = doc
    for key in path[:-1]:
        node = node[key]
    del node[path[-1]]


def _paths(doc: Any, prefix: list[Any] | None = None) -> list[list[Any]]:
    """Every key path into a nested dict/list document."""
    prefix = prefix or []
    out: list[list[Any]] = []
    items = (
        doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else []
    )
    for k, v in items:
        out.append([*prefix, k])
        out.extend(_paths(v, [*prefix, k]))
    return out


@st.composite
def mutated(draw: st.DrawFn, base: dict[str, Any]) -> dict[str, Any]:
    """`base` with 1-3 random edits: a field set to a random value, deleted, or added."""
    doc = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        op = draw(st.sampled_from(["set", "set", "delete", "add"]))
        if op == "add" or not paths:
            target = doc
            if paths and draw(st.booleans()):
                parent = draw(st.sampled_from(paths))
                node = doc
                for key in parent:
                    node = node[key]
                if isinstance(node, dict):
                    target = node
            target[draw(st.text(min_size=1, max_size=8))] = draw(values)
            continue
        path = draw(st.sampled_from(paths))
        try:
            if op == "set":
                _set(doc, path, draw(values))
            else:
                _delete(doc, path)
        except (KeyError, IndexError, TypeError):
            pass
    return doc


def write_doc(folder: Path, name: str, doc: Any, fmt: str) -> Path | None:
    """Write `doc` as YAML or JSON; None if that format cannot represent it."""
    path = folder / f"{name}.{fmt}"
    try:
        text = json.dumps(doc) if fmt == "json" else yaml.safe_dump(doc, allow_unicode=True)
    except (TypeError, ValueError, yaml.YAMLError):
        return None
    path.write_text(text, encoding="utf-8")
    return path


LINE = re.compile(
    r"^(?P<src>.+?): (field '(?:[^'\\]|\\.)+'|value|not valid (YAML|JSON)|cannot read|not a UTF-8"
    # a rule on the whole file, in its own words
    r"|path point \d+ .* lies outside the workspace)"
)


def assert_clear(exc: Exception, source: str | Path) -> None:
    """Every line of a ConfigError names the source, then a field (or says the file is bad)."""
    text = str(exc)
    assert text, "empty error message"
    for line in text.split("\n"):  # one problem per line (field names from the input are escaped)
        m = LINE.match(line)
        assert m and str(source) in m["src"], f"unclear error line {line!r}"
        if m[3]:  # a parser's message (YAML's spans several lines: where and what)
            break


# --------------------------------------------------------------------------------------------
# Protocol, subject and safety files
# --------------------------------------------------------------------------------------------


@MEDIUM
@given(mutated(PROTOCOL), st.sampled_from(["yaml", "json"]))
@example({**PROTOCOL, "path": {**PROTOCOL["path"], "start": [0.0, -0.2, 0.25]}}, "json")
def test_protocol_files(workdir: Path, doc: dict[str, Any], fmt: str) -> None:
    path = write_doc(workdir, "protocol", doc, fmt)
    assume(path is not None)
    try:
        protocol = load_protocol(path)
    except ConfigError as exc:
        assert_clear(exc, path)
        return
    assert isinstance(protocol, ProtocolConfig)
    assert ProtocolConfig.model_validate(protocol.model_dump()) == protocol


@FAST
@given(st.text(max_size=60))
@example("a\x00b")
@example("../" * 20 + "etc/passwd")
@example("/")
def test_protocol_path_file_reference(workdir: Path, ref: str) -> None:
    """`path: {kind: file, file: X}` with any X: a protocol or a ConfigError naming path.file."""
    doc = {**PROTOCOL, "path": {"kind": "file", "file": ref}}
    path = write_doc(workdir, "protocol_ref", doc, "yaml")
    assume(path is not None)
    try:
        load_protocol(path)
    except ConfigError as exc:
        text = str(exc)
        assert text.startswith(f"{path}: field 'path"), text
    else:  # a reference that happens to name a valid path file
        pass


@MEDIUM
@given(mutated(SUBJECTS), st.sampled_from(["yaml", "json"]))
@example({**SUBJECTS, "\\": 1}, "yaml")  # a backslash in a field name
def test_subject_files(workdir: Path, doc: dict[str, Any], fmt: str) -> None:
    path = write_doc(workdir, "subjects", doc, fmt)
    assume(path is not None)
    try:
        subjects = load_subjects(path)
    except ConfigError as exc:
        assert_clear(exc, path)
        return
    assert isinstance(subjects, SubjectSet) and subjects.subjects


@FAST
@given(st.dictionaries(st.sampled_from(list(SafetyLimits.model_fields) + ["x"]), values))
def test_safety_files(workdir: Path, doc: dict[str, Any]) -> None:
    path = write_doc(workdir, "safety", doc, "yaml")
    assume(path is not None)
    try:
        limits = load_model(SafetyLimits, path)
    except ConfigError as exc:
        assert_clear(exc, path)
        return
    assert limits.max_force > 0 and limits.plant_timeout > 0


@FAST
@given(st.binary(max_size=300), st.sampled_from(["yaml", "json"]))
def test_any_bytes_as_a_config_file(workdir: Path, data: bytes, fmt: str) -> None:
    path = workdir / f"bytes.{fmt}"
    path.write_bytes(data)
    for loader in (load_protocol, load_subjects, lambda p: load_model(SafetyLimits, p)):
        try:
            loader(path)
        except ConfigError as exc:
            assert_clear(exc, path)


DEEP = 50_000


@pytest.mark.parametrize("fmt", ["yaml", "json"])
def test_deeply_nested_documents_are_refused_clearly(tmp_path: Path, fmt: str) -> None:
    """Parsers recurse per nesting level: a deep document must be an error, not a RecursionError."""
    text = "[" * DEEP + "]" * DEEP
    with pytest.raises(ConfigError, match="nested too deeply"):
        parse_text(text, f"x.{fmt}")
    path = tmp_path / f"deep.{fmt}"
    path.write_text(f'{{"name": {text}}}' if fmt == "json" else f"name: {text}\n")
    for loader in (load_protocol, load_subjects):
        with pytest.raises(ConfigError, match="deep.*nested too deeply"):
            loader(path)
    yaml_path = tmp_path / "deep_path.yaml"
    yaml_path.write_text(f"path: {text}\n")
    with pytest.raises(PnfError, match="too deep"):
        load_path_file(yaml_path)
    with pytest.raises(PnfError, match="too deep"):
        CameraTransform.parse(str(yaml_path))
    with pytest.raises(PnfError, match="too deep"):
        load_landmarks(f'{{"frames": {text}}}'.encode(), fps=30.0)
    with pytest.raises(PnfError, match="too deep"):
        load_calibration(f'{{"K1": {text}}}'.encode())
    with pytest.raises(MessageError, match="too deep"):
        decode_event(text.encode(), "phri/@v1/x/controller/events/trial")
    for name in COMMANDS:
        with pytest.raises(MessageError, match=f"command {name}"):
            decode_request(name, f'{{"protocol": {text}}}'.encode())


def test_a_deeply_nested_message_does_not_stop_the_recorder(tmp_path: Path) -> None:
    path = tmp_path / "deep.mcap"
    rec = TrialRecorder(path, {"subject": "sub-01"})
    rec.register_channel("/console/notes", "note", {"type": "object"})
    deep = b'{"a":' + b"[" * DEEP + b"]" * DEEP + b"}"
    assert rec.write("/console/notes", deep, T0)  # accepted: it is checked on the writer thread
    frames = list(synthetic_frames(50, t0_ns=T0 + 1))
    for f in frames:
        assert rec.write_frame(f)
    stats = rec.close(outcome="complete")
    assert rec.error is None and stats.rejected == 1
    assert len(read_trial(path).timeseries) == len(frames)


# --------------------------------------------------------------------------------------------
# PNF path files and camera transforms
# --------------------------------------------------------------------------------------------

SAMPLE_PATH = yaml.safe_load((PROTOCOL_DIR / "paths" / "pnf_d2.yaml").read_text())
SAMPLE_PATH["path"]["points"] = SAMPLE_PATH["path"]["points"][:12]
SAMPLE_PATH.pop("provenance", None)


@FAST
@given(mutated(SAMPLE_PATH))
def test_path_files(workdir: Path, doc: dict[str, Any]) -> None:
    path = write_doc(workdir, "path", doc, "yaml")
    assume(path is not None)
    try:
        pp = load_path_file(path)
    except PnfError as exc:
        assert str(path) in str(exc), str(exc)
        return
    assert len(pp.points) >= 8 and np.all(np.isfinite(np.asarray(pp.points)))


transforms = st.one_of(
    values,
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=20),
    st.lists(st.floats(-10, 10), min_size=6, max_size=16).map(lambda v: ",".join(map(str, v))),
    st.dictionaries(st.sampled_from(["xyz", "rpy", "rpy_deg", "quat", "matrix", "x"]), values),
)


@MEDIUM
@given(transforms)
def test_camera_transforms(spec: Any) -> None:
    try:
        tf = CameraTransform.parse(spec)
    except PnfError as exc:
        assert str(exc)
        return
    R = np.asarray(tf.rotation)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-3) and np.linalg.det(R) > 0


# --------------------------------------------------------------------------------------------
# Strategy parameters
# --------------------------------------------------------------------------------------------

PARAM_GROUPS = {"fixed": ("stiffness", "damping"), "fuzzy": (), "mpva": ()}
for _group, _model in (("fuzzy", "FuzzyParams"), ("mpva", "MPVAParams")):
    import data.config as _cfg

    PARAM_GROUPS[_group] = tuple(getattr(_cfg, _model).model_fields)
numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**6), 10**6),
    st.sampled_from([0, -1, 1e-300, 1e300, "10", True, None]),
)
params = st.dictionaries(
    st.sampled_from([*PARAM_GROUPS, "name", "gain", ""]),
    st.one_of(
        values,
        st.dictionaries(
            st.sampled_from(sorted({f for fs in PARAM_GROUPS.values() for f in fs} | {"x"})),
            numbers,
            max_size=5,
        ),
    ),
    max_size=3,
)


@MEDIUM
@given(st.sampled_from(["fla", "fha", "fva", "mpva", "pid", " MPVA ", ""]), params)
@example("fla", {"name": "fha"})
@example("fla", {"fixed": {"'": None}})  # a quote in a field name
def test_strategy_parameters(name: str, p: dict[str, Any]) -> None:
    try:
        cfg = strategy_config(name, **p)
    except ConfigError as exc:
        text = str(exc)
        assert "unknown strategy" in text or all(
            # a field name from the input has its quotes and backslashes escaped
            re.match(r"^strategy \w+: (field '(?:[^'\\]|\\.)+'|value): ", line)
            for line in text.splitlines()
        ), text
        return
    assert isinstance(cfg, StrategyConfig)
    assert cfg.fixed_gains.stiffness > 0 and cfg.mpva.horizon % cfg.mpva.block_size == 0
    assert cfg.fuzzy.k_min < cfg.fuzzy.k_max and cfg.mpva.k_min < cfg.mpva.k_max


# --------------------------------------------------------------------------------------------
# Command payloads
# --------------------------------------------------------------------------------------------

valid_protocol = json.loads(ProtocolConfig.model_validate(PROTOCOL).model_dump_json())
payloads = st.one_of(
    st.binary(max_size=200),
    st.builds(lambda v: json.dumps(v).encode(), values),
    st.builds(
        lambda d: json.dumps({**{"strategy": "fla"}, **d}).encode(),
        st.dictionaries(st.sampled_from(["strategy", "params", "x"]), values),
    ),
    st.builds(
        lambda d: json.dumps({"protocol": d}).encode(),
        mutated(valid_protocol),
    ),
    st.builds(
        lambda d: json.dumps({"kind": "subject", **d}).encode(),
        st.dictionaries(
            st.sampled_from(["kind", "subject", "subject_params", "stiffness", "limit"]), values
        ),
    ),
)


def payload_is_valid(name: str, payload: bytes) -> bool:
    """What the controller accepts before carrying the command out."""
    try:
        req = decode_request(name, payload)
    except MessageError:
        return False
    if isinstance(req, ConfigureRequest):
        try:
            strategy_config(req.strategy, **req.params)
        except ConfigError:
            return False
    return True


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from([*COMMANDS, "fly", "Stop", "configure2"]), payloads)
def test_decode_request_every_command(name: str, payload: bytes) -> None:
    try:
        req = decode_request(name, payload)
    except MessageError as exc:
        text = str(exc)
        if name not in COMMAND_REQUESTS:
            assert f"unknown command {name!r}" in text
        else:
            assert all(line.startswith(f"command {name}: ") for line in text.splitlines()), text
            named = ("payload is not valid JSON", "field '", ": value: ", ": kind '")
            assert any(n in text for n in named), text
        return
    assert isinstance(req, COMMAND_REQUESTS[name])


# The live node: random payloads on every queryable while a trial runs.

STATE_FIELDS = ("trial_state", "strategy", "protocol", "force_source", "holding", "passive")


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Any, Keys, Collector]]:
    tmp = tmp_path_factory.mktemp("live")
    (port,) = free_ports(1)
    keys = Keys(unique_rig("fuzz"))
    proc = Proc(
        controller_args(keys.rig, port, "--strategy", "fla", "--no-console-watchdog"),
        tmp / "controller.log",
    )
    session = open_client(port)
    collector = Collector(session, keys)
    try:
        wait_alive(session, keys.controller_alive, proc)
        long = {**valid_protocol, "name": "long_line", "cycles": ["assist"] * 50, "period": 120.0}
        assert call(session, keys, "load_protocol", json.dumps({"protocol": long})).ok
        rep = call(session, keys, "force_source", json.dumps({"kind": "subject", "subject": "V01"}))
        assert rep.ok, rep.error
        rep = call(session, keys, "start")
        assert rep.ok, rep.error
        collector.started = (time.monotonic(), rep.status)  # type: ignore[attr-defined]
        yield session, keys, collector
        assert proc.popen.poll() is None, proc.output()
        assert "Traceback" not in proc.output()
    finally:
        collector.close()
        proc.stop()
        session.close()


def _state(session: Any, keys: Keys) -> dict[str, Any]:
    status = call(session, keys, "status").status
    assert status is not None
    return {f: getattr(status, f) for f in STATE_FIELDS} | {
        "t": status.t,
        "ticks": status.loop.ticks,
    }


@settings(
    max_examples=120,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(st.sampled_from([*COMMANDS, "fly"]), payloads)
def test_live_node_refuses_bad_payloads_and_keeps_running(
    live: tuple[Any, Keys, Collector], name: str, payload: bytes
) -> None:
    session, keys, collector = live
    assume(not payload_is_valid(name, payload))
    before = _state(session, keys)
    assert before["trial_state"] == "running"
    rep = call(session, keys, name, payload, timeout=10)
    assert not rep.ok and rep.command == name and rep.error
    after = _state(session, keys)
    assert {f: after[f] for f in STATE_FIELDS} == {f: before[f] for f in STATE_FIELDS}
    assert after["t"] > before["t"] and after["ticks"] > before["ticks"]


def test_live_node_stream_survived_the_fuzzing(live: tuple[Any, Keys, Collector]) -> None:
    """Runs after the fuzzing (file order): the trial ran on at its rate, the stream went on.

    (Frames this busy test process could not take in while generating examples are dropped by
    the controller's publisher by design, so gaps here measure this process, not the loop.)"""
    session, keys, collector = live
    t_start, status0 = collector.started  # type: ignore[attr-defined]
    status = call(session, keys, "status").status
    assert status is not None and status.trial_state == "running" and not status.holding
    elapsed = time.monotonic() - t_start
    assert status.t - status0.t >= 0.9 * elapsed  # the trial clock kept running
    assert status.loop.rate_hz >= 95.0, status.loop
    frames, _ = collector.snapshot()
    assert len(frames) > 200 and not collector.errors
    seqs = [f.seq for f in frames]
    assert seqs == sorted(set(seqs))  # in order, no duplicates
    assert all(f.trial_state == "running" for f in frames if f.t_ns > status0.t_ns)


# --------------------------------------------------------------------------------------------
# Questionnaires
# --------------------------------------------------------------------------------------------

ratings = st.dictionaries(
    st.sampled_from([*SUBSCALES, "effort ", "x"]),
    st.one_of(st.integers(-10, 110), st.floats(allow_nan=True), st.booleans(), st.text(max_size=3)),
    max_size=8,
)
tlx_docs = st.fixed_dictionaries(
    {},
    optional={
        "ratings": st.one_of(ratings, values),
        "choices": st.one_of(
            st.lists(st.sampled_from([*SUBSCALES, "x"]), max_size=17),
            values,
        ),
        "touched": st.lists(st.sampled_from([*SUBSCALES, "x"]), max_size=7),
        "pair_order": st.one_of(
            st.none(), st.permutations(list(range(15))), st.lists(st.integers(-2, 16), max_size=16)
        ),
        "instrument_version": st.text(max_size=10),
        "extra": values,
    },
)
TLX_FIELDS = ("ratings", "choices", "touched", "pair_order", "instrument_version")


@MEDIUM
@given(tlx_docs)
def test_tlx_submissions(doc: dict[str, Any]) -> None:
    try:
        response = TlxResponse.model_validate(doc)
    except ValidationError as exc:
        for err in exc.errors():
            named = err["loc"] or any(f in err["msg"] for f in TLX_FIELDS)
            assert named, err
        return
    scores = score_tlx(response)
    assert sum(scores.weights.values()) == 15 and all(0 <= w <= 5 for w in scores.weights.values())
    assert 0 <= scores.raw_tlx <= 100 and 0 <= scores.weighted_tlx <= 100
    assert scores.weighted_tlx == pytest.approx(sum(scores.weighted_subscales.values()))


valid_tlx = st.builds(
    lambda r, c: TlxResponse(
        ratings=dict(zip(SUBSCALES, r, strict=True)),
        choices=tuple(p[i] for p, i in zip(PAIRS, c, strict=True)),
        touched=SUBSCALES,
    ),
    st.lists(st.integers(0, 20).map(lambda k: 5 * k), min_size=6, max_size=6),
    st.lists(st.integers(0, 1), min_size=15, max_size=15),
)


@pytest.fixture(scope="module")
def ledger(workdir: Path) -> Iterator[tuple[Ledger, int, int]]:
    with Ledger(workdir / "tlx-data") as led:
        led.plan_session("sub-01", "ses-01", "line_y", ["fla"])
        led.plan_session("sub-02", "ses-01", "line_y", ["fla"])
        own = led.start_trial(led.next_pending_trial("sub-01", "ses-01").trial_id)  # type: ignore[union-attr]
        other = led.start_trial(led.next_pending_trial("sub-02", "ses-01").trial_id)  # type: ignore[union-attr]
        yield led, own.trial_id, other.trial_id


def _ledger_state(led: Ledger) -> tuple[Any, ...]:
    return (
        led.subjects(),
        [led.sessions(s) for s in led.subjects()],
        led.questionnaires(),
        [t.__dict__ for t in led.trials()],
    )


@MEDIUM
@given(
    st.one_of(st.just("sub-01"), st.just("sub-03"), st.text(max_size=12)),
    st.one_of(st.just("ses-01"), st.just("ses-02"), st.text(max_size=12)),
    st.one_of(st.none(), st.sampled_from(["own", "other"]), st.integers(-5, 10**6)),
    st.one_of(valid_tlx, tlx_docs, values),
)
def test_ledger_record_tlx(
    ledger: tuple[Ledger, int, int], subject: str, session: str, trial: Any, response: Any
) -> None:
    led, own, other = ledger
    trial_id = {"own": own, "other": other}.get(trial, trial)  # type: ignore[arg-type]
    before = _ledger_state(led)
    try:
        scores = led.record_tlx(subject, session, response, trial_id=trial_id)
    except LedgerError as exc:
        assert str(exc)
        assert _ledger_state(led) == before  # nothing registered, nothing lost
        return
    assert isinstance(response, TlxResponse)
    stored = led.questionnaires()
    assert stored[: len(before[2])] == before[2] and len(stored) == len(before[2]) + 1
    assert TlxResponse.model_validate(stored[-1]["answers"]) == response
    assert stored[-1]["scores"]["weighted_tlx"] == pytest.approx(scores.weighted_tlx)
    assert stored[-1]["subject_id"] == subject and stored[-1]["trial_id"] == trial_id


# --------------------------------------------------------------------------------------------
# Security: ids never become paths; archives carry pseudonyms only
# --------------------------------------------------------------------------------------------

SAFE_NAME = re.compile(r"^[A-Za-z0-9._-]+$")
id_text = st.one_of(
    st.text(max_size=20),
    st.from_regex(r"sub-[A-Za-z0-9./\\ _-]{0,14}", fullmatch=True),
    st.from_regex(r"sub-[A-Za-z0-9]{1,12}", fullmatch=True),
    st.sampled_from(
        ["sub-../01", "sub-01/..", "sub-01\x00", "sub-０１", "sub-01\n", "sub-A1/../../x", "SUB-01"]
    ),
)


def assert_inside(root: Path, rel: str | Path) -> None:
    """`rel` is a relative path of safe names that stays inside `root`."""
    rel = Path(rel)
    assert not rel.is_absolute(), rel
    assert all(SAFE_NAME.match(part) and part not in (".", "..") for part in rel.parts), rel
    assert (root / rel).resolve().is_relative_to(root.resolve())


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    id_text,
    st.one_of(
        st.just("ses-01"),
        st.text(max_size=12),
        st.from_regex(r"ses-[a-z0-9/.]{1,8}", fullmatch=True),
    ),
    st.text(max_size=12),
    st.text(max_size=12),
)
def test_ids_never_escape_as_paths(
    subject: str, session: str, protocol: str, strategy: str
) -> None:
    try:
        sid = validate_subject_id(subject)
    except UnsafeIdError as exc:
        assert "subject id" in str(exc)
        sid = None
    if sid is not None:
        assert re.fullmatch(r"sub-[A-Za-z0-9]{1,12}", sid), sid
    try:
        ses = validate_session_id(session)
    except UnsafeIdError:
        ses = None
    try:
        stem = trial_stem(subject, session, protocol, strategy, 1)
    except UnsafeIdError:
        assert sid is None or ses is None or not _label_ok(protocol) or not _label_ok(strategy)
        return
    assert sid is not None and ses is not None
    assert_inside(Path("/data"), f"{sid}/{ses}/{stem}.mcap")
    assert stem.startswith(f"{sid}_{ses}_task-") and stem.count("/") == 0


def _label_ok(name: str) -> bool:
    try:
        entity_label(name)
    except UnsafeIdError:
        return False
    return True


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(id_text, st.one_of(st.just("ses-01"), st.text(max_size=10)))
def test_ledger_recorder_and_export_refuse_unsafe_ids(
    workdir: Path, subject: str, session: str
) -> None:
    """The ledger, the recorder's metadata and the exporter accept only safe pseudonyms, and
    every file they name stays inside the data folder; an unsafe id creates no file."""
    data = workdir / "ids-data"
    safe = _safe(subject, session)
    subject_safe = _safe(subject, "ses-01")

    def files() -> list[str]:
        if not data.exists():
            return []
        return sorted(
            p.relative_to(data).as_posix() for p in data.rglob("*") if "ledger" not in p.name
        )

    before = files()
    with Ledger(data) as led:
        try:
            planned = led.add_trial(subject, session, "line_y", "fla")
        except LedgerError as exc:
            assert not safe and "id" in str(exc), str(exc)
        else:
            assert safe
            trial = led.start_trial(planned.trial_id)
            assert_inside(data, trial.mcap_path)  # type: ignore[arg-type]
        known = led.subjects()
    try:
        rec = TrialRecorder(workdir / "rec.mcap", {"subject": subject, "session": session})
    except RecorderError as exc:
        assert not safe and "metadata" in str(exc)
        assert not (workdir / "rec.mcap").exists()
    else:
        assert safe
        rec.close()
        (workdir / "rec.mcap").unlink()
    try:
        result = export_subject(data, subject, progress=None)
    except ExportError:
        assert not subject_safe or subject not in known
    else:
        # The export takes the subject only: an earlier example may have registered it.
        assert subject_safe and subject in known
        assert_inside(data, result.path.relative_to(data))
        with zipfile.ZipFile(result.path) as zf:
            for name in zf.namelist():
                assert_inside(Path("/zip"), name)
        result.path.unlink()  # leave the data folder as the id checks below expect it
    if not safe:
        assert [f for f in files() if f != "exports"] == [f for f in before if f != "exports"]


def _safe(subject: str, session: str) -> bool:
    try:
        validate_subject_id(subject)
        validate_session_id(session)
    except UnsafeIdError:
        return False
    return True


def test_export_carries_pseudonyms_only(tmp_path: Path) -> None:
    """Two subjects recorded as the console records them; sub-01's archive names sub-01 only:
    every participant/subject field is the pseudonym, and no other subject's id, no host name,
    user name or absolute path of this machine appears anywhere in it (TSV, JSON, MCAP
    metadata, attachments or messages)."""
    data = tmp_path / "phri-data"
    with Ledger(data) as led:
        for subject in ("sub-01", "sub-02"):
            led.plan_session(subject, "ses-01", "line_y", ["fla", "mpva"])
            for seed in range(2):
                t = led.start_trial(led.next_pending_trial(subject, "ses-01").trial_id)  # type: ignore[union-attr]
                md = trial_metadata(
                    t.subject_id,
                    t.session_id,
                    int(t.run),  # type: ignore[arg-type]
                    strategy_config(t.strategy),
                    ProtocolConfig.model_validate(PROTOCOL),
                    virtual_subject=load_subjects(
                        PROTOCOL_DIR / "subjects" / "virtual_subjects.yaml"
                    ).get("V01"),
                    trial_id=t.trial_id,
                    order_index=t.order_index,
                )
                protocol_text = (PROTOCOL_DIR / "straight_line.yaml").read_bytes()
                rec = TrialRecorder(
                    led.mcap_file(t),
                    md,
                    [("protocol/straight_line.yaml", "application/yaml", protocol_text)],
                )
                for f in synthetic_frames(300, t0_ns=T0 + seed * 10**10, period=1.0):
                    rec.write_frame(f)
                rec.console_event("questionnaire", "nasa-tlx", subject=t.subject_id)
                stats = rec.close(outcome="complete")
                led.finish_trial(t.trial_id, "complete", stats.written)
                resp = TlxResponse(
                    ratings=dict.fromkeys(SUBSCALES, 50),
                    choices=tuple(p[0] for p in PAIRS),
                    touched=SUBSCALES,
                )
                led.record_tlx(subject, "ses-01", resp, trial_id=t.trial_id)
    result = export_subject(data, "sub-01", tmp_path / "sub-01.zip", progress=None)
    assert len(result.trials) == 2
    forbidden = {"sub-02", str(tmp_path), str(data.resolve()), socket.gethostname()}
    user = os.environ.get("USER") or os.environ.get("LOGNAME")
    if user and len(user) > 3:
        forbidden.add(f"/{user}/")
    subject_keys = {"participant_id", "subject", "subject_id", "Subject", "ParticipantID"}
    with zipfile.ZipFile(result.path) as zf:
        for name in zf.namelist():
            assert "sub-02" not in name and (name.count("sub-") == 0 or "sub-01" in name)
            blob = zf.read(name)
            if name.endswith(".mcap"):
                td = read_trial(blob, name=name)
                texts = [json.dumps(td.metadata), json.dumps(td.trial)]
                texts += [a[1].decode("utf-8", "replace") for a in td.attachments.values()]
                texts += [json.dumps(m.data) for c in td.channels.values() for m in c.messages[:5]]
                assert td.trial["subject"] == "sub-01"
                _check_subject_fields(td.metadata, subject_keys)
                _check_subject_fields(
                    [m.data for m in td.channels["/console/events"].messages], subject_keys
                )
            else:
                texts = [blob.decode("utf-8")]
                if name.endswith(".json"):
                    _check_subject_fields(json.loads(blob), subject_keys)
                if name.endswith(".tsv"):
                    header, *rows = blob.decode().splitlines()
                    cols = header.split("\t")
                    if "participant_id" in cols:
                        i = cols.index("participant_id")
                        assert {r.split("\t")[i] for r in rows} <= {"sub-01"}, name
            for text in texts:
                for bad in forbidden:
                    assert bad not in text, (name, bad)


def _check_subject_fields(obj: Any, keys: set[str]) -> None:
    """Every value under a subject-naming key is the pseudonym sub-01."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k in keys and isinstance(v, str):
                assert v == "sub-01", (k, v)
            _check_subject_fields(v, keys)
    elif isinstance(obj, list):
        for v in obj:
            _check_subject_fields(v, keys)
