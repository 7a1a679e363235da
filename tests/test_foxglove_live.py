"""`phri server --foxglove PORT`: the console's live Foxglove WebSocket server, on loopback, read
by a WebSocket client speaking Foxglove's protocol as the Foxglove app does."""

from __future__ import annotations

import json
import socket
import struct
import time

import jsonschema
import numpy as np
import pytest
from websockets.sync.client import connect

from controller.robot import jaco2_mjcf
from controller.robot_geometry import geometry_from_mjcf
from data.trialfiles.foxglove import FoxgloveScene, foxglove_schema
from data.trialfiles.layout import FRAME_TOPICS
from server.foxglove_live import FoxgloveError, FoxgloveLive
from tests.protocol_support import fla_frames, jaco2_protocol

SUBPROTOCOL = "foxglove.sdk.v1"


def _frames(kin, geometry, n: int):
    protocol = jaco2_protocol("straight_line")
    return fla_frames(kin, protocol, geometry.link_names, n, seed=3), protocol


def _recv_json(ws, op: str, timeout: float = 10.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = ws.recv(timeout=max(0.1, end - time.monotonic()))
        if isinstance(msg, str):
            data = json.loads(msg)
            if data.get("op") == op:
                return data
    raise AssertionError(f"no {op} message within {timeout} s")


def test_live_channels_reach_a_foxglove_client_on_loopback(kin):
    geometry = geometry_from_mjcf(jaco2_mjcf(), kin.ee_frame)
    frames, protocol = _frames(kin, geometry, 40)
    live = FoxgloveLive(0)
    try:
        assert live.port > 0
        path = np.array([protocol.path.start, protocol.path.end])
        live.set_geometry(geometry)
        live.set_path(path, False)
        live.on_frame(frames[0])  # the channels are advertised once they carry data
        with connect(f"ws://127.0.0.1:{live.port}", subprotocols=[SUBPROTOCOL]) as ws:
            _recv_json(ws, "serverInfo")
            channels = {c["topic"]: c for c in _recv_json(ws, "advertise")["channels"]}
            expected = set(FRAME_TOPICS) - {"/controller/timing"}  # no timing in these frames
            assert expected <= set(channels), expected - set(channels)
            assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
            assert channels["/scene"]["schemaName"] == "foxglove.SceneUpdate"
            subs = {1: "/tf", 2: "/scene", 3: "/robot/ee"}
            ws.send(
                json.dumps(
                    {
                        "op": "subscribe",
                        "subscriptions": [
                            {"id": i, "channelId": channels[t]["id"]} for i, t in subs.items()
                        ],
                    }
                )
            )
            time.sleep(0.3)  # the subscription is in place
            for frame in frames[1:]:
                live.on_frame(frame)
            got: dict[str, list[tuple[int, dict]]] = {t: [] for t in subs.values()}
            end = time.monotonic() + 10
            while min(len(v) for v in got.values()) < len(frames) - 1:
                assert time.monotonic() < end, {t: len(v) for t, v in got.items()}
                msg = ws.recv(timeout=5)
                if isinstance(msg, bytes) and msg[0] == 0x01:
                    sub, log_time = struct.unpack_from("<IQ", msg, 1)
                    got[subs[sub]].append((log_time, json.loads(msg[13:])))
        # The same messages as a trial file holds, in order, stamped with the frames' times.
        reference = FoxgloveScene(geometry, path, False)
        reference.tf(frames[0])
        reference.scene(frames[0])
        for frame, (t, tf), (_, scene), (_, ee) in zip(
            frames[1:], got["/tf"], got["/scene"], got["/robot/ee"], strict=True
        ):
            assert t == frame.t_ns
            assert tf == json.loads(json.dumps(reference.tf(frame)))
            assert scene == json.loads(json.dumps(reference.scene(frame)))
            assert ee["p"] == list(frame.ee.p)
        jsonschema.validate(got["/tf"][-1][1], foxglove_schema("FrameTransforms"))
        jsonschema.validate(got["/scene"][-1][1], foxglove_schema("SceneUpdate"))
        assert live.frames == len(frames)
    finally:
        live.close()


def test_the_server_binds_loopback_only_and_reports_a_taken_port():
    live = FoxgloveLive(0)
    try:
        lan = [
            a[4][0]
            for a in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET)
            if not a[4][0].startswith("127.")
        ]
        for addr in lan:  # nothing answers on the machine's other addresses
            with socket.socket() as s:
                s.settimeout(1.0)
                assert s.connect_ex((addr, live.port)) != 0
        with pytest.raises(FoxgloveError, match=f"127.0.0.1:{live.port}"):
            FoxgloveLive(live.port)
    finally:
        live.close()
    with pytest.raises(FoxgloveError, match="0..65535"):
        FoxgloveLive(70000)


def test_the_foxglove_flag_is_off_by_default_and_checked():
    import argparse

    from phri.commands.server import add_console_arguments, console_options

    p = argparse.ArgumentParser()
    add_console_arguments(p)
    assert console_options(p.parse_args([])).foxglove_port is None
    assert console_options(p.parse_args(["--foxglove", "8765"])).foxglove_port == 8765
    with pytest.raises(ValueError, match="--foxglove 70000 must be in 1..65535"):
        console_options(p.parse_args(["--foxglove", "70000"]))
    with pytest.raises(ValueError, match="taken by the dashboard"):
        console_options(p.parse_args(["--foxglove", "8080"]))
