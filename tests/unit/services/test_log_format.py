"""The log format prints a service's structured fields (robot, service, segments) and keeps the time first."""

from __future__ import annotations

import logging
import re

from services.log_format import FieldsFormatter


def _record(**extra) -> logging.LogRecord:
    record = logging.LogRecord("clarke.service", logging.WARNING, __file__, 1, "segment %d: holding", (2,), None)
    for name, value in extra.items():
        setattr(record, name, value)
    return record


def test_a_service_record_shows_its_fields():
    line = FieldsFormatter().format(_record(robot="demo", service="bridge", segments="0-3"))
    assert re.match(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} WARNING clarke.service \[bridge demo/0-3\]: "
                    r"segment 2: holding$", line), line


def test_a_plain_record_prints_as_before():
    line = FieldsFormatter().format(_record())
    assert line.endswith("WARNING clarke.service: segment 2: holding") and "[" not in line
