"""The protocol name the PNF panel suggests for an uploaded file."""

from __future__ import annotations

import pytest

from ui.pnf_panel import protocol_name_for


@pytest.mark.parametrize(
    ("file_name", "expected"),
    [
        ("pnf_d2_wrist.csv", "pnf_d2_wrist"),
        ("PNF-D1 left.json", "PNF-D1_left"),
        ("pnfoo.csv", "pnf_pnfoo"),
        ("wrist track (1).csv", "pnf_wrist_track_1"),
        ("../../etc/passwd", "pnf_path"),
        (".csv", "pnf_path"),
        ("x" * 100 + ".csv", "pnf_" + "x" * 60),
    ],
)
def test_names_are_safe_and_prefixed_once(file_name: str, expected: str) -> None:
    assert protocol_name_for(file_name) == expected
