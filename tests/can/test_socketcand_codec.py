"""The sans-IO socketcand codec: socketcand's and python-can's own forms, round trips, streams split at every byte,
garbage and oversize elements (one typed error each, resync at the next '<'), a bounded buffer."""

from __future__ import annotations

import can
import pytest
from can.interfaces.socketcand.socketcand import (
    convert_ascii_message_to_can_message,
    convert_can_message_to_ascii_message,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.obd2.errors import SocketcandFramingError, SocketcandProtocolError, SocketcandSyntaxError
from drivers.obd2.socketcand.convert import element_for, from_message, to_message
from drivers.obd2.socketcand.framing import MAX_ELEMENT, ElementReader
from drivers.obd2.socketcand.messages import (
    FD_LENGTHS,
    BusError,
    CanFrame,
    ClientCommand,
    Echo,
    ErrorText,
    Hi,
    Mode,
    Ok,
    Open,
    OtherElement,
    Received,
    Send,
    ServerMessage,
    StreamDecoder,
    SwitchMode,
    client_decoder,
    encode,
    parse_client,
    parse_server,
    server_decoder,
)


# -------------------------------------------------------------------------------------------------- examples
def test_socketcands_own_raw_mode_elements() -> None:
    """As socketcand's state_raw.c writes them: ids 3 or 8 hex digits, data one hex word, error class bits."""
    assert parse_server("< frame 123 23.424242 11223344 >") == Received(
        CanFrame(0x123, bytes.fromhex("11223344")), 23_424_242_000)
    assert parse_server("< frame 1AAAAAAA 1.000001  >") == Received(CanFrame(0x1AAAAAAA, extended=True), 1_000_001_000)
    assert parse_server("< error 004 1712345678.000100 >") == BusError(0x004, 1_712_345_678_000_100_000)
    assert parse_server("< error could not open bus >") == ErrorText("could not open bus")
    fd = parse_server("< fdframe 123 01 5.5 000102030405060708090A0B >")
    assert fd == Received(CanFrame(0x123, bytes(range(12)), fd=True, fd_flags=0x01), 5_500_000_000)
    assert parse_server("< rtr 7DF 2.000000 8 >") == Received(CanFrame(0x7DF, remote_length=8), 2_000_000_000)
    assert [parse_server(e) for e in ("< hi >", "< ok >", "< echo >")] == [Hi(), Ok(), Echo()]
    # the protocol document's example writes the data spaced: read that too
    assert parse_server("< frame 123 23.424242 11 22 33 44 >").frame.data == bytes.fromhex("11223344")  # type: ignore[union-attr]


def test_client_commands_as_the_protocol_document_writes_them() -> None:
    assert parse_client("< open can0 >") == Open("can0")
    assert parse_client("< rawmode >") == SwitchMode(Mode.RAW)
    assert parse_client("< send 123 0 >") == Send(CanFrame(0x123))
    assert parse_client("< send 1AAAAAAA 2 1 F1 >") == Send(CanFrame(0x1AAAAAAA, b"\x01\xf1", extended=True))
    assert parse_client("< sendrtr 123 4 >") == Send(CanFrame(0x123, remote_length=4))
    assert parse_client("< fdsend 7E0 01 12 0 1 2 3 4 5 6 7 8 9 A B >") == Send(
        CanFrame(0x7E0, bytes(range(12)), fd=True, fd_flags=1))
    assert parse_client("< add 1 0 123 8 11 22 33 44 55 66 77 88 >") == OtherElement(
        "add", ("1", "0", "123", "8", "11", "22", "33", "44", "55", "66", "77", "88"))
    assert parse_client("<echo>") == Echo()  # spacing inside an element does not matter


@pytest.mark.parametrize("msg", [
    can.Message(arbitration_id=0x7DF, data=bytes.fromhex("02010D0000000000"), is_extended_id=False),
    can.Message(arbitration_id=0x7E0, data=bytes.fromhex("3000000000000000"), is_extended_id=False),
    can.Message(arbitration_id=0x123, data=b"", is_extended_id=False),
    can.Message(arbitration_id=0x18DAF110, data=b"\x01\xff", is_extended_id=True),
])
def test_what_python_cans_client_sends_parses_to_the_same_frame(msg: can.Message) -> None:
    command = parse_client(convert_can_message_to_ascii_message(msg))
    assert command == Send(CanFrame(msg.arbitration_id, bytes(msg.data), msg.is_extended_id))


@pytest.mark.parametrize("msg", [
    can.Message(timestamp=1712345678.123456, arbitration_id=0x236, data=bytes.fromhex("1011000000100045"),
                is_extended_id=False),
    can.Message(timestamp=0.5, arbitration_id=0x418, data=bytes.fromhex("44000000000000"), is_extended_id=False),
    can.Message(timestamp=3.0, arbitration_id=0x001, data=b"", is_extended_id=False),
    can.Message(timestamp=3.000001, arbitration_id=0x1FFFFFFF, data=b"\xaa", is_extended_id=True),
])
def test_python_cans_client_reads_what_the_server_encodes(msg: can.Message) -> None:
    parsed = convert_ascii_message_to_can_message(element_for(msg).decode("ascii"))
    assert (parsed.arbitration_id, bytes(parsed.data), parsed.is_extended_id, parsed.dlc) == (
        msg.arbitration_id, bytes(msg.data), msg.is_extended_id, len(msg.data))
    assert parsed.timestamp == pytest.approx(msg.timestamp, abs=1e-6)


def test_python_cans_client_reads_an_error_frame() -> None:
    msg = can.Message(timestamp=2.0, arbitration_id=0x004, is_error_frame=True, data=b"")
    parsed = convert_ascii_message_to_can_message(element_for(msg).decode("ascii"))
    assert parsed.is_error_frame and parsed.arbitration_id == 0x004 and parsed.timestamp == 2.0


def test_python_can_messages_convert_both_ways() -> None:
    fd = can.Message(timestamp=1.25, arbitration_id=0x123, data=bytes(16), is_fd=True, bitrate_switch=True,
                     is_extended_id=False)
    assert from_message(fd) == Received(CanFrame(0x123, bytes(16), fd=True, fd_flags=0x01), 1_250_000_000)
    remote = can.Message(arbitration_id=0x7DF, is_remote_frame=True, dlc=3, is_extended_id=False)
    assert from_message(remote).frame == CanFrame(0x7DF, remote_length=3)  # type: ignore[union-attr]
    back = to_message(CanFrame(0x1234, b"\x01", extended=True), timestamp=9.0)
    assert (back.arbitration_id, back.is_extended_id, bytes(back.data), back.dlc, back.timestamp) == (
        0x1234, True, b"\x01", 1, 9.0)
    with pytest.raises(ValueError, match="0x800 out of range"):  # a virtual bus carries what no CAN bus can
        from_message(can.Message(arbitration_id=0x800, is_extended_id=False, check=False))


@pytest.mark.parametrize(("element", "match"), [
    ("< send 7DF 9 0 0 0 0 0 0 0 0 0 >", "at most 8 bytes"),
    ("< send 7DF 40 0 >", "at most 8 bytes"),  # python-can writes a CAN FD frame's length in hex
    ("< send 7DF 3 1 2 >", "length 3 but 2 data bytes"),
    ("< send 800 0 >", "exceeds 0x7FF"),
    ("< send 2FFFFFFF 0 >", "exceeds 0x1FFFFFFF"),
    ("< send 7XF 0 >", "not 1..8 hex digits"),
    ("< send 7DF 1 100 >", "not a hex byte"),
    ("< send 7DF >", "expected `send ID LENGTH"),
    ("< fdsend 123 01 9 0 0 0 0 0 0 0 0 0 >", "not a CAN FD length"),
    ("< sendrtr 123 9 >", "asks for 0..8 bytes"),
    ("< open >", "takes 1 argument"),
    ("< rawmode now >", "takes 0 arguments"),
    ("<  >", "empty element"),
])
def test_malformed_client_elements_are_syntax_errors(element: str, match: str) -> None:
    with pytest.raises(SocketcandSyntaxError, match=match):
        parse_client(element)


@pytest.mark.parametrize(("element", "match"), [
    ("< frame 123 >", "expected `frame ID"),
    ("< frame 123 1.0 ABC >", "whole hex bytes"),
    ("< frame 123 yesterday 00 >", "not SECONDS.MICROSECONDS"),
    ("< frame 123 1.0 000000000000000000 >", "at most 8"),
    ("< hi there >", "takes 0 arguments"),
])
def test_malformed_server_elements_are_syntax_errors(element: str, match: str) -> None:
    with pytest.raises(SocketcandSyntaxError, match=match):
        parse_server(element)


# --------------------------------------------------------------------------------------------------- framing
def _drain(reader: ElementReader) -> tuple[list[str], int]:
    elements, errors = [], 0
    while True:
        try:
            element = reader.next_element()
        except SocketcandFramingError:
            errors += 1
            continue
        if element is None:
            return elements, errors
        elements.append(element)


def test_whitespace_between_elements_is_fine_and_garbage_is_one_error() -> None:
    reader = ElementReader()
    reader.feed(b"< hi >\r\n  < ok >garbage that goes on and on< echo >")
    assert _drain(reader) == (["< hi >", "< ok >", "< echo >"], 1)
    assert reader.skipped == len(b"garbage that goes on and on")


def test_an_element_cut_short_by_a_new_one_is_reported_and_the_next_survives() -> None:
    reader = ElementReader()
    reader.feed(b"< frame 123 1.0 00< frame 215 2.0 01 >")
    with pytest.raises(SocketcandFramingError, match="cut short"):
        reader.next_element()
    assert reader.next_element() == "< frame 215 2.0 01 >"


def test_an_oversize_element_is_one_error_however_long_and_resyncs() -> None:
    reader = ElementReader()
    reader.feed(b"< frame " + b"0" * (MAX_ELEMENT + 10))
    with pytest.raises(SocketcandFramingError, match="longer than"):
        reader.next_element()
    for _ in range(50):  # the rest of it, read by read: silently thrown away
        reader.feed(b"1" * 1000)
        assert reader.next_element() is None
    reader.feed(b" >< ok >")
    assert reader.next_element() == "< ok >"
    assert reader.errors == 1 and len(reader) == 0


def test_an_oversize_element_whose_end_is_already_there_is_refused() -> None:
    reader = ElementReader(max_element=16)
    reader.feed(b"< frame 123 1.000000 00 >< hi >")
    with pytest.raises(SocketcandFramingError, match="exceeds 16"):
        reader.next_element()
    assert reader.next_element() == "< hi >"


def test_non_ascii_inside_an_element_is_refused() -> None:
    reader = ElementReader()
    reader.feed("< open caf\u00e9 >< hi >".encode())
    with pytest.raises(SocketcandFramingError, match="printable ASCII"):
        reader.next_element()
    assert reader.next_element() == "< hi >"


def test_the_buffer_is_bounded_when_nobody_reads() -> None:
    reader = ElementReader(max_element=64, max_buffer=1024)
    for _ in range(100):
        reader.feed(b"< frame 123 1.000000 00 >")
        assert len(reader) <= 1024
    assert reader.dropped == 100 * 25 - 1024
    with pytest.raises(SocketcandFramingError, match="dropped"):
        reader.next_element()
    elements, errors = _drain(reader)
    assert errors == 0 and len(elements) == 1024 // 25  # from the first whole element after the cut


def test_a_stream_fed_one_byte_at_a_time() -> None:
    decoder = server_decoder()
    stream = b"< hi >< ok >< ok >< frame 215 1.000000 0000000000000000 >"
    out = []
    for i in range(len(stream)):
        decoder.feed(stream[i:i + 1])
        out.extend(decoder.messages_and_errors())
    assert out == [Hi(), Ok(), Ok(), Received(CanFrame(0x215, bytes(8)), 1_000_000_000)]


# ------------------------------------------------------------------------------------------------ properties
_ids = st.one_of(st.tuples(st.integers(0, 0x7FF), st.just(False)), st.tuples(st.integers(0, 0x1FFFFFFF), st.just(True)))


@st.composite
def frames(draw: st.DrawFn) -> CanFrame:
    can_id, extended = draw(_ids)
    kind = draw(st.sampled_from(("classic", "fd", "remote")))
    if kind == "fd":
        length = draw(st.sampled_from(sorted(FD_LENGTHS)))
        return CanFrame(can_id, draw(st.binary(min_size=length, max_size=length)), extended, fd=True,
                        fd_flags=draw(st.integers(0, 3)))
    if kind == "remote":
        return CanFrame(can_id, extended=extended, remote_length=draw(st.integers(0, 8)))
    return CanFrame(can_id, draw(st.binary(max_size=8)), extended)


_stamps = st.integers(0, 4_102_444_800_000_000).map(lambda us: us * 1000)  # microseconds on the wire, to 2100
_words = st.text(st.characters(min_codepoint=0x21, max_codepoint=0x7E, exclude_characters="<>"), min_size=1,
                 max_size=12)
_KNOWN = {"open", "rawmode", "bcmmode", "controlmode", "isotpmode", "echo", "send", "fdsend", "sendrtr", "hi", "ok",
          "error", "frame", "fdframe", "rtr"}
_others = st.builds(lambda c, a: OtherElement(c, tuple(a)), _words.filter(lambda w: w not in _KNOWN),
                    st.lists(_words, max_size=4))
CLIENT_COMMANDS: st.SearchStrategy[ClientCommand] = st.one_of(
    st.builds(Open, _words), st.builds(SwitchMode, st.sampled_from(Mode)), st.just(Echo()),
    st.builds(Send, frames()), _others)
SERVER_MESSAGES: st.SearchStrategy[ServerMessage] = st.one_of(
    st.just(Hi()), st.just(Ok()), st.just(Echo()), st.builds(Received, frames(), _stamps),
    st.builds(BusError, st.integers(0, 0x1FFFFFFF), _stamps),
    st.builds(ErrorText, st.lists(_words.filter(lambda w: not all(c in "0123456789abcdefABCDEF" for c in w)),
                                  min_size=1, max_size=4).map(" ".join)), _others)
# A garbage run: anything but the element delimiters, with at least one byte that is not whitespace.
_garbage = st.binary(min_size=1, max_size=40).map(lambda b: b.replace(b"<", b"#").replace(b">", b"#") + b"x")


def _decode_all(decoder: StreamDecoder[object], chunks: list[bytes]) -> tuple[list[object], int]:
    out: list[object] = []
    errors = 0
    for chunk in chunks:
        decoder.feed(chunk)
        for item in decoder.messages_and_errors():
            if isinstance(item, SocketcandProtocolError):
                errors += 1
            else:
                out.append(item)
    return out, errors


@settings(max_examples=300, deadline=None)
@given(st.one_of(CLIENT_COMMANDS.map(lambda m: ("client", m)), SERVER_MESSAGES.map(lambda m: ("server", m))))
def test_every_message_round_trips(item: tuple[str, object]) -> None:
    side, message = item
    element = encode(message).decode("ascii")  # type: ignore[arg-type]
    assert len(element) <= MAX_ELEMENT
    assert (parse_client if side == "client" else parse_server)(element) == message


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(SERVER_MESSAGES, min_size=1, max_size=6), st.data())
def test_a_stream_split_at_every_byte_decodes_the_same(messages: list[ServerMessage], data: st.DataObject) -> None:
    stream = b"".join(encode(m) for m in messages)
    for cut in range(len(stream) + 1):
        assert _decode_all(server_decoder(), [stream[:cut], stream[cut:]]) == (messages, 0)  # type: ignore[arg-type]
    sizes = data.draw(st.lists(st.integers(1, 16), min_size=1, max_size=len(stream)))
    chunks, i = [], 0
    while i < len(stream):
        size = sizes[len(chunks) % len(sizes)]
        chunks.append(stream[i:i + size])
        i += size
    assert _decode_all(server_decoder(), chunks) == (messages, 0)  # type: ignore[arg-type]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.one_of(st.none(), _garbage), CLIENT_COMMANDS), min_size=1, max_size=8),
       st.integers(1, 32))
def test_garbage_between_elements_costs_one_error_per_run(items: list[tuple[bytes | None, ClientCommand]],
                                                          chunk: int) -> None:
    stream = b"".join((garbage or b"") + encode(command) for garbage, command in items)
    chunks = [stream[i:i + chunk] for i in range(0, len(stream), chunk)]
    out, errors = _decode_all(client_decoder(), chunks)  # type: ignore[arg-type]
    assert out == [command for _, command in items]
    assert errors == sum(garbage is not None for garbage, _ in items)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(SERVER_MESSAGES, min_size=1, max_size=6), st.lists(st.binary(max_size=60), min_size=7, max_size=7))
def test_any_garbage_never_hides_a_whole_element(messages: list[ServerMessage], garbage: list[bytes]) -> None:
    """Garbage with delimiters may make elements of its own, but every real element still comes out, in order."""
    stream = b"".join(g + encode(m) for g, m in zip(garbage, messages, strict=False)) + garbage[-1]
    out, _ = _decode_all(server_decoder(), [stream])  # type: ignore[arg-type]
    it = iter(out)
    assert all(any(m == got for got in it) for m in messages)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=3000), st.integers(1, 600))
def test_random_streams_only_raise_the_codecs_errors_and_stay_bounded(stream: bytes, chunk: int) -> None:
    for decoder in (client_decoder(), server_decoder()):
        for i in range(0, len(stream), chunk):
            decoder.feed(stream[i:i + chunk])
            for _ in decoder.messages_and_errors():  # anything else raised fails the test
                pass
            assert len(decoder.reader) <= MAX_ELEMENT


@settings(max_examples=300, deadline=None)
@given(CLIENT_COMMANDS, st.data())
def test_mutated_elements_only_raise_the_codecs_errors(command: ClientCommand, data: st.DataObject) -> None:
    element = bytearray(encode(command))
    for _ in range(data.draw(st.integers(1, 4))):
        element[data.draw(st.integers(0, len(element) - 1))] = data.draw(st.integers(0, 255))
    decoder = client_decoder()
    decoder.feed(bytes(element) + b"< echo >")
    out = list(decoder.messages_and_errors())
    assert out[-1] == Echo() and all(isinstance(x, (SocketcandProtocolError, *ClientCommand.__args__))  # type: ignore[attr-defined]
                                     for x in out)
