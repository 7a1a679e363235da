"""The Export tab's service: one subject's archive, or the whole study's with its report.

The study export writes every subject into one BIDS-like zip (:func:`data.study.export.
export_study`), analyses it as `phri analyze` would (:func:`data.analysis.recorded.analyze`:
Tables I/II, Figs. 3-5, the statistics) and sends the zip and the self-contained
``report.html`` to the client that asked. Progress and the outcome show in the panel.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import viser

log = logging.getLogger("phri.console.export")


class ExportService:
    """Exports from the data folder `data_dir` into its ``exports/``, shown in `panel`
    (the dashboard's ExportPanel)."""

    def __init__(self, data_dir: Path, panel: Any) -> None:
        self.data_dir = data_dir
        self.panel = panel

    def _send(self, client: viser.ClientHandle | None, path: Path) -> int:
        content = path.read_bytes()
        if client is not None:
            client.send_file_download(path.name, content, save_immediately=True)
        return len(content)

    def subject(self, client: viser.ClientHandle | None, subject_id: str | None) -> None:
        """Export one subject and send its zip."""
        from data.study.export import ExportError, export_subject

        if subject_id is None:
            self.panel.say("pick a subject first", error=True)
            return
        try:
            result = export_subject(self.data_dir, subject_id, progress=log.info)
        except (ExportError, OSError) as exc:
            self.panel.say(str(exc), error=True)
            return
        size = self._send(client, Path(result.path))
        note = f"; skipped: {len(result.skipped)}" if result.skipped else ""
        self.panel.say(f"{Path(result.path).name}: {size} bytes{note}")

    def study(self, client: viser.ClientHandle | None) -> None:
        """Export every subject as one zip, analyse it, and send the zip and report.html."""
        from data.analysis.recorded import AnalysisError, analyze
        from data.study.export import ExportError, export_study

        self.panel.say("exporting every subject...")
        try:
            result = export_study(self.data_dir, progress=log.info)
        except (ExportError, OSError) as exc:
            self.panel.say(str(exc), error=True)
            return
        archive = Path(result.path)
        size = self._send(client, archive)
        self.panel.say(f"{archive.name}: {size} bytes; analysing {len(result.trials)} trials...")
        out = archive.parent / "study-report"
        try:
            analysis = analyze(archive, out, progress=log.info)
        except (AnalysisError, ValueError, OSError) as exc:
            self.panel.say(f"{archive.name} sent ({size} bytes); no report: {exc}", error=True)
            return
        self._send(client, out / "report.html")
        left = len(analysis.loaded.skipped)
        self.panel.say(
            f"{archive.name} ({size} bytes) and report.html sent: "
            f"{len(analysis.loaded.series)} trials analysed, {left} left out (see the report)"
        )
