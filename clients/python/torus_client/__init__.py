"""Python client of the Torus telescope mount: the telescope service over Zenoh.

    from torus_client import Mount
    with Mount(["tcp/127.0.0.1:7447"]) as m:
        m.unpark()
        m.goto(5.919529, 7.407064)
        m.wait(lambda s: s.state == "Tracking", timeout=300)

Each command is a query on `{prefix}/mount/telescope/request` carrying a `TelescopeCommandMsg`;
the bridge answers once the mount node has given its verdict, with the status it led to.
A refused command raises `Refused` (its `code` and `reason`); nothing moves on a refusal.
"""

import json
import time
from typing import Callable, Optional

from . import wire
from .wire import PlateSolve, Reply, Settings, TelescopeStatus

__all__ = ["Mount", "Refused", "NoAnswer", "TelescopeStatus", "Settings", "PlateSolve", "Reply"]


class Refused(Exception):
    """The mount (or the bridge) refused the command: `code` (e.g. "BelowHorizon") and why."""

    def __init__(self, request: str, code: str, reason: str):
        super().__init__(f"{request} refused ({code}): {reason}")
        self.request, self.code, self.reason = request, code, reason


class NoAnswer(Exception):
    """Nothing answered: no bridge under the prefix, or the router's ACL forbids the key."""


class Tls:
    """TLS files for `tls/` endpoints (PEM, from `torus certs`): the CA that signed the router's
    certificate, and for a router asking for client certificates (mutual TLS) this client's
    certificate and key. The key must be readable by its owner only."""

    def __init__(self, ca, cert=None, key=None):
        if (cert is None) != (key is None):
            raise ValueError("a client certificate and its key go together")
        if key is not None:
            _private(key, "the TLS key")
        self.ca, self.cert, self.key = ca, cert, key


def _private(path, what):
    """Refuse a secret file others may read."""
    import os

    mode = os.stat(path).st_mode
    if mode & 0o077:
        raise ValueError(f"{what} {path}: mode {mode & 0o777:o}: others can read it; chmod 600 it")


def open_session(connect, user=None, password=None, tls=None):
    """A Zenoh client session to the router (or the bridge's own listener); no scouting."""
    import zenoh

    connect = list(connect)
    if tls is not None and any(not e.startswith("tls/") for e in connect):
        raise ValueError("TLS files are given but an endpoint is not tls/…: it would travel in the clear")
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if (user is None) != (password is None):
        raise ValueError("a user and a password go together")
    if user is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    if tls is not None:
        conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(tls.ca)))
        if tls.cert is not None:
            conf.insert_json5("transport/link/tls/connect_certificate", json.dumps(str(tls.cert)))
            conf.insert_json5("transport/link/tls/connect_private_key", json.dumps(str(tls.key)))
            # Zenoh presents a client certificate only with mTLS on.
            conf.insert_json5("transport/link/tls/enable_mtls", "true")
    return zenoh.open(conf)


class Mount:
    """The telescope behind a Torus bridge. Units: RA hours (ICRS), degrees, milliseconds for
    guide pulses, deg/s for manual moves; see `wire.SETTINGS` for the settings' names."""

    def __init__(self, connect, user=None, password=None, prefix="torus", timeout=5.0, tls=None):
        self.prefix = prefix
        self.timeout = timeout
        self._session = open_session(connect, user, password, tls)

    def close(self):
        self._session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # The service: one query per command.
    def request(self, request: str, **fields) -> Reply:
        payload = wire.encode_command(request, **fields)
        key = f"{self.prefix}/mount/telescope/request"
        for reply in self._session.get(key, payload=payload, timeout=self.timeout):
            if reply.ok is None:
                raise NoAnswer(f"{key}: {reply.err.payload.to_bytes()!r}")
            r = wire.decode_reply(reply.ok.payload.to_bytes())
            if not r.accepted:
                raise Refused(request, r.refusal, r.reason)
            return r
        raise NoAnswer(f"no answer on {key} within {self.timeout} s (bridge running? allowed?)")

    def goto(self, ra_h: float, dec_deg: float) -> Reply:
        """Slew to an ICRS place, then track it. Returns once the slew has started."""
        return self.request("goto", ra_h=ra_h, dec_deg=dec_deg)

    def goto_altaz(self, alt_deg: float, az_deg: float) -> Reply:
        """Slew to an altitude and azimuth (north 0°, east 90°) and stop there."""
        return self.request("goto_altaz", alt_deg=alt_deg, az_deg=az_deg)

    def sync(self, ra_h: float, dec_deg: float) -> Reply:
        """The tube points at this ICRS place now (a plate solve): a pointing observation."""
        return self.request("sync", ra_h=ra_h, dec_deg=dec_deg)

    def destination_side_of_pier(self, ra_h: float, dec_deg: float) -> str:
        """The pier side ("East", "West") a GOTO to this place now would use; nothing moves.
        Raises Refused when it cannot go there at all (below the horizon, …)."""
        return self.request("destination", ra_h=ra_h, dec_deg=dec_deg).pier_side

    def track(self, mode: str = "sidereal", ra_rate: float = 15.041067, dec_rate: float = 0.0):
        """off, sidereal, lunar, solar, king, or custom (ra_rate, dec_rate ″/s)."""
        return self.request(
            "track",
            track=wire.TRACK_MODES.index(mode.capitalize()),
            ra_rate=ra_rate,
            dec_rate=dec_rate,
        )

    def guide(self, direction: str, ms: int) -> Reply:
        """A guide pulse (north, south, east, west) of `ms` at the guide rate, while tracking."""
        return self.request(
            "guide", direction=wire.GUIDE_DIRECTIONS[direction], duration_ms=int(ms)
        )

    def move(self, axis: str, rate_deg_s: float) -> Reply:
        """Move "ascension" or "declination" at this rate on top of tracking; 0 stops it."""
        return self.request("move", axis=wire.AXES[axis], rate_deg_s=rate_deg_s)

    def set(self, name: str, value: float) -> Reply:
        """Change a setting (latitude, longitude, elevation, utc_offset, guide_rate_ra, …)."""
        return self.request("set", setting=wire.SETTINGS.index(name), value=value)

    def stop(self) -> Reply:
        """Abort every motion: slews, tracking, guide pulses, manual moves."""
        return self.request("stop")

    def park(self) -> Reply:
        return self.request("park")

    def unpark(self) -> Reply:
        return self.request("unpark")

    def set_park(self) -> Reply:
        return self.request("set_park")

    def home(self) -> Reply:
        return self.request("home")

    def clear_model(self) -> Reply:
        return self.request("clear_model")

    # What the telescope reports.
    def _latest(self, key: str, decode, timeout: Optional[float] = None):
        sub = self._session.declare_subscriber(f"{self.prefix}/{key}")
        try:
            sample = sub.recv() if timeout is None else _recv(sub, timeout)
            if sample is None:
                raise NoAnswer(f"nothing on {self.prefix}/{key} within {timeout} s")
            return decode(sample.payload.to_bytes())
        finally:
            sub.undeclare()

    def status(self) -> TelescopeStatus:
        """The telescope's latest status (published at 10 Hz)."""
        return self._latest("mount/telescope/status", wire.decode_status, self.timeout)

    def settings(self) -> Settings:
        """The mount's settings (published every second and on every change)."""
        return self._latest("mount/telescope/settings", wire.decode_settings, self.timeout)

    def wait(self, until: Callable[[TelescopeStatus], bool], timeout: float = 600.0):
        """Statuses until one satisfies `until`; that one, or TimeoutError."""
        sub = self._session.declare_subscriber(f"{self.prefix}/mount/telescope/status")
        deadline = time.monotonic() + timeout
        try:
            while True:
                left = deadline - time.monotonic()
                sample = _recv(sub, left) if left > 0 else None
                if sample is None:
                    raise TimeoutError(f"the telescope did not get there within {timeout} s")
                s = wire.decode_status(sample.payload.to_bytes())
                if until(s):
                    return s
        finally:
            sub.undeclare()

    def solve(self) -> PlateSolve:
        """Simulated telescope only: where the tube truly points, as a plate solver says."""
        key = f"{self.prefix}/sim/solve"
        for reply in self._session.get(key, timeout=self.timeout):
            if reply.ok is not None:
                return wire.decode_solve(reply.ok.payload.to_bytes())
        raise NoAnswer(f"no plate solve on {key} (only a simulated telescope serves it)")


def _recv(sub, timeout: float):
    """The next sample within `timeout` s, or None."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = sub.try_recv()
        if s is not None:
            return s
        time.sleep(0.01)
    return None
