"""Command line of the Torus Python client: `python3 -m torus_client COMMAND --connect EP …`.

    python3 -m torus_client watch --connect tcp/127.0.0.1:7447 --count 10
    python3 -m torus_client setpoint --connect … --axis ascension --mode position --value 45
    python3 -m torus_client goto --connect … --ra 5.9195 --dec 7.407
    python3 -m torus_client guide --connect … --direction north --ms 500
    python3 -m torus_client telescope --connect …      (the telescope's status, as JSON)
"""

import argparse
import dataclasses
import json
import os
import sys
import time

from . import Mount, NoAnswer, Refused, Tls, open_session, wire


def _print(obj):
    if dataclasses.is_dataclass(obj):
        obj = dataclasses.asdict(obj)
    print(json.dumps(obj), flush=True)


def _password(a):
    """The password from --password-file, TORUS_PASSWORD or (warned against) --password."""
    if a.password_file is None:
        a.password_file = os.environ.get("TORUS_PASSWORD_FILE")
    if a.password_file:
        st = os.stat(a.password_file)
        if st.st_mode & 0o077:
            raise ValueError(
                f"{a.password_file}: mode {st.st_mode & 0o777:o}: others can read the password; chmod 600 it"
            )
        with open(a.password_file, encoding="utf-8") as f:
            text = f.read().strip()
        if not text:
            raise ValueError(f"{a.password_file}: empty")
        return text
    if a.password is not None:
        print(
            "torus_client: warning: --password is visible to every local user (ps); "
            "use TORUS_PASSWORD or --password-file",
            file=sys.stderr,
        )
        return a.password
    return os.environ.get("TORUS_PASSWORD")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="torus_client", description=__doc__.splitlines()[0])
    ap.add_argument(
        "command",
        choices=[
            "watch", "setpoint", "status", "telescope", "settings", "goto", "sync", "guide",
            "move", "stop", "park", "unpark", "track", "set", "solve",
        ],
    )
    ap.add_argument("--connect", action="append", required=True)
    ap.add_argument("--prefix", default="torus")
    ap.add_argument("--user")
    # A password on the command line is visible to every local user (ps): the environment
    # (TORUS_PASSWORD) or a file only its owner may read are the ways to give one.
    ap.add_argument("--password-file", help="file holding the password (mode 0600)")
    ap.add_argument("--password", help=argparse.SUPPRESS)
    # TLS (tls/ endpoints), as `torus client`: also TORUS_ZENOH_CA, _CERT, _KEY.
    ap.add_argument("--zenoh-ca", default=os.environ.get("TORUS_ZENOH_CA"),
                    help="CA certificate that signed the router's (PEM)")
    ap.add_argument("--zenoh-cert", default=os.environ.get("TORUS_ZENOH_CERT"),
                    help="this client's certificate, for mutual TLS")
    ap.add_argument("--zenoh-key", default=os.environ.get("TORUS_ZENOH_KEY"),
                    help="the key of --zenoh-cert (mode 0600)")
    ap.add_argument("--count", type=int, default=10)
    ap.add_argument("--axis", choices=["ascension", "declination"])
    ap.add_argument("--mode", choices=list(wire.MODES))
    ap.add_argument("--value", type=float, default=0.0)
    ap.add_argument("--ra", type=float)
    ap.add_argument("--dec", type=float)
    ap.add_argument("--direction", choices=list(wire.GUIDE_DIRECTIONS))
    ap.add_argument("--ms", type=int, default=0)
    ap.add_argument("--rate", type=float, default=0.0)
    ap.add_argument("--track", default="sidereal")
    ap.add_argument("--name", choices=wire.SETTINGS)
    a = ap.parse_args(argv)
    try:
        a.password = _password(a)
        a.user = a.user or os.environ.get("TORUS_USER")
        a.tls = None
        if a.zenoh_ca:
            a.tls = Tls(a.zenoh_ca, a.zenoh_cert, a.zenoh_key)
        elif a.zenoh_cert or a.zenoh_key:
            raise ValueError("--zenoh-cert/--zenoh-key need --zenoh-ca")
    except (ValueError, OSError) as e:
        print(f"torus_client: {e}", file=sys.stderr)
        return 2
    p = a.prefix
    if a.command in ("watch", "setpoint", "status"):
        return _axes(a, p)
    with Mount(a.connect, a.user, a.password, prefix=p, tls=a.tls) as m:
        try:
            if a.command == "telescope":
                _print(m.status())
                return 0
            if a.command == "settings":
                _print(m.settings())
                return 0
            if a.command == "solve":
                _print(m.solve())
                return 0
            if a.command in ("goto", "sync"):
                if a.ra is None or a.dec is None:
                    ap.error(f"{a.command} needs --ra and --dec")
                r = getattr(m, a.command)(a.ra, a.dec)
            elif a.command == "guide":
                if not a.direction:
                    ap.error("guide needs --direction and --ms")
                r = m.guide(a.direction, a.ms)
            elif a.command == "move":
                if not a.axis:
                    ap.error("move needs --axis and --rate")
                r = m.move(a.axis, a.rate)
            elif a.command == "track":
                r = m.track(a.track)
            elif a.command == "set":
                if not a.name:
                    ap.error("set needs --name and --value")
                r = m.set(a.name, a.value)
            else:
                r = getattr(m, a.command)()
        except Refused as e:
            _print({"verdict": "refused", "refusal": e.code, "reason": e.reason})
            return 1
        except NoAnswer as e:
            _print({"verdict": "unknown", "reason": str(e)})
            return 2
        out = {"verdict": "accepted"}
        if r.status is not None:
            out["telescope"] = dataclasses.asdict(r.status)
        _print(out)
    return 0


def _axes(a, p) -> int:
    """The axis-level commands: telemetry, one setpoint, the bridge's status."""
    with open_session(a.connect, a.user, a.password, a.tls) as s:
        if a.command == "watch":
            sub = s.declare_subscriber(f"{p}/axis/*/state")
            for _ in range(a.count):
                sample = sub.recv()
                _print(wire.decode_axis_state(sample.payload.to_bytes()))
        elif a.command == "status":
            sub = s.declare_subscriber(f"{p}/mount/status")
            _print(wire.decode_mount_status(sub.recv().payload.to_bytes()))
        else:
            if not (a.axis and a.mode):
                raise SystemExit("setpoint needs --axis and --mode")
            status = s.declare_subscriber(f"{p}/mount/status")
            before = wire.decode_mount_status(status.recv().payload.to_bytes())
            s.put(f"{p}/axis/{a.axis}/setpoint", wire.encode_setpoint(a.mode, a.value))
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline:
                m = wire.decode_mount_status(status.recv().payload.to_bytes())
                if m["rejected"] > before["rejected"]:
                    _print({"verdict": "refused", "reason": m["last_rejection"]})
                    return 1
                if m["accepted"] > before["accepted"]:
                    _print({"verdict": "accepted"})
                    return 0
            _print({"verdict": "unknown"})
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
