"""A NINA-like imaging session against the Torus Alpaca server, with alpyca (the ASCOM
Initiative's Alpaca client library): connect, unpark, track, slew to a star, sync (60′ off, as
ConformU does, and back), pulse-guide, move each axis, the errors ConformU checks, park.

Usage: python3 alpaca_session.py HOST:PORT
Prints one JSON line of figures (accuracy, latency) on success; exits non-zero with the reason
otherwise.
"""

import json
import math
import statistics
import sys
import time

from alpaca.exceptions import (
    InvalidOperationException,
    InvalidValueException,
    NotConnectedException,
    ParkedException,
)
from alpaca.telescope import GuideDirections, Telescope, TelescopeAxes

ADDRESS = sys.argv[1]
T = Telescope(ADDRESS, 0)
figures = {}
# How far the reported position may be from a slew's or sync's place here. The real-time
# `torus sim` on a loaded 2-core machine tracks with a mean RA lag of 10–35″ that grows with the
# load, so this only catches gross errors; ConformU's 10″ is checked deterministically by the
# paused-clock stack in nodes/tests/mount.rs (4.4″ as tracking starts, 5.4″ after a 60′ sync).
TOLERANCE = 60.0
# A sync moves nothing: 2 s later the position is still near the synced place, not on its way
# back to the old target 60′ away.
NOT_MOVED = 300.0


def check(cond, what):
    if not cond:
        raise SystemExit(f"FAILED: {what}")


def expect(exc, what, fn, *args):
    try:
        fn(*args)
    except exc:
        return
    except Exception as e:  # noqa: BLE001 - the wrong exception is the failure to report
        raise SystemExit(f"FAILED: {what}: {type(e).__name__}: {e}")
    raise SystemExit(f"FAILED: {what}: no {exc.__name__}")


def wait(cond, seconds, what):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if cond():
            return time.monotonic()
        time.sleep(0.05)
    raise SystemExit(f"FAILED: {what} within {seconds} s")


def sep_arcsec(ra1_h, dec1, ra2_h, dec2):
    """Great-circle separation, arcsec."""
    a1, d1, a2, d2 = (math.radians(x) for x in (ra1_h * 15, dec1, ra2_h * 15, dec2))
    s = math.sin((d2 - d1) / 2) ** 2 + math.cos(d1) * math.cos(d2) * math.sin((a2 - a1) / 2) ** 2
    return math.degrees(2 * math.asin(min(1.0, math.sqrt(s)))) * 3600


# Before connecting: identity answers, state does not.
check(T.InterfaceVersion == 4, "InterfaceVersion 4")
check(T.Name == "Torus Mount", "Name")
expect(NotConnectedException, "RightAscension before connecting", lambda: T.RightAscension)
T.Connected = True
check(T.Connected, "Connected")

# What NINA reads on connecting.
check(T.EquatorialSystem == 2, "EquatorialSystem J2000")
for flag in ("CanSlew", "CanSlewAsync", "CanSync", "CanPark", "CanUnpark", "CanPulseGuide",
             "CanSetTracking", "CanSetGuideRates", "CanFindHome", "CanSlewAltAzAsync"):
    check(getattr(T, flag), flag)
check(not T.CanSetPierSide, "CanSetPierSide false (no forced flip)")
check(T.CanMoveAxis(TelescopeAxes.axisPrimary) and not T.CanMoveAxis(TelescopeAxes.axisTertiary),
      "CanMoveAxis")
rates = T.AxisRates(TelescopeAxes.axisPrimary)
check(len(rates) == 1 and rates[0].Maximum >= 1.0 and 0 < rates[0].Minimum < 0.01, "AxisRates")
check(abs(T.SiteLatitude - 4.6015) < 1e-3, f"SiteLatitude {T.SiteLatitude}")
check(0 <= T.SiderealTime < 24, "SiderealTime")
check(T.UTCDate.year >= 2024, "UTCDate")
check(sorted(int(r) for r in T.TrackingRates) == [0, 1, 2, 3], "TrackingRates")

# Parked at power-up: ConformU's parked checks.
check(T.AtPark, "AtPark at power-up")
expect(ParkedException, "slew while parked", T.SlewToCoordinatesAsync, 1.0, 10.0)
expect(ParkedException, "Tracking on while parked", setattr, T, "Tracking", True)
T.Tracking = False  # allowed while parked (ITelescopeV4)
T.Unpark()
wait(lambda: not T.AtPark, 5, "unparked")

# Bad values: InvalidValue (ConformU's RA −1 and 25, Dec ±100).
T.Tracking = True
for ra, dec in ((-1.0, 0.0), (25.0, 0.0), (1.0, 100.0), (1.0, -100.0)):
    expect(InvalidValueException, f"slew to {ra} h {dec}°", T.SlewToCoordinatesAsync, ra, dec)
    expect(InvalidValueException, f"sync to {ra} h {dec}°", T.SyncToCoordinates, ra, dec)
expect(InvalidValueException, "TargetRightAscension 25", setattr, T, "TargetRightAscension", 25.0)
expect(InvalidOperationException, "alt/az slew while tracking", T.SlewToAltAzAsync, 120.0, 45.0)

# A star an hour east of the meridian, 10° north: up from Bogotá at any time.
ra, dec = (T.SiderealTime + 1.0) % 24.0, 10.0
check(T.DestinationSideOfPier(ra, dec) == 1, "DestinationSideOfPier west (looking east)")
t0 = time.monotonic()
T.SlewToCoordinatesAsync(ra, dec)
returned = time.monotonic() - t0
check(T.Slewing, "Slewing true as soon as SlewToCoordinatesAsync returns")
figures["slew_async_return_s"] = round(returned, 4)
t_end = wait(lambda: not T.Slewing, 180, "slew ended")
figures["slew_s"] = round(t_end - t0, 1)
check(T.Tracking, "tracking after the slew")
check(T.SideOfPier == 1, f"SideOfPier {T.SideOfPier} after a slew east of the meridian")
miss = sep_arcsec(T.RightAscension, T.Declination, ra, dec)
figures["slew_reported_miss_arcsec"] = round(miss, 2)
check(miss < TOLERANCE, f"reported position {miss:.1f}″ from the slew's target")
check(abs(T.TargetRightAscension - ra) < 1e-9, "TargetRightAscension set by the slew")

# Sync 60′ off (ConformU), then back: the reported position follows at once, nothing moves.
T.SyncToCoordinates(ra, dec + 1.0)
moved = sep_arcsec(T.RightAscension, T.Declination, ra, dec + 1.0)
figures["sync_60arcmin_reported_arcsec"] = round(moved, 2)
check(moved < TOLERANCE, f"after a 60′ sync the position is {moved:.1f}″ from it")
time.sleep(2.0)
still = sep_arcsec(T.RightAscension, T.Declination, ra, dec + 1.0)
figures["sync_60arcmin_2s_later_arcsec"] = round(still, 2)
check(still < NOT_MOVED, f"2 s after the sync the position drifted to {still:.1f}″ (a sync moves nothing)")
T.SyncToCoordinates(ra, dec)
back = sep_arcsec(T.RightAscension, T.Declination, ra, dec)
figures["sync_back_reported_arcsec"] = round(back, 2)
check(back < TOLERANCE, f"sync back: {back:.1f}″")

# Guiding (PHD2): 2 s pulses each way, IsPulseGuiding while they last.
check(T.GuideRateRightAscension > 0 and T.GuideRateDeclination > 0, "guide rates")
for d in (GuideDirections.guideNorth, GuideDirections.guideSouth,
          GuideDirections.guideEast, GuideDirections.guideWest):
    ra0, dec0 = T.RightAscension, T.Declination
    t0 = time.monotonic()
    T.PulseGuide(d, 2000)
    check(T.IsPulseGuiding, f"IsPulseGuiding right after PulseGuide({d.name})")
    t_end = wait(lambda: not T.IsPulseGuiding, 6, f"pulse {d.name} over")
    # At least the pulse (ConformU allows up to 6 s for it to end: the wait above).
    check(t_end - t0 > 1.8, f"pulse {d.name} lasted {t_end - t0:.2f} s")
    # What the pulse moved, as reported (a figure: the axes settle after the pulse ends).
    name = d.name.removeprefix("guide").lower()
    dra = ((T.RightAscension - ra0 + 12.0) % 24.0 - 12.0) * 15.0 * 3600.0
    figures[f"pulse_{name}_ra_arcsec"] = round(dra, 2)
    figures[f"pulse_{name}_dec_arcsec"] = round((T.Declination - dec0) * 3600.0, 2)
# (alpyca's PulseGuide takes only its enum: send the bad direction as a raw PUT.)
expect(InvalidValueException, "pulse direction 4",
       lambda: T._put("pulseguide", Direction=4, Duration=100))

# Manual motion: 2 s on each axis at 0.5°/s, Slewing while it moves, then tracking again.
for axis in (TelescopeAxes.axisPrimary, TelescopeAxes.axisSecondary):
    T.MoveAxis(axis, 0.5)
    check(T.Slewing, f"Slewing during MoveAxis({axis.name})")
    time.sleep(2.0)
    T.MoveAxis(axis, 0.0)
    wait(lambda: not T.Slewing, 20, f"MoveAxis({axis.name}) settled")
    check(T.Tracking, f"tracking again after MoveAxis({axis.name})")
expect(InvalidValueException, "MoveAxis beyond AxisRates", T.MoveAxis, TelescopeAxes.axisPrimary, 50.0)

# State properties: latency as a client sees it (ConformU's target: 0.1 s), reported.
lat = []
for _ in range(200):
    t0 = time.perf_counter()
    T.RightAscension
    lat.append(time.perf_counter() - t0)
lat.sort()
figures["get_latency_ms_p50"] = round(1000 * statistics.median(lat), 3)
figures["get_latency_ms_p99"] = round(1000 * lat[int(0.99 * len(lat)) - 1], 3)
figures["get_latency_ms_max"] = round(1000 * lat[-1], 3)

# Park (ITelescopeV4: asynchronous, Slewing while parking, then AtPark).
T.Park()
check(T.Slewing and not T.AtPark, "Slewing, not yet AtPark, while parking")
wait(lambda: T.AtPark, 180, "AtPark")
check(not T.Slewing, "not slewing once parked")
expect(ParkedException, "MoveAxis while parked", T.MoveAxis, TelescopeAxes.axisPrimary, 0.5)
T.Connected = False
check(not T.Connected, "disconnected")
print(json.dumps(figures))
