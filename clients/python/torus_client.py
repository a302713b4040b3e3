"""Python client of the Torus mount's Zenoh bridge (protocol/src/remote.rs, version 2).

Decodes axis telemetry and mount status and sends setpoints and commands, with the
`eclipse-zenoh` package (PyPI) and no postcard library: the layouts are simple enough to read
by hand (u8 = 1 byte, u16/u32 = LEB128 varint, f32/f64 = little-endian, String = varint length
+ UTF-8, fields in declaration order, first field = version).

    python3 torus_client.py watch --connect tcp/127.0.0.1:7447 --count 10
    python3 torus_client.py setpoint --connect tcp/127.0.0.1:7447 --axis ascension --mode position --value 45
"""

import argparse
import json
import struct
import sys
import time

VERSION = 2
MODES = {"stop": 0, "velocity": 1, "position": 2}
AXIS_STATES = {0: "Idle", 1: "Running", 2: "Fault", 3: "EStopped", 255: "unknown"}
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

    def done(self):
        if self.i != len(self.b):
            raise ValueError(f"{len(self.b) - self.i} trailing bytes")


def _version(r: Reader, what: str):
    v = r.u8()
    if v != VERSION:
        raise ValueError(f"{what} version {v}, this client speaks {VERSION}")


def decode_axis_state(data: bytes) -> dict:
    r = Reader(data)
    _version(r, "AxisStateMsg")
    m = {
        "axis": ["ascension", "declination"][r.u8()],
        "time_s": r.f64(),
        "mode": r.u8(),
        "state": AXIS_STATES.get(r.u8(), "?"),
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
    _version(r, "MountStatusMsg")
    m = {"time_s": r.f64(), "axis_state": [r.u8(), r.u8()]}
    m["nodes_alive"] = [r.u8() for _ in range(r.varint())]
    m["accepted"] = r.varint()
    m["rejected"] = r.varint()
    m["malformed"] = r.varint()
    m["last_rejection"] = r.string()
    r.done()
    return m


def encode_setpoint(mode: str, value: float) -> bytes:
    return bytes([VERSION, MODES[mode]]) + struct.pack("<d", value)


def encode_command(name: str, axes: int = 3) -> bytes:
    return bytes([VERSION, COMMANDS[name], axes])


def session(connect, user=None, password=None):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if user is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return zenoh.open(conf)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("command", choices=["watch", "setpoint", "status"])
    ap.add_argument("--connect", action="append", required=True)
    ap.add_argument("--prefix", default="torus")
    ap.add_argument("--user")
    ap.add_argument("--password")
    ap.add_argument("--count", type=int, default=10)
    ap.add_argument("--axis", choices=["ascension", "declination"])
    ap.add_argument("--mode", choices=list(MODES))
    ap.add_argument("--value", type=float, default=0.0)
    a = ap.parse_args(argv)
    p = a.prefix
    with session(a.connect, a.user, a.password) as s:
        if a.command == "watch":
            sub = s.declare_subscriber(f"{p}/axis/*/state")
            for _ in range(a.count):
                sample = sub.recv()
                print(json.dumps(decode_axis_state(sample.payload.to_bytes())), flush=True)
        elif a.command == "status":
            sub = s.declare_subscriber(f"{p}/mount/status")
            print(json.dumps(decode_mount_status(sub.recv().payload.to_bytes())))
        else:
            if not (a.axis and a.mode):
                ap.error("setpoint needs --axis and --mode")
            status = s.declare_subscriber(f"{p}/mount/status")
            before = decode_mount_status(status.recv().payload.to_bytes())
            s.put(f"{p}/axis/{a.axis}/setpoint", encode_setpoint(a.mode, a.value))
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline:
                m = decode_mount_status(status.recv().payload.to_bytes())
                if m["rejected"] > before["rejected"]:
                    print(json.dumps({"verdict": "refused", "reason": m["last_rejection"]}))
                    return 1
                if m["accepted"] > before["accepted"]:
                    print(json.dumps({"verdict": "accepted"}))
                    return 0
            print(json.dumps({"verdict": "unknown"}))
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
