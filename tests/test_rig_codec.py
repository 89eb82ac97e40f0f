"""Wire protocol v1 (docs/protocol.md): golden vectors, COBS/CRC properties, streaming resynchronisation."""

import random

from cobs import cobs
from hypothesis import given, settings
from hypothesis import strategies as st

from marl_viv.rig import codec as C

CMD_GOLDEN = bytes.fromhex("04 01 01 2A 01 01 04 40 42 0F 01 02 40 02 E0 03 C2 E5 00".replace(" ", ""))
TLM_GOLDEN = bytes.fromhex(
    "04 01 81 07 01 01 04 40 E2 01 02 2A 01 01 04 A8 D8 01 07 1E FB FF FF 2C 01 01 04 F0 49 02 05 30 81 FE FF 02 40 "
    "03 E0 02 01 01 01 03 74 71 00".replace(" ", ""))
TLM_FIELDS = dict(t_dev_us=123456, cmd_seq=42, t_cmd_dev_us=121000, y_u=-1250, y_d=300, rpm_u=150000, rpm_d=-98000,
                  pwm_u_out=16384, pwm_d_out=-8192, state=C.ARMED, status=0, rx_bad=0)


def test_crc_check_value():
    assert C.crc16(b"123456789") == 0x29B1


def test_golden_cmd_vector():
    body = C.encode_body(C.CMD, 42, t_host_us=1_000_000, pwm_u=C.q15(0.5), pwm_d=C.q15(-0.25), flags=0)
    assert body == bytes.fromhex("0101 2A000000 40420F00 0040 00E0 00".replace(" ", ""))
    assert C.crc16(body) == 0xE5C2
    assert C.frame(body) == CMD_GOLDEN and len(CMD_GOLDEN) == 19
    [msg] = C.StreamDecoder().feed(CMD_GOLDEN)
    assert (msg.name, msg.seq, msg.fields) == ("CMD", 42, {"t_host_us": 1_000_000, "pwm_u": 16384, "pwm_d": -8192,
                                                          "flags": 0})


def test_golden_tlm_vector():
    assert C.encode(C.TLM, 7, **TLM_FIELDS) == TLM_GOLDEN and len(TLM_GOLDEN) == 47
    [msg] = C.StreamDecoder().feed(TLM_GOLDEN)
    assert msg.name == "TLM" and msg.seq == 7 and msg.fields == TLM_FIELDS


def test_body_sizes_match_the_contract():
    sizes = {C.CMD: 15, C.HELLO: 16, C.SET_MODE: 7, C.PING: 10, C.TLM: 43, C.HELLO_ACK: 33, C.PONG: 14, C.NACK: 12}
    assert C.BODY_LEN == sizes
    assert all(len(C.frame(b"\x01" * n)) <= C.MAX_FRAME for n in sizes.values())


@given(st.binary(max_size=C.MAX_FRAME - 4))
def test_frame_roundtrip_and_no_inner_zero(body):
    wire = C.frame(body)
    assert wire[-1] == 0 and 0 not in wire[:-1]
    n = len(body) + 2
    assert len(wire) <= n + 2 + n // 254
    raw = cobs.decode(wire[:-1])
    assert raw[:-2] == body and int.from_bytes(raw[-2:], "little") == C.crc16(body)


def _messages():
    q15 = st.integers(-32767, 32767)
    u32 = st.integers(0, 2 ** 32 - 1)
    cmd = st.builds(lambda s, t, u, d: (C.CMD, s, dict(t_host_us=t, pwm_u=u, pwm_d=d, flags=0)), u32, u32, q15, q15)
    tlm = st.builds(lambda s, y: (C.TLM, s, {**TLM_FIELDS, "y_u": y}), u32, st.integers(-2 ** 31 + 1, 2 ** 31 - 1))
    ping = st.builds(lambda s, n: (C.PING, s, dict(nonce=n)), u32, u32)
    return st.lists(st.one_of(cmd, tlm, ping), max_size=12)


@given(_messages(), st.lists(st.integers(1, 50), max_size=40))
def test_stream_decoder_any_chunking(msgs, cuts):
    wire = b"\x00\x00" + b"".join(C.encode(t, s, **f) for t, s, f in msgs)   # leading padding is legal
    dec, out, i = C.StreamDecoder(), [], 0
    for c in cuts:
        out += dec.feed(wire[i:i + c])
        i += c
    out += dec.feed(wire[i:])
    assert [(m.type, m.seq, m.fields) for m in out] == [(t, s, f) for t, s, f in msgs]
    assert dec.counters.rejected() == 0


@settings(max_examples=300)
@given(st.binary(max_size=600), st.lists(st.integers(1, 64), max_size=30))
def test_arbitrary_bytes_never_raise_nor_grow(data, cuts):
    dec, i = C.StreamDecoder(), 0
    for c in cuts + [len(data)]:
        dec.feed(data[i:i + c])
        i += c
        assert len(dec.buf) <= C.MAX_FRAME
    # the decoder still works after any garbage: a delimiter, then a good frame
    assert [m.seq for m in dec.feed(b"\x00" + C.encode(C.PING, 5, nonce=9))] == [5]


def test_every_single_bit_error_in_a_body_is_rejected():
    bodies = [C.encode_body(C.TLM, 7, **TLM_FIELDS),
              C.encode_body(C.CMD, 42, t_host_us=1_000_000, pwm_u=16384, pwm_d=-8192, flags=0),
              C.encode_body(C.HELLO, 1, proto_major=1, proto_minor=0, wdt_ms=250, tlm_hz=50, session=77)]
    for body in bodies:
        raw = body + C.crc16(body).to_bytes(2, "little")
        for byte in range(len(raw)):
            for bit in range(8):
                bad = bytearray(raw)
                bad[byte] ^= 1 << bit
                dec = C.StreamDecoder()
                assert dec.feed(cobs.encode(bytes(bad)) + b"\x00") == []
                assert dec.counters.rejected() == 1


def test_cobs_code_byte_corruption_is_caught_statistically():
    rng = random.Random(1234)
    frames = [C.encode(C.TLM, s, **{**TLM_FIELDS, "y_u": rng.randrange(-20000, 20000)}) for s in range(64)]
    undetected = 0
    for _ in range(100_000):
        wire = bytearray(rng.choice(frames))
        # the code bytes: the first byte, then every byte a code points at
        codes, j = [], 0
        while j < len(wire) - 1:
            codes.append(j)
            j += wire[j]
        k = rng.choice(codes)
        wire[k] = rng.randrange(1, 256)
        dec = C.StreamDecoder()
        got = dec.feed(bytes(wire))
        undetected += sum(1 for m in got if bytes(C.encode(m.type, m.seq, **m.fields)) not in frames)
    assert undetected <= 5


def test_damage_costs_at_most_two_frames_and_resync_is_counted():
    frames = [C.encode(C.PING, s, nonce=s) for s in range(1, 6)]
    wire = bytearray(b"".join(frames))
    wire[len(frames[0]) + 3] ^= 0x10          # damage frame 2
    dec = C.StreamDecoder()
    got = [m.seq for m in dec.feed(bytes(wire))]
    assert got == [1, 3, 4, 5]
    assert dec.counters.rejected() == 1 and dec.counters.resyncs == 1


def test_overflow_discards_to_next_delimiter():
    dec = C.StreamDecoder()
    assert dec.feed(b"\x55" * 200) == []
    assert dec.counters.overflow == 1 and len(dec.buf) == 0
    assert [m.seq for m in dec.feed(b"\x00" + C.encode(C.PING, 3, nonce=1))] == [3]


def test_q15_invalid_and_unknown_type_are_rejected():
    body = C.HEADER.pack(1, C.CMD, 9) + C.STRUCTS[C.CMD].pack(0, -32768, 0, 0)
    dec = C.StreamDecoder()
    assert dec.feed(C.frame(body)) == [] and dec.counters.bad_range == 1
    assert dec.feed(C.frame(C.HEADER.pack(1, 0x55, 9) + b"\x00" * 8)) == [] and dec.counters.unknown == 1
    assert dec.feed(C.frame(C.HEADER.pack(2, C.PING, 9) + b"\x00" * 4)) == [] and dec.counters.unknown == 2
    short = C.HEADER.pack(1, C.TLM, 9) + b"\x01" * 10
    assert dec.feed(C.frame(short)) == [] and dec.counters.bad_len == 1


def test_minor_version_extension_bytes_are_accepted_and_kept():
    body = C.encode_body(C.PING, 4, nonce=11) + b"\xAA\xBB"
    [m] = C.StreamDecoder().feed(C.frame(body))
    assert m.fields == {"nonce": 11} and m.extra == b"\xAA\xBB"


def test_jump_rule_flags_a_spike_the_motion_cannot_explain():
    """docs/protocol.md, faults, |dy| > v_max dt with dt on the device clock: at 10 D/s and 100 ms, 1.0 D is the most a
    sample may move; the clock wraps at 2^32 us; a stale previous sample allows more; dt is at least 20 ms."""
    from marl_viv.rig.checks import is_jump

    t0 = 47_700_000
    assert not is_jump(0.9, 0.0, t0 + 100_000, t0, 10.0)
    assert is_jump(1.1, 0.0, t0 + 100_000, t0, 10.0) and is_jump(-1.1, 0.0, t0 + 100_000, t0, 10.0)
    assert not is_jump(1.1, 0.0, t0 + 120_000, t0, 10.0)            # an older previous sample: 1.2 D allowed
    wrap = 2**32 - 50_000
    assert is_jump(1.1, 0.0, 50_000, wrap, 10.0) and not is_jump(0.9, 0.0, 50_000, wrap, 10.0)   # 100 ms across
    assert is_jump(0.25, 0.0, t0 + 1_000, t0, 10.0) and not is_jump(0.15, 0.0, t0 + 1_000, t0, 10.0)  # dt >= 20 ms
