"""Rig file and bus option parsing: the shipped example, and one-line errors naming file, key,
found and expected."""

from __future__ import annotations

import math
import tomllib

import pytest

from rig.config import RigConfigError, bus_settings, default_rig_path, load_rig, rig_from_dict


def _raw():
    return tomllib.loads(default_rig_path().read_text())


def test_example_rig_file_loads_with_documented_units(cfg):
    assert cfg.name == "lab-rig"
    assert [ax.node_id for ax in cfg.axes] == [1, 2, 3]
    # 3200 counts per rev on a 20 mm/rev screw: 160000 counts per metre
    assert cfg.heave.counts_per_unit == pytest.approx(3200 / 0.02)
    assert cfg.roll.counts_per_unit == pytest.approx(16384 / (2 * math.pi))
    assert cfg.timing.heartbeat_timeout_s < 2 * cfg.timing.heartbeat_period_s
    assert cfg.bus.interface == "socketcan"


@pytest.mark.parametrize("mutate, key, expected", [
    (lambda d: d["heave"].update(node_idd=4), "heave.node_idd", "did you mean node_id?"),
    (lambda d: d.pop("deck"), "deck", "a table"),
    (lambda d: d["heave"].update(travel=[0.3, 0.1]), "heave.travel", "min < max"),
    (lambda d: d["pitch"].update(node_id=2), "pitch.node_id", "different"),
    (lambda d: d["timing"].update(heartbeat_timeout_s=0.25), "timing.heartbeat_timeout_s", "less than two heartbeat periods"),
    (lambda d: d["roll"].update(horn_zero_dir=[1.0, 0.0, 0.0]), "roll.horn_zero_dir", "perpendicular"),
    (lambda d: d["heave"].update(homing_method=99), "heave.homing_method", "one of 17, 18, 35, 37"),
    (lambda d: d["bus"].update(interface="can4linux"), "bus.interface", "one of socketcan, pcan, slcan, virtual"),
    (lambda d: d["deck"].update(neutral_heave_m=0.5), "deck.neutral_heave_m", "within deck.heave_m"),
    (lambda d: d["roll"].update(velocity_max=-1.0), "roll.velocity_max", "> 0"),
])
def test_bad_rig_file_names_the_key_and_what_was_expected(mutate, key, expected):
    d = _raw()
    mutate(d)
    with pytest.raises(RigConfigError) as e:
        rig_from_dict(d, "lab.toml")
    msg = str(e.value)
    assert msg.startswith(f"lab.toml: {key}: found "), msg
    assert expected in msg and "\n" not in msg


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(RigConfigError, match="cannot read the file"):
        load_rig(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(RigConfigError, match="not valid TOML"):
        load_rig(bad)


@pytest.mark.parametrize("iface, channel, bitrate, key", [
    ("socketcan", "can0", 500_000, None), ("pcan", "PCAN_USBBUS1", 1_000_000, None),
    ("slcan", "/dev/ttyACM0", 250_000, None), ("virtual", "x", 500_000, None),
    ("kvaser", "0", 500_000, "--interface"), ("socketcan", "", 500_000, "--channel"),
    ("socketcan", "can0", 5, "--bitrate"), ("pcan", "PCAN_USBBUS1", True, "--bitrate"),
])
def test_bus_options(iface, channel, bitrate, key):
    if key is None:
        b = bus_settings(iface, channel, bitrate)
        assert (b.interface, b.channel, b.bitrate) == (iface, channel, bitrate)
    else:
        with pytest.raises(RigConfigError, match=f"^{key}"):
            bus_settings(iface, channel, bitrate)
