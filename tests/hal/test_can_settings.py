"""``[backends.can]`` parsing and the bus budget (hal.md 3.1)."""

import pytest

from hal.can_settings import CanSettingsError, frame_bits, parse_can_settings
from robots import load_robot
from tests.hal.can_tables import panda_can


PANDA_JOINTS = load_robot("panda").joint_names


def parse(table):
    return parse_can_settings(table, PANDA_JOINTS, "panda.toml")


def test_the_panda_table_parses_in_joint_order():
    s = parse(panda_can())
    assert [m.joint for m in s.motors] == list(PANDA_JOINTS)
    assert [m.bus for m in s.motors] == ["can0", "can0", "can1", "can1", "can2", "can2", "can2"]
    assert (s.motors[1].direction, s.motors[3].zero_offset, s.motors[6].gear_ratio) == (-1, -1.5, 2.0)
    assert [m.reply_length for m in s.motors] == [8, 8, 8, 8, 6, 6, 7]


def test_frame_lengths_of_hal_md():
    assert (frame_bits(8), frame_bits(6)) == (135, 115)  # worst-case stuffing: 111 + 24, 95 + 20


def test_three_8_byte_motors_on_a_bus_are_refused_with_the_arithmetic():
    table = panda_can()
    table["motors"][2]["bus"] = "can0"  # joints 1-3 on can0, all answering with 8 bytes
    with pytest.raises(CanSettingsError) as err:
        parse(table).check_bus_load(1000.0)
    msg = str(err.value)
    assert msg.startswith("panda.toml: backends.can.motors: bus can0: 3 motors")
    assert "(135 + 135) + (135 + 135) + (135 + 135) = 810 bits at 1000000 bit/s = 810 us of every 1000 us" in msg
    assert "81.0 % load" in msg and "expected at most 80 %" in msg
    parse(table).check_bus_load(500.0)  # the same layout at 500 Hz: 40.5 %


def test_the_panda_layout_fits():
    loads = [b.load for b in parse(panda_can()).bus_loads(1000.0)]
    assert loads == pytest.approx([0.54, 0.54, 0.76])


@pytest.mark.parametrize("change, message", [
    (lambda t: t["motors"][0].update(id=0), r"backends.can.motors\[0\].id: expected 0..2047 other than master_id 0, got 0"),
    (lambda t: t["motors"][1].update(id=1), r"backends.can.motors\[1\].id: 1 is already used on bus 'can0'"),
    (lambda t: t["motors"][0].update(bus="can9"), r"motors\[0\].bus: expected one of \['can0', 'can1', 'can2'\]"),
    (lambda t: t["motors"][0].update(direction=2), r"motors\[0\].direction: expected 1 or -1, got 2"),
    (lambda t: t["motors"][0].update(gear_ratio=0), r"motors\[0\].gear_ratio: expected a positive number, got 0.0"),
    (lambda t: t["motors"][0].update(reply_length=5), r"motors\[0\].reply_length: expected one of \(6, 7, 8\), got 5"),
    (lambda t: t["motors"][0].update(ranges="ak99"), r"motors\[0\].ranges: expected one of \['ak80_64', 'ak80_9'\]"),
    (lambda t: t["motors"][0].update(joint="elbow"), r"motors\[0\].joint: expected one of \['panda_joint1'"),
    (lambda t: t["motors"].pop(), r"backends.can.motors: expected a motor for every joint, missing \['panda_joint7'\]"),
    (lambda t: t["ranges"]["ak80_9"].update(t=[18.0, -18.0]), r"ranges.ak80_9.t: expected \[lo, hi\] with lo < hi"),
    (lambda t: t["buses"][0].update(bitrate=2_000_000), r"buses\[0\].bitrate: expected 1..1000000 bit/s"),
    (lambda t: t["buses"][0].update(interface=3), r"buses\[0\].interface: expected str, got 3"),
    (lambda t: t.update(spare=1), r"backends.can: unknown fields \['spare'\]"),
])
def test_errors_name_the_field_the_value_and_what_was_expected(change, message):
    table = panda_can()
    change(table)
    with pytest.raises(CanSettingsError, match=r"^panda.toml: .*" + message):
        parse(table)
