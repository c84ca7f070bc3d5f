"""A CANopen start-up that must fail: an SDO refused by a drive names node, object and abort code.

Its own module, so that the system of test_canopen_hil.py (its drives and bridge on the same
vcan interface) is gone when this one starts.
"""

from __future__ import annotations

import json

import pytest

from canopen_system import DRIVES, F, CanopenSystem

# The CANopen HIL (marker canopen_vm) runs in the VM with the other vcan tests (bin/test); alone:
# .ci/vm/run-in-vm.sh out/vm -- .venv/bin/python -m pytest tests/vcan -m canopen_vm -v -s
pytestmark = [pytest.mark.vcan, pytest.mark.canopen_vm]


def test_an_sdo_refusal_is_a_start_up_error_naming_node_index_and_abort_code(tmp_path, vcan_interface, candump_path):
    request = {"sdo_abort": {"node": [1, 3], "index": 0x6060, "abort_code": 0x06090030}}
    s = CanopenSystem(tmp_path, vcan_interface, candump_path, chain=False, sim_drive_faults=json.dumps(request))
    try:
        code = s.bridge.wait(timeout=60 + 20 * F)
        log = s.procs.log(s.bridge)
    finally:
        s.close()
    node = next(n for n, d in DRIVES.items() if (d.segment, d.joint) == (1, 3))
    line = next((x for x in log.splitlines() if "abort code" in x), "")
    print(f"SDO refusal: exit {code}: {line.strip()}")
    assert code != 0
    assert f"S1J3 (node {node})" in line and "0x6060" in line and "0x06090030" in line, log[-2000:]
