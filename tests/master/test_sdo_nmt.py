"""Scripted SDO and NMT conversations, byte for byte against CiA 301 (no bus)."""

from __future__ import annotations

import pytest

from hilbridge.errors import ProtocolError, SdoAbortError, SdoTimeoutError, UnknownObjectError
from hilbridge.master.network import Network
from hilbridge.master.nmt import NmtMaster
from hilbridge.master.sdo_client import SdoClient
from hilbridge.protocol.constants import NmtCommand

from .scripted import ScriptedBus, rx, tx

N = 3
RX, TX = 0x600 + N, 0x580 + N


def run(script, fn, *, timeout_s=0.3):
    with ScriptedBus(script) as bus, Network(bus) as net:
        sdo = SdoClient(net, N, timeout_s=timeout_s)
        try:
            return fn(sdo)
        finally:
            sdo.close()
            bus.assert_done()


def test_expedited_upload_u32():
    script = [tx(RX, "4000100000000000"), rx(TX, "4300100092010200")]
    assert run(script, lambda s: s.read_uint(0x1000, 0)) == 0x00020192


def test_expedited_upload_u16_and_signed():
    script = [tx(RX, "4041600000000000"), rx(TX, "4B41600037020000"),
              tx(RX, "4022200000000000"), rx(TX, "4B222000FEFF0000")]
    assert run(script, lambda s: (s.read_uint(0x6041), s.read_int(0x2022))) == (0x0237, -2)


def test_read_takes_signedness_from_the_dictionary():
    # 0x2022 joint torque is INTEGER16 in the EDS, 0x6041 statusword UNSIGNED16
    script = [tx(RX, "4022200000000000"), rx(TX, "4B222000FEFF0000"),
              tx(RX, "4041600000000000"), rx(TX, "4B416000FEFF0000")]
    assert run(script, lambda s: (s.read(0x2022), s.read(0x6041))) == (-2, 0xFFFE)


def test_read_drops_padding_of_a_server_that_answers_four_bytes():
    # expedited, size not indicated (0x42): 4 data bytes for an INTEGER16 object
    script = [tx(RX, "4022200000000000"), rx(TX, "42222000FEFFFFFF")]
    assert run(script, lambda s: s.read(0x2022)) == -2


def test_read_of_too_few_bytes_is_an_error():
    script = [tx(RX, "4076600000000000"), rx(TX, "4F76600001000000")]  # 1 byte for UNSIGNED32
    with pytest.raises(ProtocolError, match=r"node 3: 0x6076:00 .* answered 1 byte\(s\), the dictionary says 4"):
        run(script, lambda s: s.read(0x6076))


def test_expedited_download_sizes_from_the_dictionary():
    # INTEGER8, UNSIGNED16, UNSIGNED32: the command byte (0x2F, 0x2B, 0x23) says the size
    script = [
        tx(RX, "2F6060000A000000"), rx(TX, "6060600000000000"),
        tx(RX, "2F606000FE000000"), rx(TX, "6060600000000000"),
        tx(RX, "2B72600088130000"), rx(TX, "6072600000000000"),
        tx(RX, "2300140183010080"), rx(TX, "6000140100000000"),
    ]
    def go(s):
        s.write(0x6060, 0, 10)
        s.write(0x6060, 0, -2)  # signed: two's complement in one byte
        s.write(0x6072, 0, 5000)
        s.write(0x1400, 1, 0x80000183)
    run(script, go)


def test_raw_download_of_an_object_outside_the_dictionary():
    script = [tx(RX, "2300141A83010080"), rx(TX, "6000141A00000000")]
    run(script, lambda s: s.download(0x1400, 0x1A, (0x80000183).to_bytes(4, "little")))


def test_object_missing_from_the_dictionary_is_named_and_nothing_is_sent():
    with pytest.raises(UnknownObjectError) as info:
        run([], lambda s: s.write(0x1400, 0x1A, 1))
    assert isinstance(info.value, LookupError)
    assert str(info.value).startswith("node 3: object 0x1400:1A is not in its object dictionary")
    with pytest.raises(UnknownObjectError, match="node 3: object 0x4321:00"):
        run([], lambda s: s.read(0x4321))


def test_value_outside_the_type_is_refused_before_sending():
    with pytest.raises(ProtocolError, match=r"node 3: 0x6072:00 \(Max torque\): 65536 does not fit .* 0..65535"):
        run([], lambda s: s.write(0x6072, 0, 0x10000))
    with pytest.raises(ProtocolError, match=r"-129 does not fit its type \(8-bit signed, -128..127\)"):
        run([], lambda s: s.write(0x6060, 0, -129))


def test_string_object_needs_upload():
    with pytest.raises(ProtocolError, match="0x1008:00 .* is not an integer object"):
        run([], lambda s: s.read(0x1008))


def test_segmented_upload_device_name():
    name = b"hilbridge joint"  # 15 bytes: segments of 7, 7, 1
    script = [
        tx(RX, "4008100000000000"), rx(TX, "410810000F000000"),
        tx(RX, "6000000000000000"), rx(TX, "00" + name[:7].hex()),
        tx(RX, "7000000000000000"), rx(TX, "10" + name[7:14].hex()),
        tx(RX, "6000000000000000"), rx(TX, "0D" + name[14:].hex() + "000000000000"),
    ]
    assert run(script, lambda s: s.upload(0x1008, 0)) == name


def test_segmented_download():
    data = bytes(range(1, 11))  # 10 bytes: 7 + 3
    script = [
        tx(RX, "210020000A000000"), rx(TX, "6000200000000000"),
        tx(RX, "00" + data[:7].hex()), rx(TX, "2000000000000000"),
        tx(RX, "19" + data[7:].hex() + "00000000"), rx(TX, "3000000000000000"),
    ]
    run(script, lambda s: s.download(0x2000, 0, data))


def test_server_abort_names_node_object_code():
    script = [tx(RX, "4034120500000000"), rx(TX, "8034120500000206")]
    with pytest.raises(SdoAbortError) as info:
        run(script, lambda s: s.upload(0x1234, 5))
    e = info.value
    assert (e.node_id, e.index, e.subindex, e.code) == (N, 0x1234, 5, 0x06020000)
    assert "node 3" in str(e) and "0x1234:05" in str(e) and "0x06020000" in str(e)
    assert "does not exist" in str(e)


def test_wrong_toggle_aborts_locally():
    script = [
        tx(RX, "4008100000000000"), rx(TX, "410810000F000000"),
        tx(RX, "6000000000000000"), rx(TX, "10" + b"abcdefg".hex()),  # toggle 1 instead of 0
        tx(RX, "8008100000000305"),  # client abort, 0x05030000 toggle bit
    ]
    with pytest.raises(SdoAbortError) as info:
        run(script, lambda s: s.upload(0x1008, 0))
    assert info.value.code == 0x05030000


def test_timeout_sends_abort_and_raises():
    script = [tx(RX, "4000100000000000"), tx(RX, "8000100000000405")]
    with pytest.raises(SdoTimeoutError) as info:
        run(script, lambda s: s.upload(0x1000, 0), timeout_s=0.05)
    assert isinstance(info.value, TimeoutError)
    assert info.value.node_id == N and info.value.index == 0x1000


def test_answer_to_other_object_is_not_taken():
    """An answer naming another object is never this transfer's: dropped, and without the right
    one the transfer times out (0x05040000), saying what came instead."""
    script = [tx(RX, "4000100000000000"), rx(TX, "4318100001000000"),
              tx(RX, "8000100000000405")]  # 0x05040000 timeout, LE
    with pytest.raises(SdoTimeoutError) as info:
        run(script, lambda s: s.upload(0x1000, 0), timeout_s=0.05)
    assert info.value.index == 0x1000 and "an answer for 0x1018:00 came instead" in str(info.value)


def test_late_answer_of_a_timed_out_transfer_is_dropped():
    """A slow server answers a transfer after the client gave up on it: that late answer (here
    the device type, then an abort of it) comes before the next transfer's own and is dropped,
    neither taken for the next answer nor its abort code for the next object's."""
    late = "4300100092010200"  # 0x1000 device type, the answer to the timed-out upload
    script = [tx(RX, "4000100000000000"), tx(RX, "8000100000000405"),
              tx(RX, "4018100100000000"), rx(TX, late), rx(TX, "8000100000000405"), rx(TX, "43181001110A0000")]

    def go(sdo):
        with pytest.raises(SdoTimeoutError):
            sdo.upload(0x1000, 0)
        sdo.timeout_s = 0.5
        return sdo.read(0x1018, 1), sdo.late_answers

    assert run(script, go, timeout_s=0.05) == (0x0A11, 2)


def test_nmt_commands_and_bootup_wait():
    script = [
        tx(0x000, "8200"), rx(0x701, "00"), rx(0x702, "00"),
        tx(0x000, "0102"), rx(0x702, "05"),
        tx(0x000, "8001"),
    ]
    with ScriptedBus(script) as bus, Network(bus) as net:
        nmt = NmtMaster(net, [1, 2])
        nmt.command(NmtCommand.RESET_COMMUNICATION)
        assert nmt.wait_bootup([1, 2], 1.0) == {1, 2}
        nmt.command(NmtCommand.START, 2)
        assert nmt.wait_state(2, 5, 1.0)
        nmt.command(NmtCommand.PRE_OPERATIONAL, 1)
        assert nmt.wait_bootup([3], 0.02) == frozenset()
        nmt.close()
        bus.assert_done()
