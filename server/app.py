"""The console process: two viser pages, the controller link, the trial manager, the recorder.

- Experimenter dashboard (default 127.0.0.1:8080): status, 3D scene, live charts, study
  management, PNF path loading, "be the subject", trial review, export. Beyond loopback, a
  client receives nothing but the access-token prompt until it enters the token
  (server/access.py).
- Subject view (default 127.0.0.1:8081): prompts, progress, the NASA TLX; no experimenter
  control.

Both pages speak HTTPS when given a certificate and key (server/tls.py).

Threads: Zenoh's callbacks enqueue; the link's ingest thread decodes and fans out (ring buffer
for the charts, latest frame for the scene, the open trial's recorder); the trial manager's
worker owns every study state change; one UI thread refreshes the pages on timers (charts at
``plot_hz``, the scene at ``scene_hz``, status at 2 Hz, study and subject pages at 5 Hz), never
per message; viser's thread pool runs the widgets' callbacks, which only submit actions.
"""

from __future__ import annotations

import functools
import logging
import socket
import ssl
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import viser
from pydantic import ValidationError

from data.config import ConfigError, SubjectParams, SubjectSet, load_model
from data.study.ledger import Ledger, LedgerError
from data.trialfiles.writer import TrialRecorder
from data.wire.geometry import RobotGeometry
from data.wire.keys import Keys, ZenohSettings
from data.wire.session import open_session
from protocols.loader import PROTOCOL_DIR
from ui.actions import (
    ForceSourceOption,
    OpenSession,
)
from ui.dashboard import THEME, TITLE, Dashboard
from ui.lsl_panel import LslPanel
from ui.subject_view import SubjectView

from .access import AccessGate, check_token, harden, is_loopback, new_token
from .console_actions import ConsoleActions
from .controller_client import ControllerClient, ControllerError, ControllerListener
from .export_service import ExportService
from .foxglove_live import HOST as FOXGLOVE_HOST
from .foxglove_live import FoxgloveError, FoxgloveLive
from .link_watch import LinkWatch
from .live import LiveBuffer, frame_pose
from .lsl_bridge import LslHub, LslTrialRecorder
from .pnf_service import PnfService
from .protocol_library import ProtocolLibrary
from .review_service import ReviewService
from .rig_check import RigCheckService, RigCheckSessions
from .scene_paths import ScenePaths
from .study_view import study_view
from .subject_screen import SubjectScreen
from .tls import TlsError, load_tls, serving_tls
from .trial_manager import TrialManager
from .trial_state import Note
from .twin_service import TwinService, load_twins, quality_line, with_subjects

log = logging.getLogger("phri.console")

DEFAULT_SUBJECTS = PROTOCOL_DIR / "subjects" / "virtual_subjects.yaml"
MOUSE_LABEL = "mouse (be the subject)"
NOBODY_LABEL = "nobody (real hand on the F/T sensor)"


class ConsoleError(RuntimeError):
    """The console cannot start (a port in use, a bad file); the message says what."""


@dataclass
class ConsoleOptions:
    """How to run the console."""

    host: str = "127.0.0.1"
    port: int = 8080
    subject_port: int = 8081
    data_dir: Path = Path("phri-data")
    rig: str = "sim"
    zenoh: ZenohSettings = field(default_factory=lambda: ZenohSettings.for_role("console"))
    subjects_file: Path = DEFAULT_SUBJECTS
    plot_hz: float = 15.0
    scene_hz: float = 20.0
    #: Access token of the dashboard. None: none on loopback, a random one (printed at start)
    #: when `host` is any other address. Given: required whatever the host.
    token: str | None = None
    #: [s] between flushes + fsyncs of a trial file: what a crash of the console can lose.
    flush_interval: float = 0.25
    #: PEM certificate (chain) and unencrypted key: both pages over HTTPS. None: plain HTTP.
    tls_cert: Path | None = None
    tls_key: Path | None = None
    #: Lab Streaming Layer: open the state and marker outlets; record the streams these
    #: predicates match with every trial (and any the dashboard switches on); the bound on one
    #: stream [values/s].
    lsl_out: bool = False
    lsl_record: tuple[str, ...] = ()
    lsl_max_values: float = 20_000.0
    #: Port of the live Foxglove WebSocket server on 127.0.0.1 (None: off).
    foxglove_port: int | None = None


def check_port(host: str, port: int, what: str) -> None:
    """ConsoleError naming the flag to change when `host`:`port` cannot be bound ("dashboard"
    or "subject view" for `what`)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            raise ConsoleError(
                f"{what} port {host}:{port} is not free ({exc.strerror}); choose another with "
                f"{'--port' if what == 'dashboard' else '--subject-port'}"
            ) from None


def open_page_server(
    host: str, port: int, what: str, tls: ssl.SSLContext | None = None
) -> viser.ViserServer:
    """A hardened viser server on `host`:`port` for the page `what`, over HTTPS with `tls`
    (ConsoleError if the port is taken)."""
    check_port(host, port, what)
    with serving_tls(host, port, tls):
        server = viser.ViserServer(host=host, port=port, verbose=False)
    harden(server)  # before any client can send a share request
    if server.get_port() != port:  # viser moves to the next free port on a race
        server.stop()
        raise ConsoleError(f"{what} port {port} was taken while starting; choose another")
    return server


class ConsoleApp(ConsoleActions):
    """The whole console; :meth:`start`, then :meth:`close`."""

    def __init__(self, options: ConsoleOptions) -> None:
        self.opt = options
        self.tls = self._load_tls(options)  # first: nothing is opened yet when it fails
        self.keys = Keys(options.rig)
        try:
            self.subjects = load_model(SubjectSet, options.subjects_file)
        except ConfigError as exc:
            raise ConsoleError(str(exc)) from None
        self.data_dir = Path(options.data_dir)
        # The twins fitted in this data folder are offered as force sources beside the file's
        # virtual subjects (a twin replaces a same-named subject of the file).
        twins, self._twin_problems = load_twins(self.data_dir)
        for problem in self._twin_problems:
            log.warning("twin not offered: %s", problem)
        self.subjects = with_subjects(self.subjects, twins)
        try:
            self.ledger = Ledger(self.data_dir)
        except LedgerError as exc:
            raise ConsoleError(str(exc)) from None
        self.protocols = ProtocolLibrary(self.data_dir)
        self.live = LiveBuffer()
        self.session: Any = None
        self.lsl: LslHub | None = None
        self.lsl_panel: LslPanel | None = None
        self.rig_check: RigCheckService | None = None
        self.client: ControllerClient | None = None
        self.manager: TrialManager | None = None
        self.dashboard_server: viser.ViserServer | None = None
        self.subject_server: viser.ViserServer | None = None
        self._quit = threading.Event()
        self._ui_thread: threading.Thread | None = None
        self._selected_subject: str | None = None
        self._recovery_note = ""
        self._resume: tuple[str, str] | None = None
        self.link = LinkWatch(options.rig)
        try:
            given = None if options.token is None else check_token(options.token)
        except ValueError as exc:
            raise ConsoleError(str(exc)) from None
        #: The dashboard's access token (None: not required), and whether it was made here.
        self.token: str | None = given or (None if is_loopback(options.host) else new_token())
        self.token_generated = given is None and self.token is not None
        self.gate: AccessGate | None = None
        self._status_lock = threading.Lock()
        self._listed_version = -1  # the manager snapshot the Review list was made at
        self.foxglove: FoxgloveLive | None = None

    @staticmethod
    def _load_tls(options: ConsoleOptions) -> ssl.SSLContext | None:
        """The pages' SSL context from the options (None: plain HTTP)."""
        if options.tls_cert is None and options.tls_key is None:
            return None
        if options.tls_cert is None or options.tls_key is None:
            given, missing = (
                ("--tls-cert", "--tls-key")
                if options.tls_key is None
                else ("--tls-key", "--tls-cert")
            )
            raise ConsoleError(f"{given} needs {missing} too (the certificate and its key)")
        try:
            return load_tls(options.tls_cert, options.tls_key)
        except TlsError as exc:
            raise ConsoleError(str(exc)) from None

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> None:
        """Recover unfinished trials, connect to the controller, serve both pages."""
        from data.trialfiles.recovery import recover_data_dir

        logging.getLogger("websockets").setLevel(logging.WARNING)

        outcomes = recover_data_dir(self.data_dir, self.ledger, progress=log.info)
        if outcomes:
            self._recovery_note, self._resume = self._recovery_summary(outcomes)
        try:
            self.session = open_session(self.opt.zenoh)
        except ValueError as exc:
            raise ConsoleError(str(exc)) from None
        self.client = ControllerClient(self.session, self.keys, heartbeat_settings=self.opt.zenoh)
        if self.opt.foxglove_port is not None:
            try:
                self.foxglove = FoxgloveLive(self.opt.foxglove_port)
            except FoxgloveError as exc:
                self.close()
                raise ConsoleError(str(exc)) from None
            log.info("Foxglove: ws://%s:%d", FOXGLOVE_HOST, self.foxglove.port)
        self.lsl = self._open_lsl()
        self.manager = TrialManager(
            self.ledger,
            self.client,
            self.protocols,
            self.subjects,
            rig=self.keys.rig,
            extra_metadata={"console": {"data_dir": str(self.data_dir.name)}},
            recorder_factory=(
                functools.partial(TrialRecorder, flush_interval=self.opt.flush_interval)
                if self.lsl is None
                else functools.partial(
                    LslTrialRecorder, hub=self.lsl, flush_interval=self.opt.flush_interval
                )
            ),
        )
        if self.lsl is not None:
            self.manager.add_listener(self.lsl.on_snapshot)
        self.client.listener = ControllerListener(
            on_frame=self._on_frame,
            on_event=self._on_event,
            on_presence=self._on_presence,
        )
        try:
            self.dashboard_server = open_page_server(
                self.opt.host, self.opt.port, "dashboard", self.tls
            )
            self.gate = AccessGate(
                self.dashboard_server, self.token, page="dashboard", theme=THEME, title=TITLE
            )
            self.subject_server = open_page_server(
                self.opt.host, self.opt.subject_port, "subject view", self.tls
            )
        except ConsoleError:
            self.close()
            raise
        from protocols.pnf.settings import SAMPLE_TRANSFORM

        xyz, rpy = SAMPLE_TRANSFORM["xyz"], SAMPLE_TRANSFORM["rpy_deg"]
        presets = {"sample D2 camera (protocols/paths)": ", ".join(f"{v:g}" for v in [*xyz, *rpy])}
        self.dashboard = Dashboard(
            self.dashboard_server,
            self._on_action,
            pnf_presets=presets,
            protocols=self.protocols.names(),
        )
        self.scene = ScenePaths(
            self.dashboard,
            self.protocols,
            self.client.put_mouse,
            self._home_point,
            on_path=None if self.foxglove is None else self.foxglove.set_path,
        )
        self.reviews = ReviewService(
            self.ledger, self.dashboard, self.scene.show_path, self.manager.recording_trial
        )
        self.exports = ExportService(self.data_dir, self.dashboard.export)
        self.twins = TwinService(self.data_dir, self.dashboard.export.twin, self._add_twin)
        self._show_twins()
        self.pnf = PnfService(self.protocols, self.ledger, self.dashboard)
        gui, tabs = self.dashboard_server.gui, self.dashboard.tabs
        self.rig_check = RigCheckService(
            gui,
            tabs,
            lambda: self.client.status,
            self.manager.extra_metadata,
            RigCheckSessions(self.ledger, self.manager.snapshot, self._tell_dashboards),
            self.client.call,
        )
        self.manager.add_listener(self.rig_check.on_snapshot)
        if self.lsl is not None and self.lsl.recorder is not None:
            with self.dashboard.tabs.add_tab("LSL", viser.Icon.WAVE_SINE):
                self.lsl_panel = LslPanel(self.dashboard_server.gui, self._lsl_switch)
            threading.Thread(target=self._lsl_loop, name="phri-console-lsl", daemon=True).start()
        self.subject_screen = SubjectScreen(
            SubjectView(self.subject_server, self.manager.submit_tlx, on_stop=self._subject_stop),
            self.manager,
        )
        self.manager.start()
        self.client.start()
        if self._resume is not None:
            # Resume where the crash left off: open the recovered trial's session. A trial cut
            # short is interrupted in the ledger by now, so its plan slot comes next with a new
            # run; a trial that was complete (the crash hit its TLX) asks for that TLX first.
            subject, session = self._resume
            self.manager.submit(OpenSession(subject, session))
        if self._recovery_note:
            self.manager.submit(Note(self._recovery_note, error=False))
        self._refresh_lists()
        self._ui_thread = threading.Thread(
            target=self._ui_loop, name="phri-console-ui", daemon=True
        )
        self._ui_thread.start()

    @property
    def urls(self) -> tuple[str, str]:
        """The dashboard's and the subject view's URLs."""
        scheme = "https" if self.tls is not None else "http"
        host = f"[{self.opt.host}]" if ":" in self.opt.host else self.opt.host
        return (
            f"{scheme}://{host}:{self.opt.port}",
            f"{scheme}://{host}:{self.opt.subject_port}",
        )

    def close(self) -> None:
        """Stop everything (a running trial is stopped and its file finished)."""
        self._quit.set()
        if self._ui_thread is not None:
            self._ui_thread.join(timeout=3.0)
        if self.rig_check is not None:
            self.rig_check.close()
        if self.manager is not None:
            self.manager.close()
        if self.client is not None:
            self.client.close()
        for srv in (self.dashboard_server, self.subject_server):
            if srv is not None:
                try:
                    srv.stop()
                except Exception:
                    pass
        if self.lsl is not None:
            self.lsl.close()
        if self.foxglove is not None:
            self.foxglove.close()
        if self.session is not None:
            try:
                self.session.close()
            except Exception:
                pass
        self.ledger.close()

    # ---------------------------------------------------------------- link fan-out

    def _open_lsl(self) -> LslHub | None:
        """The LSL outlets and stream recorder the options ask for (None: LSL unused)."""
        if not self.opt.lsl_out and not self.opt.lsl_record:
            return None
        from .lsl_out import LslError, LslOutlets
        from .lsl_record import LslRecorder

        try:
            outlets = LslOutlets(self.keys.rig) if self.opt.lsl_out else None
            recorder = LslRecorder(
                self.opt.lsl_record,
                max_values_per_s=self.opt.lsl_max_values,
                on_note=self._lsl_note,
            )
        except (LslError, ValueError) as exc:
            raise ConsoleError(str(exc)) from None
        recorder.start()
        return LslHub(outlets, recorder)

    def _lsl_note(self, text: str, error: bool) -> None:
        if self.manager is not None:
            self.manager.submit(Note(text, error=error))

    def _lsl_switch(self, name: str, on: bool, client: viser.ClientHandle | None) -> None:
        """The LSL tab's "record with trials" switch (refused to a client without access)."""
        if self.gate is not None and not self.gate.allowed(client):
            return
        assert self.lsl is not None and self.lsl.recorder is not None
        try:
            self.lsl.recorder.set_recording(name, on)
        except ValueError as exc:
            self._notify(client, str(exc))

    def _lsl_loop(self) -> None:
        """The LSL tab's table, once a second."""
        assert self.lsl is not None and self.lsl.recorder is not None
        assert self.lsl_panel is not None
        while not self._quit.wait(1.0):
            try:
                self.lsl_panel.update(self.lsl.recorder.streams())
            except Exception:  # a page closing meanwhile must not end the refresh
                log.exception("LSL tab refresh failed")

    def _on_frame(self, frame: Any) -> None:
        self.live.append(frame)
        if self.rig_check is not None:
            self.rig_check.append(frame)
        if self.foxglove is not None:
            self.foxglove.on_frame(frame)
        if self.lsl is not None:
            self.lsl.on_frame(frame)
        assert self.manager is not None
        self.manager.on_frame(frame)

    def _on_event(self, event: Any) -> None:
        self.link.on_event(event)
        if self.lsl is not None:
            self.lsl.on_event(event)
        assert self.manager is not None
        self.manager.on_event(event)

    def _on_presence(self, present: bool) -> None:
        self.link.on_presence(present)
        if present:  # the arm of this controller, asked off the link's thread
            threading.Thread(
                target=self._load_geometry, name="phri-console-geometry", daemon=True
            ).start()
        assert self.manager is not None
        self.manager.on_presence(present)
        self._refresh_status()  # show it now, not at the next status tick

    def _load_geometry(self) -> None:
        """Ask the controller for its robot geometry and draw the arm with it (the polyline
        stays when the controller has none)."""
        assert self.client is not None
        try:
            reply = self.client.call("robot_geometry", None, timeout=5.0)
            geometry = RobotGeometry.model_validate_json(reply.message)
        except (ControllerError, ValidationError) as exc:
            log.info("no robot geometry from the controller: %s", str(exc)[:200])
            return
        self.dashboard.scene.set_geometry(geometry)
        if self.foxglove is not None:
            self.foxglove.set_geometry(geometry)
        log.info(
            "robot geometry: %s, %d links, %d triangles",
            geometry.model,
            len(geometry.links),
            geometry.triangles,
        )

    def _recovery_summary(self, outcomes: list[Any]) -> tuple[str, tuple[str, str] | None]:
        """The start-up note about recovered files, and the session to resume (the last
        recovered trial's)."""
        parts: list[str] = []
        resume = None
        for o in outcomes:
            trial = self.ledger.trial(o.trial_id) if o.trial_id is not None else None
            name = Path(o.path).name
            if trial is not None:
                name = f"{trial.subject_id} {trial.session_id} run-{trial.run or 0:02d}"
                resume = (trial.subject_id, trial.session_id)
            if o.report is not None:
                parts.append(
                    f"{name}: {o.report.frames} frames ({o.report.kept_seconds:.1f} s) kept, "
                    f"trial {o.status or 'not in the ledger'}"
                )
            else:
                parts.append(f"{name}: not recovered ({o.error})")
        ok = sum(1 for o in outcomes if o.report is not None)
        note = (
            f"start-up recovery: {ok} of {len(outcomes)} unfinished trial file(s) recovered - "
            + "; ".join(parts)
        )
        if resume is not None:
            note += (
                f". Session {resume[0]} {resume[1]} reopened: a TLX still owed is asked for, "
                "then its first trial not done comes next."
            )
        return note, resume

    # ---------------------------------------------------------------- dashboards

    def _home_point(self) -> tuple[float, float, float] | None:
        """The robot's home point the controller reports (None before its first status)."""
        status = self.client.status
        return status.home_point if status is not None else None

    def _tell_dashboards(self, title: str, text: str) -> None:
        """A notice on every dashboard open now that holds the access token (a locked page
        sees its prompt only); not a refusal: yellow, it closes itself."""
        for client in self.dashboard_server.get_clients().values():
            if self.gate is not None and not self.gate.allowed(client):
                continue
            try:
                client.add_notification(title, text, color="yellow", auto_close_seconds=15.0)
            except Exception:  # the tab closed meanwhile
                pass

    def _add_twin(self, twin: SubjectParams) -> None:
        """A twin just fitted: offered as a force source from now on (it replaces the
        subject's previous twin)."""
        self.subjects = with_subjects(self.subjects, [twin])
        if self.manager is not None:
            self.manager.subjects = self.subjects
        self._show_twins()

    def _show_twins(self) -> None:
        twins = [s for s in self.subjects.subjects if s.provenance is not None]
        self.dashboard.export.twins([quality_line(t) for t in twins], self._twin_problems)

    def _force_options(self) -> list[ForceSourceOption]:
        subjects = [
            ForceSourceOption(f"virtual subject {s.name}", "subject", s.name)
            for s in self.subjects.subjects
        ]
        return [
            *subjects,
            ForceSourceOption(MOUSE_LABEL, "mouse"),
            ForceSourceOption(NOBODY_LABEL, "none"),
        ]

    # ---------------------------------------------------------------- UI refresh

    def _refresh_lists(self) -> None:
        self.protocols.reload()
        names = self.protocols.names()
        self.dashboard.pnf.set_protocols(names, preferred=_preferred_timing(names))
        self.dashboard.export.set_subjects(self.ledger.subjects())

    def _ui_loop(self) -> None:
        next_plot = next_scene = next_status = next_study = 0.0
        plot_dt, scene_dt = 1.0 / self.opt.plot_hz, 1.0 / self.opt.scene_hz
        seen_scene = -1
        while not self._quit.is_set():
            now = time.monotonic()
            try:
                reviewing = self.reviews.active
                if now >= next_plot:
                    next_plot = now + plot_dt
                    if reviewing:
                        self.reviews.tick(now)
                    else:
                        # Every tick, new samples or not: the x axis is relative to now, so a
                        # stream that stops slides away and is marked as silent, in a trial
                        # or not (the controller streams every tick; one lost in a trial
                        # interrupts it, and the charts must still say they are not live).
                        self.dashboard.plots.update(
                            self.live.window(), self.live.now(), self.live.silent_for()
                        )
                if now >= next_scene:
                    next_scene = now + scene_dt
                    frame = self.live.latest
                    self.subject_screen.feedback(frame)
                    if not reviewing and frame is not None and self.live.version != seen_scene:
                        seen_scene = self.live.version
                        self.dashboard.scene.show_pose(frame_pose(frame))
                if now >= next_status:
                    next_status = now + 0.1  # the banner; the table goes at 2 Hz
                    self._refresh_status()
                if now >= next_study:
                    next_study = now + 0.2
                    self._refresh_study()
            except Exception:
                log.exception("UI refresh failed")
            self._quit.wait(0.01)

    def _refresh_status(self) -> None:
        c = self.client
        assert c is not None
        with self._status_lock:
            snap = self.manager.snapshot() if self.manager else None
            self.dashboard.status.show(self.link.status_info(c, snap, self.live.latest))

    def _refresh_study(self) -> None:
        m = self.manager
        assert m is not None
        snap = m.snapshot()
        if snap.version != self._listed_version:  # a trial may have ended: list it in Review
            self._listed_version = snap.version
            self.reviews.refresh_list()
        view = study_view(
            snap,
            self.ledger,
            self.protocols.names(),
            self._force_options(),
            self._selected_subject,
            self.link.readiness(self.client, self.live.latest),
            self.subject_screen.presence(),
        )
        self.dashboard.study.show(view)
        self.dashboard.export.set_subjects(view.subjects)
        latest = self.live.latest
        self.subject_screen.update(snap, latest is not None and latest.trial_state == "holding")
        self.scene.update(snap, latest, self.reviews.active)


def _preferred_timing(names: list[str]) -> str | None:
    for n in names:
        if n.startswith("pnf") and not n.startswith("pnf_upload"):
            return n
    return names[0] if names else None
