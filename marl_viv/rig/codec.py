"""The rig's wire protocol v1 (docs/protocol.md): COBS framing, CRC-16/CCITT-FALSE, message layouts, a streaming
decoder that resynchronises after any damage.

Wire frame = ``COBS(body || crc16_le(body)) || 0x00``; body = ``ver:u8 type:u8 seq:u32`` + the type's fields,
little-endian. Q15 fields (``i16q``) carry value = round(u * 32767); -32768 is invalid and rejects the frame.
COBS comes from the PyPI ``cobs`` package, the CRC from ``binascii.crc_hqx`` (the standard library); only the
message table and the streaming resynchronisation (which no library does to this contract) are ours.

Example::

    wire = encode(CMD, seq=42, t_host_us=1_000_000, pwm_u=q15(0.5), pwm_d=q15(-0.25), flags=0)
    dec = StreamDecoder()
    [msg] = dec.feed(wire)          # msg.name == "CMD", msg.fields["pwm_u"] == 16384
"""

from __future__ import annotations

import binascii
import dataclasses
import struct
from typing import NamedTuple

from cobs import cobs

FRAME_VERSION = 1
PROTO_MAJOR, PROTO_MINOR = 1, 0
MAX_FRAME = 64           # bytes on the wire, delimiter included
HEADER = struct.Struct("<BBI")

CMD, HELLO, SET_MODE, PING = 0x01, 0x02, 0x03, 0x04
TLM, HELLO_ACK, PONG, NACK = 0x81, 0x82, 0x84, 0x8F

# type -> (name, struct format of the fields after the header, field names, the Q15 fields)
LAYOUTS: dict[int, tuple[str, str, tuple[str, ...]]] = {
    CMD: ("CMD", "<IhhB", ("t_host_us", "pwm_u", "pwm_d", "flags")),
    HELLO: ("HELLO", "<BBHHI", ("proto_major", "proto_minor", "wdt_ms", "tlm_hz", "session")),
    SET_MODE: ("SET_MODE", "<B", ("mode",)),
    PING: ("PING", "<I", ("nonce",)),
    TLM: ("TLM", "<IIIiiiihhBHH", ("t_dev_us", "cmd_seq", "t_cmd_dev_us", "y_u", "y_d", "rpm_u", "rpm_d",
                                   "pwm_u_out", "pwm_d_out", "state", "status", "rx_bad")),
    HELLO_ACK: ("HELLO_ACK", "<BBBBBIIHHIhI", ("proto_major", "proto_minor", "fw_major", "fw_minor", "fw_patch",
                                              "device_id", "boot_id", "wdt_ms", "tlm_hz", "y_hard_um", "pwm_max",
                                              "session")),
    PONG: ("PONG", "<II", ("nonce", "t_dev_us")),
    NACK: ("NACK", "<BIB", ("ref_type", "ref_seq", "reason")),
}
Q15_FIELDS = {"pwm_u", "pwm_d", "pwm_u_out", "pwm_d_out", "pwm_max"}
STRUCTS = {t: struct.Struct(fmt) for t, (_, fmt, _) in LAYOUTS.items()}
BODY_LEN = {t: HEADER.size + s.size for t, s in STRUCTS.items()}

# device states, SET_MODE modes, CMD flags, TLM status bits, NACK reasons (,)
BOOT, DISARMED, ARMED, FAULT = 0, 1, 2, 3
STATE_NAMES = {BOOT: "BOOT", DISARMED: "DISARMED", ARMED: "ARMED", FAULT: "FAULT"}
MODE_DISARM, MODE_ARM, MODE_CLEAR_FAULT = 0, 1, 2
FLAG_STOP = 0x01
ST_WDT_TRIP, ST_ESTOP_HW, ST_LIMIT_U, ST_LIMIT_D = 1 << 0, 1 << 1, 1 << 2, 1 << 3
ST_SENSOR_U_INVALID, ST_SENSOR_D_INVALID, ST_ENC_U_FAULT, ST_ENC_D_FAULT = 1 << 4, 1 << 5, 1 << 6, 1 << 7
ST_CMD_REJECTED, ST_RX_OVERFLOW, ST_CLAMPED, ST_BOOT = 1 << 8, 1 << 9, 1 << 10, 1 << 11
ST_LATCHED = ST_WDT_TRIP | ST_ESTOP_HW | ST_LIMIT_U | ST_LIMIT_D | ST_ENC_U_FAULT | ST_ENC_D_FAULT
STATUS_NAMES = {ST_WDT_TRIP: "WDT_TRIP", ST_ESTOP_HW: "ESTOP_HW", ST_LIMIT_U: "LIMIT_U", ST_LIMIT_D: "LIMIT_D",
                ST_SENSOR_U_INVALID: "SENSOR_U_INVALID", ST_SENSOR_D_INVALID: "SENSOR_D_INVALID",
                ST_ENC_U_FAULT: "ENC_U_FAULT", ST_ENC_D_FAULT: "ENC_D_FAULT", ST_CMD_REJECTED: "CMD_REJECTED",
                ST_RX_OVERFLOW: "RX_OVERFLOW", ST_CLAMPED: "CLAMPED", ST_BOOT: "BOOT"}
NACK_BAD_VERSION, NACK_BAD_TRANSITION, NACK_NOT_ARMED, NACK_RANGE, NACK_STALE_SEQ = 1, 2, 3, 4, 5
INVALID_Y = -(2 ** 31)   # INT32_MIN: invalid displacement sample
Q15_INVALID = -32768


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF); crc16(b"123456789") == 0x29B1."""
    return binascii.crc_hqx(data, 0xFFFF)


def q15(u: float) -> int:
    """A value in [-1, 1] as Q15 (round(u * 32767)), clamped to the valid range."""
    return int(round(max(-1.0, min(1.0, float(u))) * 32767))


def from_q15(v: int) -> float:
    """Q15 to a float in [-1, 1]."""
    return v / 32767.0


def status_names(status: int) -> list[str]:
    """The names of the set TLM status bits, e.g. ['WDT_TRIP', 'BOOT']."""
    return [name for bit, name in STATUS_NAMES.items() if status & bit]


class Message(NamedTuple):
    """A decoded frame: message type (int), its name, the sender's seq, the fields by name, and the extra trailing
    bytes a newer minor version appended (ignored, per)."""

    type: int
    name: str
    seq: int
    fields: dict
    extra: bytes = b""


def encode_body(msg_type: int, seq: int, **fields) -> bytes:
    """The frame body (header + fields, no CRC) of a message; every field of the type must be given."""
    name, _, names = LAYOUTS[msg_type]
    missing = [n for n in names if n not in fields]
    if missing:
        raise ValueError(f"{name} needs the fields {missing}")
    return HEADER.pack(FRAME_VERSION, msg_type, seq & 0xFFFFFFFF) + STRUCTS[msg_type].pack(
        *(fields[n] for n in names))


def frame(body: bytes) -> bytes:
    """Wire bytes of a body: COBS(body || crc16_le(body)) || 0x00."""
    return cobs.encode(body + crc16(body).to_bytes(2, "little")) + b"\x00"


def encode(msg_type: int, seq: int, **fields) -> bytes:
    """Wire bytes of one message (see :func:`encode_body`)."""
    return frame(encode_body(msg_type, seq, **fields))


@dataclasses.dataclass
class DecodeCounters:
    """What the decoder dropped, by cause (docs/protocol.md)."""

    frames: int = 0          # good frames
    bad_cobs: int = 0
    bad_len: int = 0
    bad_crc: int = 0
    unknown: int = 0         # unknown ver or type
    bad_range: int = 0       # a Q15 field at -32768
    overflow: int = 0        # 64 bytes without a delimiter
    resyncs: int = 0         # a good frame after a bad one
    resync_bytes: int = 0    # bytes between the first bad byte and the next good frame

    def rejected(self) -> int:
        """Frames rejected, all causes."""
        return self.bad_cobs + self.bad_len + self.bad_crc + self.unknown + self.bad_range + self.overflow


def parse_body(body: bytes, counters: DecodeCounters | None = None) -> Message | None:
    """Check the CRC, version, type, length and ranges of a COBS-decoded frame; None (counted) if it fails."""
    c = counters or DecodeCounters()
    if len(body) < HEADER.size + 2:
        c.bad_len += 1
        return None
    data, crc = body[:-2], int.from_bytes(body[-2:], "little")
    if crc16(data) != crc:
        c.bad_crc += 1
        return None
    ver, msg_type, seq = HEADER.unpack_from(data)
    if ver != FRAME_VERSION or msg_type not in LAYOUTS:
        c.unknown += 1
        return None
    need = BODY_LEN[msg_type]
    if len(data) < need:
        c.bad_len += 1
        return None
    name, _, names = LAYOUTS[msg_type]
    values = dict(zip(names, STRUCTS[msg_type].unpack_from(data, HEADER.size)))
    if any(values[n] == Q15_INVALID for n in names if n in Q15_FIELDS):
        c.bad_range += 1
        return None
    c.frames += 1
    return Message(msg_type, name, seq, values, bytes(data[need:]))


class StreamDecoder:
    """Bytes in any chunking -> the good messages, in order; damage is counted and dropped, never raised.

    The buffer never holds more than MAX_FRAME bytes: after 64 bytes without a delimiter everything up to the next
    0x00 is discarded (``overflow``). An empty frame (``00 00``) is legal padding.
    """

    def __init__(self):
        self.buf = bytearray()
        self.counters = DecodeCounters()
        self._discarding = False
        self._bad_since: int | None = None   # bytes seen since the first bad frame, while resynchronising
        self.bytes_in = 0

    def feed(self, data: bytes) -> list[Message]:
        """Decode the complete frames in ``data`` (any chunking); damaged frames are counted and dropped."""
        out = []
        c = self.counters
        for b in data:
            self.bytes_in += 1
            if self._bad_since is not None:
                self._bad_since += 1
            if b != 0:
                if self._discarding:
                    continue
                if len(self.buf) >= MAX_FRAME - 1:       # no room for this byte and the delimiter
                    c.overflow += 1
                    self.buf.clear()
                    self._discarding = True
                    self._mark_bad(MAX_FRAME)
                    continue
                self.buf.append(b)
                continue
            if self._discarding:
                self._discarding = False
                continue
            if not self.buf:
                continue                                  # padding
            raw, n = bytes(self.buf), len(self.buf) + 1
            self.buf.clear()
            try:
                body = cobs.decode(raw)
            except cobs.DecodeError:
                c.bad_cobs += 1
                self._mark_bad(n)
                continue
            msg = parse_body(body, c)
            if msg is None:
                self._mark_bad(n)
                continue
            if self._bad_since is not None:
                c.resyncs += 1
                c.resync_bytes += self._bad_since - n
                self._bad_since = None
            out.append(msg)
        return out

    def _mark_bad(self, n: int) -> None:
        if self._bad_since is None:
            self._bad_since = n


__all__ = ["encode", "encode_body", "frame", "parse_body", "StreamDecoder", "Message", "DecodeCounters", "crc16",
           "q15", "from_q15", "status_names"]
