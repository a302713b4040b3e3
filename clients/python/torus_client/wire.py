"""The bridge's payloads (protocol/src/remote.rs, version 6), by hand: postcard's layout is
simple enough (u8 = 1 byte; u16/u32/u64 = LEB128 varint; f32/f64 = little-endian; bool = 1
byte 0/1; String = varint length + UTF-8; Option = 0, or 1 and the value; an enum = its variant
number as a varint, then the variant's fields; fields in declaration order; the first field of
every payload is its version). The enumerations below are the CAN catalogue's, in its order
(a Rust test checks them against protocol/src/can/mod.rs)."""

import struct
from dataclasses import dataclass, field
from typing import Optional

VERSION = 6

# Enumerations as the CAN catalogue numbers them (protocol/src/can/mod.rs).
TELESCOPE_STATES = ["Parked", "Stopped", "Slewing", "Tracking", "Parking", "Flipping", "Manual", "Moving"]
PIER_SIDES = ["East", "West", "Unknown"]
TRACK_MODES = ["Off", "Sidereal", "Lunar", "Solar", "Custom", "King"]
REFUSALS = [
    "None", "BelowHorizon", "Collision", "AxisRange", "InvalidTarget", "Parked", "NotReady",
    "TargetLost", "BadSync", "BadRequest", "NotTracking", "Busy",
]
REQUESTS = {
    "goto": 0, "track": 1, "stop": 2, "park": 3, "unpark": 4, "sync": 5, "clear_model": 6,
    "guide": 7, "move": 8, "goto_altaz": 9, "set_park": 10, "home": 11, "set": 12,
    "destination": 13,
}
GUIDE_DIRECTIONS = {"north": 0, "south": 1, "east": 2, "west": 3}
AXES = {"ascension": 0, "declination": 1}
SETTINGS = [
    "latitude", "longitude", "elevation", "utc_offset", "guide_rate_ra", "guide_rate_dec",
    "ra_rate_offset", "dec_rate_offset", "park_ra", "park_dec",
]
AXIS_STATES = ["Idle", "Running", "Fault", "EStopped"]
MODES = {"stop": 0, "velocity": 1, "position": 2}
COMMANDS = {"stop": 0, "clear": 1, "enable": 2, "disable": 3, "estop": 255}


class Reader:
    def __init__(self, data: bytes):
        self.b = bytes(data)
        self.i = 0

    def u8(self) -> int:
        if self.i >= len(self.b):
            raise ValueError("payload too short")
        v = self.b[self.i]
        self.i += 1
        return v

    def varint(self) -> int:
        v, shift = 0, 0
        while True:
            byte = self.u8()
            v |= (byte & 0x7F) << shift
            if byte < 0x80:
                return v
            shift += 7
            if shift > 63:
                raise ValueError("varint too long")

    def f32(self) -> float:
        return self._fixed("<f", 4)

    def f64(self) -> float:
        return self._fixed("<d", 8)

    def _fixed(self, fmt: str, n: int) -> float:
        if self.i + n > len(self.b):
            raise ValueError("payload too short")
        (v,) = struct.unpack_from(fmt, self.b, self.i)
        self.i += n
        return v

    def string(self) -> str:
        n = self.varint()
        if self.i + n > len(self.b):
            raise ValueError("payload too short")
        s = self.b[self.i : self.i + n].decode("utf-8")
        self.i += n
        return s

    def version(self, what: str):
        v = self.u8()
        if v != VERSION:
            raise ValueError(f"{what} version {v}, this client speaks {VERSION}")

    def done(self):
        if self.i != len(self.b):
            raise ValueError(f"{len(self.b) - self.i} trailing bytes")


def varint(v: int) -> bytes:
    out = bytearray()
    while True:
        byte = v & 0x7F
        v >>= 7
        if v:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _name(table, i: int) -> str:
    return table[i] if 0 <= i < len(table) else f"?{i}"


@dataclass
class TelescopeStatus:
    """What the telescope is doing (`TelescopeStatusMsg`)."""

    time_s: float
    state: str
    pier_side: str
    track: str
    refusal: str
    reason: str
    target: Optional[tuple]  # (ICRS RA h, Dec deg) or None
    time_to_target_s: float
    following_error_arcsec: float
    axis_ra_deg: float
    axis_dec_deg: float
    alt_deg: float
    az_deg: float
    guiding: dict = field(default_factory=dict)  # north/south/east/west → bool
    moving: dict = field(default_factory=dict)  # ascension/declination → bool
    tracking: bool = False  # following the sky, or slewing to a target it will track
    at_home: bool = False
    position: Optional[tuple] = None  # where the tube points: (ICRS RA h, Dec deg) or None
    utc_unix_s: float = 0.0  # the mount's clock
    lst_h: float = 0.0  # local apparent sidereal time

    @property
    def slewing(self) -> bool:
        """ASCOM's Slewing: any slew, flip, park or manual move in progress."""
        return self.state in ("Slewing", "Parking", "Flipping", "Moving")

    @property
    def is_guiding(self) -> bool:
        return any(self.guiding.values())


def _option(r: Reader, read):
    tag = r.u8()
    if tag not in (0, 1):
        raise ValueError(f"option tag {tag}")
    return read() if tag == 1 else None


def _bool(r: Reader) -> bool:
    b = r.u8()
    if b not in (0, 1):
        raise ValueError(f"bool {b}")
    return b == 1


def _place(r: Reader):
    return _option(r, lambda: (r.f64(), r.f64()))


def read_status(r: Reader) -> TelescopeStatus:
    r.version("TelescopeStatusMsg")
    time_s = r.f64()
    state, side, track, refusal = r.varint(), r.varint(), r.varint(), r.varint()
    reason = r.string()
    target = _place(r)
    ttt, ferr = r.f32(), r.f32()
    axis_ra, axis_dec, alt, az = r.f64(), r.f64(), r.f64(), r.f64()
    guiding, moving = r.u8(), r.u8()
    tracking, at_home = _bool(r), _bool(r)
    position = _place(r)
    utc, lst = r.f64(), r.f64()
    return TelescopeStatus(
        time_s=time_s,
        state=_name(TELESCOPE_STATES, state),
        pier_side=_name(PIER_SIDES, side),
        track=_name(TRACK_MODES, track),
        refusal=_name(REFUSALS, refusal),
        reason=reason,
        target=target,
        time_to_target_s=ttt,
        following_error_arcsec=ferr,
        axis_ra_deg=axis_ra,
        axis_dec_deg=axis_dec,
        alt_deg=alt,
        az_deg=az,
        guiding={d: bool(guiding & (1 << i)) for d, i in GUIDE_DIRECTIONS.items()},
        moving={a: bool(moving & (1 << i)) for a, i in AXES.items()},
        tracking=tracking,
        at_home=at_home,
        position=position,
        utc_unix_s=utc,
        lst_h=lst,
    )


def decode_status(data: bytes) -> TelescopeStatus:
    r = Reader(data)
    s = read_status(r)
    r.done()
    return s


@dataclass
class Reply:
    """The mount's verdict on one request (`TelescopeReplyMsg`)."""

    request: int
    refusal: str
    pier_side: str  # the side a GOTO (or a destination query) leads to
    reason: str
    status: Optional[TelescopeStatus]

    @property
    def accepted(self) -> bool:
        return self.refusal == "None"


def decode_reply(data: bytes) -> Reply:
    r = Reader(data)
    r.version("TelescopeReplyMsg")
    request, refusal, side = r.varint(), r.varint(), r.varint()
    reason = r.string()
    status = _option(r, lambda: read_status(r))
    r.done()
    return Reply(request, _name(REFUSALS, refusal), _name(PIER_SIDES, side), reason, status)


@dataclass
class Settings:
    """The mount's run-time settings (`TelescopeSettingsMsg`); RA rates in ″ of RA per s."""

    latitude_deg: float
    longitude_deg: float
    elevation_m: float
    utc_offset_s: float
    guide_rate_ra_arcsec_s: float
    guide_rate_dec_arcsec_s: float
    ra_rate_offset_arcsec_s: float
    dec_rate_offset_arcsec_s: float
    park_ra_deg: float
    park_dec_deg: float


def decode_settings(data: bytes) -> Settings:
    r = Reader(data)
    r.version("TelescopeSettingsMsg")
    s = Settings(*[r.f64() for _ in range(10)])
    r.done()
    return s


@dataclass
class PlateSolve:
    utc_unix_s: float
    ra_h: float
    dec_deg: float
    sigma_arcsec: float


def decode_solve(data: bytes) -> PlateSolve:
    r = Reader(data)
    r.version("PlateSolveMsg")
    s = PlateSolve(r.f64(), r.f64(), r.f64(), r.f64())
    r.done()
    return s


def encode_command(
    request: str,
    ra_h=0.0,
    dec_deg=0.0,
    track=0,
    ra_rate=0.0,
    dec_rate=0.0,
    direction=0,
    duration_ms=0,
    axis=0,
    rate_deg_s=0.0,
    alt_deg=0.0,
    az_deg=0.0,
    setting=0,
    value=0.0,
) -> bytes:
    """A `TelescopeCommandMsg`: the version, the command's variant (its request number), then
    only the fields that command has."""
    head = bytes([VERSION]) + varint(REQUESTS[request])
    if request in ("goto", "sync", "destination"):
        return head + struct.pack("<dd", ra_h, dec_deg)
    if request == "track":
        return head + varint(track) + struct.pack("<dd", ra_rate, dec_rate)
    if request == "guide":
        return head + varint(direction) + varint(duration_ms)
    if request == "move":
        return head + varint(axis) + struct.pack("<d", rate_deg_s)
    if request == "goto_altaz":
        return head + struct.pack("<dd", alt_deg, az_deg)
    if request == "set":
        return head + varint(setting) + struct.pack("<d", value)
    return head


def decode_axis_state(data: bytes) -> dict:
    r = Reader(data)
    r.version("AxisStateMsg")
    m = {
        "axis": ["ascension", "declination"][r.u8()],
        "time_s": r.f64(),
        "mode": r.varint(),
        "state": _name(AXIS_STATES, r.varint()),
        "setpoint": r.f32(),
        "position_deg": r.f32(),
        "velocity_deg_s": r.f32(),
        "command_hz": r.f32(),
        "faults": r.varint(),
    }
    r.done()
    return m


def decode_mount_status(data: bytes) -> dict:
    r = Reader(data)
    r.version("MountStatusMsg")
    m = {"time_s": r.f64()}
    m["axis_state"] = [_option(r, lambda: _name(AXIS_STATES, r.varint())) or "unknown" for _ in range(2)]
    m["nodes_alive"] = [r.u8() for _ in range(r.varint())]
    m["accepted"] = r.varint()
    m["rejected"] = r.varint()
    m["malformed"] = r.varint()
    m["last_rejection"] = r.string()
    r.done()
    return m


def decode_node_timing(data: bytes) -> dict:
    """`{prefix}/node/{name}/timing` (NodeTimingMsg): µs, 65535 meaning that or more."""
    r = Reader(data)
    r.version("NodeTimingMsg")
    m = {"node": r.u8()}
    for metric in ("wake", "run", "cycle"):
        measured = r.u8()
        if measured > 1:
            raise ValueError(f"{metric}.measured is {measured}, not a bool")
        figures = {k: r.varint() for k in ("p50_us", "p99_us", "p999_us", "p9999_us", "max_us", "over_budget")}
        m[metric] = figures if measured else None
    r.done()
    return m


def encode_setpoint(mode: str, value: float) -> bytes:
    return bytes([VERSION, MODES[mode]]) + struct.pack("<d", value)


def encode_mount_command(name: str, axes: int = 3) -> bytes:
    return bytes([VERSION, COMMANDS[name], axes])
