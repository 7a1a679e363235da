"""Zenoh key layout (version 1) and the session settings every process shares.

Layout, for a rig name ``<rig>`` (default ``sim``)::

    phri/@v1/<rig>/controller/state          StateFrame, every tick (100 Hz)
    phri/@v1/<rig>/controller/events/phase   PhaseEvent
    phri/@v1/<rig>/controller/events/trial   TrialEvent
    phri/@v1/<rig>/controller/events/safety  SafetyEvent
    phri/@v1/<rig>/controller/status         Status, 2 Hz (and the 'status' command)
    phri/@v1/<rig>/controller/cmd/<name>     queryables; request -> CommandReply
    phri/@v1/<rig>/controller/mouse          MouseTarget, put by the console (<= 100 Hz)
    phri/@v1/<rig>/controller/alive          liveliness token of the controller
    phri/@v1/<rig>/console/alive             liveliness token of the console
    phri/@v1/<rig>/console/heartbeat         empty puts from the console every 50 ms
    phri/@v1/<rig>/driver/joint_state        DriverJointState, driver -> controller
    phri/@v1/<rig>/driver/wrench             DriverWrench, driver -> controller
    phri/@v1/<rig>/driver/cmd                DriverCommand, controller -> driver
    phri/@v1/<rig>/driver/sim/human_force    DriverHumanForce, controller -> simulator only
    phri/@v1/<rig>/driver/reset              queryable: DriverResetRequest -> DriverJointState
    phri/@v1/<rig>/driver/info               queryable: -> DriverInfo
    phri/@v1/<rig>/driver/ft_status          FtSensorStatus, a sensor process (phri ft)
    phri/@v1/<rig>/driver/stats              DriverStats, driver -> anyone, 1 Hz
    phri/@v1/<rig>/driver/alive              liveliness token of the driver

Session settings: by default a peer on loopback only (the controller listens on
``tcp/127.0.0.1:7447``, the other processes connect to it), multicast scouting off. A lab whose
controller, console and tablet are separate machines gives explicit endpoints or a router
(``mode: client`` + ``connect`` to a ``zenohd``), in flags or a JSON5 Zenoh config file.
This module does not import zenoh: :meth:`ZenohSettings.apply` fills any object that has
``insert_json5`` (a ``zenoh.Config``).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Literal, Protocol

from pydantic import BaseModel, ConfigDict, Field, field_validator

VERSION = "@v1"
ROOT = "phri"
DEFAULT_RIG = "sim"
DEFAULT_PORT = 7447
#: The console puts an empty sample on console/heartbeat this often [s]. A liveliness token is
#: only seen gone when the link lease expires (seconds after a cable is pulled); the heartbeat
#: lets the controller see a lost console within SafetyLimits.console_timeout.
HEARTBEAT_PERIOD = 0.05
RIG_PATTERN = r"^[A-Za-z0-9_-]{1,32}$"
#: Batches each link may queue at data priority (Zenoh's default is 2). The 100 Hz state goes out
#: unbatched and dropped when its queue is full, so two batches lose frames whenever the sending
#: side's Zenoh threads stall for a few milliseconds (measured by bench/load.py: about 0.2 % of
#: the frames with MPVA on 2 busy cores, none with 16). Memory is allocated only when used.
TX_QUEUE_DATA = 16

#: Command names served under controller/cmd/<name> (see data.wire.commands.COMMAND_REQUESTS).
COMMANDS = (
    "configure",
    "load_protocol",
    "force_source",
    "start",
    "pause",
    "resume",
    "stop",
    "hold",
    "tare",
    "reset",
    "release",
    "identify_payload",
    "dry_run",
    "ft_filter",
    "status",
    "robot_model",
    "robot_description",
    "robot_geometry",
)


def check_rig(rig: str) -> str:
    """The rig name, or ValueError when it is not 1-32 of [A-Za-z0-9_-]."""
    if not re.match(RIG_PATTERN, rig):
        raise ValueError(f"rig name {rig!r} must be 1-32 characters of A-Z a-z 0-9 _ -")
    return rig


@dataclass(frozen=True)
class Keys:
    """Every key of one rig."""

    rig: str = DEFAULT_RIG

    def __post_init__(self) -> None:
        check_rig(self.rig)

    @property
    def prefix(self) -> str:
        """phri/@v1/<rig>"""
        return f"{ROOT}/{VERSION}/{self.rig}"

    # controller
    @property
    def controller(self) -> str:
        """phri/@v1/<rig>/controller"""
        return f"{self.prefix}/controller"

    @property
    def state(self) -> str:
        """StateFrame every tick."""
        return f"{self.controller}/state"

    @property
    def events(self) -> str:
        """Wildcard of every event key."""
        return f"{self.controller}/events/**"

    @property
    def phase_events(self) -> str:
        """PhaseEvent."""
        return f"{self.controller}/events/phase"

    @property
    def trial_events(self) -> str:
        """TrialEvent."""
        return f"{self.controller}/events/trial"

    @property
    def safety_events(self) -> str:
        """SafetyEvent."""
        return f"{self.controller}/events/safety"

    @property
    def status(self) -> str:
        """Status at 2 Hz."""
        return f"{self.controller}/status"

    def cmd(self, name: str) -> str:
        """Queryable of one command (any name: unknown ones get an error reply)."""
        return f"{self.controller}/cmd/{name}"

    @property
    def cmd_wildcard(self) -> str:
        """Key expression the controller's command queryable is declared on."""
        return f"{self.controller}/cmd/*"

    @property
    def mouse(self) -> str:
        """MouseTarget puts."""
        return f"{self.controller}/mouse"

    @property
    def controller_alive(self) -> str:
        """Liveliness token of the controller."""
        return f"{self.controller}/alive"

    # console
    @property
    def console_alive(self) -> str:
        """Liveliness token of the console."""
        return f"{self.prefix}/console/alive"

    @property
    def console_heartbeat(self) -> str:
        """Empty puts from the console every HEARTBEAT_PERIOD: presence faster than the lease."""
        return f"{self.prefix}/console/heartbeat"

    # driver (remote plant)
    @property
    def driver(self) -> str:
        """phri/@v1/<rig>/driver"""
        return f"{self.prefix}/driver"

    @property
    def driver_joint_state(self) -> str:
        """DriverJointState, driver -> controller."""
        return f"{self.driver}/joint_state"

    @property
    def driver_wrench(self) -> str:
        """DriverWrench, driver -> controller."""
        return f"{self.driver}/wrench"

    @property
    def driver_cmd(self) -> str:
        """DriverCommand, controller -> driver."""
        return f"{self.driver}/cmd"

    @property
    def driver_human_force(self) -> str:
        """DriverHumanForce, controller -> simulated driver."""
        return f"{self.driver}/sim/human_force"

    @property
    def driver_reset(self) -> str:
        """Queryable: DriverResetRequest -> DriverJointState."""
        return f"{self.driver}/reset"

    @property
    def driver_info(self) -> str:
        """Queryable: -> DriverInfo."""
        return f"{self.driver}/info"

    @property
    def driver_ft_status(self) -> str:
        """FtSensorStatus of a sensor process (`phri ft`), 2 Hz."""
        return f"{self.driver}/ft_status"

    @property
    def driver_stats(self) -> str:
        """DriverStats, driver -> anyone, once a second."""
        return f"{self.driver}/stats"

    @property
    def driver_alive(self) -> str:
        """Liveliness token of the driver."""
        return f"{self.driver}/alive"


def command_name(key: str) -> str:
    """The <name> of a controller/cmd/<name> key."""
    return str(key).rsplit("/", 1)[-1]


# --------------------------------------------------------------------------------------------
# Session settings
# --------------------------------------------------------------------------------------------


class _Insertable(Protocol):
    def insert_json5(self, key: str, value: str) -> None: ...


Role = Literal["controller", "console", "driver", "client"]


class ZenohSettings(BaseModel):
    """How a process joins the Zenoh network.

    mode: 'peer' (default), 'client' (through a router) or 'router'. listen/connect: endpoints
    such as 'tcp/127.0.0.1:7447'. multicast: UDP multicast scouting (off: it would announce the
    process on every interface). lease_ms: how long a silent link stays up; a crashed process is
    seen at once (its TCP socket closes), a cut cable only after the lease. config_file: a
    Zenoh JSON5 config file applied first (flags then override it).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = Field(default_factory=list)
    connect: list[str] = Field(default_factory=list)
    multicast: bool = False
    lease_ms: int = Field(2000, ge=200, le=600_000)
    config_file: str | None = None

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        for e in v:
            if not re.match(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/.+", e):
                raise ValueError(f"endpoint {e!r} must look like 'tcp/127.0.0.1:7447'")
        return v

    @staticmethod
    def for_role(role: Role, port: int = DEFAULT_PORT, host: str = "127.0.0.1") -> ZenohSettings:
        """Defaults: the controller listens on host:port; every other role connects there."""
        endpoint = f"tcp/{host}:{port}"
        if role == "controller":
            return ZenohSettings(listen=[endpoint])
        return ZenohSettings(connect=[endpoint])

    def items(self) -> list[tuple[str, str]]:
        """(key, JSON5 value) pairs for zenoh.Config.insert_json5."""
        return [
            ("mode", json.dumps(self.mode)),
            ("listen/endpoints", json.dumps(self.listen)),
            ("connect/endpoints", json.dumps(self.connect)),
            ("scouting/multicast/enabled", json.dumps(self.multicast)),
            ("transport/link/tx/lease", str(self.lease_ms)),
            ("transport/link/tx/queue/size/data", str(TX_QUEUE_DATA)),
        ]

    def apply(self, config: _Insertable) -> _Insertable:
        """Insert these settings into a zenoh.Config (returned for chaining)."""
        for key, value in self.items():
            config.insert_json5(key, value)
        return config
