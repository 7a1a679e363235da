"""The guide's screenshots: each name is taken by one browser test of the console.

`tests.console_support.screenshot(page, name)` saves a screenshot under test-artifacts/; for a
name listed here it also saves it as docs/assets/screenshots/<name>.png, the picture the user
guide shows. So every picture in the guide is written by the browser test named here and shows
the console of the release that ran it. tests/test_docs.py checks that every picture the guide
references is listed here, exists, and is taken by the named test.

To make the pictures again, run the test files named here, one at a time, e.g.
``python -m pytest tests/test_console_session.py``.
"""

from __future__ import annotations

from pathlib import Path

#: Where the guide's pictures are kept (committed with the guide).
GUIDE_SCREENSHOT_DIR = Path(__file__).resolve().parents[1] / "docs" / "assets" / "screenshots"

#: screenshot name -> (test file under tests/, the test or fixture function that takes it)
GUIDE_SCREENSHOTS: dict[str, tuple[str, str]] = {
    "dashboard_start": ("test_console_session.py", "first_trial"),
    "dashboard_running": ("test_console_session.py", "first_trial"),
    "subject_running": ("test_console_session.py", "first_trial"),
    "subject_tlx": ("test_console_session.py", "first_trial"),
    "subject_tlx_done": ("test_console_session.py", "first_trial"),
    "dashboard_review": ("test_console_session.py", "test_review_and_export"),
    "pnf_preview": ("test_console_session.py", "test_pnf_bad_files_then_sample_trial"),
    "pnf_error_units": ("test_console_session.py", "test_pnf_bad_files_then_sample_trial"),
    "dashboard_pnf_running": ("test_console_session.py", "test_pnf_bad_files_then_sample_trial"),
    "security_token_modal": (
        "test_console_security.py",
        "test_dashboard_asks_for_the_token_subject_page_has_no_controls",
    ),
    "integrity_after_abort": (
        "test_console_integrity.py",
        "test_one_subject_per_trial_practice_apart_and_the_buttons_through_a_session",
    ),
    "integrity_skip_confirm": (
        "test_console_integrity.py",
        "test_one_subject_per_trial_practice_apart_and_the_buttons_through_a_session",
    ),
    "integrity_session_complete": (
        "test_console_integrity.py",
        "test_one_subject_per_trial_practice_apart_and_the_buttons_through_a_session",
    ),
    "rig_check_payload_confirm": (
        "test_console_stop.py",
        "test_the_payload_moves_the_wrist_only_when_confirmed_and_stop_ends_it",
    ),
    "rig_check_filter": (
        "test_console_stop.py",
        "test_the_filter_and_the_dry_run_from_the_rig_check_tab",
    ),
    "rig_check_dry_run_confirm": (
        "test_console_stop.py",
        "test_the_filter_and_the_dry_run_from_the_rig_check_tab",
    ),
    "integrity_subject_screen_closed": (
        "test_console_integrity.py",
        "test_one_subject_per_trial_practice_apart_and_the_buttons_through_a_session",
    ),
}


def guide_copy(name: str) -> Path | None:
    """Where the guide keeps the screenshot `name`, or None when the guide does not show it."""
    if name not in GUIDE_SCREENSHOTS:
        return None
    return GUIDE_SCREENSHOT_DIR / f"{name}.png"
