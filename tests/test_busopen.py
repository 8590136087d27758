"""Bus construction once: python-can's options, the config's bus section as default, one error type."""

from __future__ import annotations

import argparse
import dataclasses
import pickle

import can
import pytest

from hilbridge.busopen import (
    BusSettings,
    OneLineErrorParser,
    add_bus_arguments,
    open_bus,
    open_bus_from_config,
    settings_from_config,
    settings_from_namespace,
)
from hilbridge.config import BusConfig
from hilbridge.errors import BusError, BusOpenError, HilbridgeError

BUS = BusConfig(interface="virtual", channel="from-config", bitrate_bit_per_s=500_000)


def parse(*argv: str) -> argparse.Namespace:
    p = OneLineErrorParser(prog="t")
    add_bus_arguments(p)
    return p.parse_args(list(argv))


def test_nothing_given_is_the_configs_bus():
    assert settings_from_namespace(parse(), BUS) == BusSettings("virtual", "from-config", 500_000)


def test_python_can_options_as_python_can_names_them():
    s = settings_from_namespace(parse("-i", "udp_multicast", "-c", "239.74.163.2", "--fd", "--data-bitrate", "2000000",
                                      "--bus-kwargs", "port=43113", "hop_limit=2"), BUS)
    assert (s.interface, s.channel, s.bitrate) == ("udp_multicast", "239.74.163.2", 500_000)
    assert s.bus_kwargs() == {"interface": "udp_multicast", "channel": "239.74.163.2", "bitrate": 500_000,
                              "fd": True, "data_bitrate": 2_000_000, "port": 43113, "hop_limit": 2}


def test_bitrate_option_wins_and_timing_replaces_the_configs_bitrate(capsys):
    assert settings_from_namespace(parse("--bitrate", "250000"), BUS).bitrate == 250_000
    s = settings_from_namespace(parse("--timing", "f_clock=8000000", "tseg1=5", "tseg2=2", "sjw=2", "brp=2",
                                      "nof_samples=1"), BUS)
    capsys.readouterr()  # python-can's --timing action prints the timing it parsed
    assert s.bitrate is None
    timing = dict(s.kwargs)["timing"]
    assert isinstance(timing, can.BitTiming) and timing.bitrate == 500_000


def test_settings_are_picklable_for_worker_processes():
    s = settings_from_namespace(parse("--bus-kwargs", "receive_own_messages=False"), BUS)
    assert pickle.loads(pickle.dumps(s)) == s


def test_usage_error_is_one_line(capsys):
    with pytest.raises(SystemExit) as info:
        parse("--interface", "bogus")
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("t: error: argument -i/--interface: invalid choice: 'bogus'")


def test_virtual_buses_from_the_config_meet(request):
    bus_cfg = dataclasses.replace(BUS, channel=f"busopen-{request.node.nodeid}")
    with open_bus_from_config(bus_cfg) as a, open_bus(settings_from_config(bus_cfg)) as b:
        a.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        msg = b.recv(1.0)
    assert msg is not None and msg.arbitration_id == 0x123


def test_interface_typo_in_the_config_names_key_and_file():
    with pytest.raises(BusOpenError) as info:
        settings_from_config(dataclasses.replace(BUS, interface="virtul"), source="configs/x.yaml")
    text = str(info.value)
    assert text.startswith("unknown python-can interface 'virtul' (bus.interface of configs/x.yaml)")
    assert "socketcan" in text and "virtual" in text


def test_missing_device_is_a_bus_open_error_with_the_cause():
    with pytest.raises(BusOpenError) as info:
        open_bus(BusSettings("socketcan", "vcan9"))
    err = info.value
    assert isinstance(err, BusError) and isinstance(err, HilbridgeError) and isinstance(err, OSError)
    assert isinstance(err.__cause__, OSError)
    assert str(err).startswith("cannot open the socketcan bus on channel 'vcan9': OSError: ")


def test_bad_option_value_is_a_bus_open_error():
    # python-can checks the port before it loads the backend: a ValueError of its own
    with pytest.raises(BusOpenError, match=r"udp_multicast bus on channel '239.74.163.2': ValueError: Port config"):
        open_bus(BusSettings("udp_multicast", "239.74.163.2", kwargs=(("port", "abc"),)))
