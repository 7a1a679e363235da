"""The console's protocol library: a lab's protocol file that does not validate is not offered,
and the console's log says which file and which field, once per file and error."""

from __future__ import annotations

import logging

import pytest

from server.protocol_library import ProtocolLibrary
from tests.console_support import write_short_protocol


def test_a_bad_protocol_file_is_named_in_the_log_once(
    tmp_path, caplog: pytest.LogCaptureFixture
) -> None:
    write_short_protocol(tmp_path, name="good_line")
    bad = write_short_protocol(tmp_path, name="bad_line", settle=20.0)  # settle <= 10 s
    caplog.set_level(logging.WARNING, logger="phri.console.protocols")
    library = ProtocolLibrary(tmp_path, include_shipped=False)
    assert library.names() == ["good_line"]
    assert list(library.errors) == [str(bad)] and "settle" in library.errors[str(bad)]
    warnings = [r.getMessage() for r in caplog.records]
    assert len(warnings) == 1 and str(bad) in warnings[0] and "settle" in warnings[0]
    library.reload()  # the same error again: not logged again
    assert len(caplog.records) == 1
    write_short_protocol(tmp_path, name="bad_line", settle=2.0)  # mended
    library.reload()
    assert library.names() == ["bad_line", "good_line"] and not library.errors
    assert len(caplog.records) == 1
