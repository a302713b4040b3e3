//! The coordinator alone, on an explicit time, with axes that do at once what they are told
//! (no loop dynamics, no bus): slews, park and home, the settings, the planner's refusals.

use super::*;
use torus_control::paper;
use torus_protocol::telescope::Equatorial;

const TS: f64 = 0.01;
/// Betelgeuse (ICRS), about 2.5 h east of the meridian at [`EPOCH`].
const BETELGEUSE: Equatorial = Equatorial {
    ra_h: 5.919_529,
    dec_deg: 7.407_064,
};
const EPOCH: &str = "2026-12-12T03:00:00Z";

/// The mount at the paper's observatory, the shipped slew limits, parked at power-up.
pub(super) fn setup() -> MountSetup {
    MountSetup {
        area: paper::working_area(),
        frame: MountFrame {
            park: paper::PARK_DEG,
        },
        site: paper::site(),
        clock: MountClock::Simulated { epoch: epoch() },
        period_s: TS,
        slew_velocity_deg_s: 4.0,
        slew_acceleration_deg_s2: 2.0,
        starts_parked: true,
        pointing: PointingModel::default(),
        guide_rate_arcsec_s: [GUIDE_RATE_DEFAULT; 2],
        utc_offset_s: 0.0,
    }
}

fn epoch() -> Utc {
    Utc::parse_rfc3339(EPOCH).expect("epoch")
}

/// The coordinator and two axes that follow its setpoints exactly: a position setpoint is
/// where the axis is next cycle, a velocity or a ramp is integrated over the period; the
/// last setpoint holds while none is sent (as the axis controllers keep theirs).
struct Bench {
    mount: MountCoordinator,
    axes: [f64; 2],
    last: Option<(f64, AxisSetpoints)>,
    t: f64,
}

impl Bench {
    fn new() -> Self {
        let mut mount = MountCoordinator::new(setup());
        mount.set_reference(epoch());
        for k in 0..2 {
            mount.on_axis_state(k, AxisState::Running);
            mount.on_drive_state(k, DriveState::Enabled);
            mount.on_axis_position(k, 0.0);
        }
        Bench {
            mount,
            axes: [0.0; 2],
            last: None,
            t: 0.0,
        }
    }

    fn command(&mut self, cmd: TelescopeCommand) -> Result<(), String> {
        self.mount.command(self.t, cmd)
    }

    /// One period: telemetry in, setpoints out, the axes move.
    fn cycle(&mut self) -> Option<AxisSetpoints> {
        for k in 0..2 {
            self.mount.on_axis_position(k, self.axes[k]);
        }
        let sp = self.mount.step(self.t);
        if let Some(sp) = sp {
            self.last = Some((self.t, sp));
        }
        self.t += TS;
        if let Some((since, last)) = self.last {
            for (k, s) in last.iter().enumerate() {
                self.axes[k] = match *s {
                    AxisSetpoint::Position(p) => p,
                    AxisSetpoint::Velocity(v) => self.axes[k] + v * TS,
                    AxisSetpoint::Ramp { position, rate } => position + rate * (self.t - since),
                };
            }
        }
        sp
    }

    /// Cycles until `done` or `limit_s` of simulated time; the setpoints sent meanwhile.
    fn run_until(
        &mut self,
        limit_s: f64,
        done: impl Fn(&MountCoordinator) -> bool,
    ) -> Vec<AxisSetpoints> {
        let end = self.t + limit_s;
        let mut sent = Vec::new();
        while !done(&self.mount) {
            assert!(
                self.t < end,
                "not done in {limit_s} s: {:?}",
                self.mount.state()
            );
            sent.extend(self.cycle());
        }
        sent
    }

    fn unparked(mut self) -> Self {
        self.command(TelescopeCommand::Unpark).expect("unpark");
        self.cycle();
        self
    }

    /// Unparked, slewed to Betelgeuse and tracking it.
    fn tracking(self) -> Self {
        let mut b = self.unparked();
        b.command(TelescopeCommand::Goto(BETELGEUSE)).expect("goto");
        b.run_until(120.0, |m| m.state() == TelescopeState::Tracking);
        b
    }

    fn off_target_arcsec(&self) -> f64 {
        let p = self.mount.pointing_at(self.t).expect("pointing");
        separation_arcsec(
            (p.ra_h * 15.0, p.dec_deg),
            (BETELGEUSE.ra_h * 15.0, BETELGEUSE.dec_deg),
        )
    }
}

#[test]
fn parked_at_power_up_it_refuses_to_move_until_unparked() {
    let mut b = Bench::new();
    assert_eq!(b.mount.state(), TelescopeState::Parked);
    assert!(b.command(TelescopeCommand::Goto(BETELGEUSE)).is_err());
    assert_eq!(b.mount.refusal().0, RefusalCode::Parked);
    assert_eq!(
        b.cycle(),
        None,
        "parked at power-up: the axes stand at park already"
    );
    b.command(TelescopeCommand::Unpark).expect("unpark");
    assert_eq!(b.mount.state(), TelescopeState::Stopped);
    assert!(b.mount.at_home());
    // Holding still: the hold is sent at once, then refreshed once a second.
    let sent = (0..250).filter_map(|_| b.cycle()).collect::<Vec<_>>();
    assert_eq!(sent.len(), 3, "{sent:?}");
    assert!(sent.iter().all(|s| *s == [AxisSetpoint::Position(0.0); 2]));
}

#[test]
fn a_goto_slews_within_the_limits_and_tracks_on_the_target() {
    let mut b = Bench::new().unparked();
    b.command(TelescopeCommand::Goto(BETELGEUSE)).expect("goto");
    assert_eq!(b.mount.state(), TelescopeState::Slewing);
    assert!(b.mount.is_tracking(), "slewing to a target it will track");
    let start = b.t;
    let sent = b.run_until(120.0, |m| m.state() == TelescopeState::Tracking);
    let fastest = sent
        .iter()
        .flatten()
        .filter_map(|s| match s {
            AxisSetpoint::Velocity(v) => Some(v.abs()),
            _ => None,
        })
        .fold(0.0, f64::max);
    assert!(
        fastest > 3.0 && fastest <= 1.25 * 4.0 + 1e-9,
        "slew velocity {fastest}"
    );
    assert!(b.t - start > 10.0, "a slew of tens of degrees at 4°/s");
    // Tracking is declared once the reported place is on the target.
    assert!(
        b.off_target_arcsec() <= ARRIVE_ARCSEC,
        "{}″",
        b.off_target_arcsec()
    );
    // Tracking sends the place and its rate each cycle: the RA axis at the sidereal rate.
    let Some(
        [
            AxisSetpoint::Ramp { rate, .. },
            AxisSetpoint::Ramp { rate: dec_rate, .. },
        ],
    ) = b.cycle()
    else {
        panic!("tracking sends ramps");
    };
    let sidereal = rate::SIDEREAL / 3600.0;
    assert!((rate.abs() - sidereal).abs() < 0.02 * sidereal, "{rate}");
    assert!(dec_rate.abs() < 1e-3 * sidereal, "{dec_rate}");
    // Ten minutes on: still on the target.
    for _ in 0..60_000 {
        b.cycle();
    }
    assert_eq!(b.mount.state(), TelescopeState::Tracking);
    assert!(b.off_target_arcsec() <= 2.0, "{}″", b.off_target_arcsec());
}

#[test]
fn park_goes_to_the_park_pose_and_home_stops_at_home() {
    let mut b = Bench::new().tracking();
    b.command(TelescopeCommand::Park).expect("park");
    assert_eq!(b.mount.state(), TelescopeState::Parking);
    b.run_until(120.0, |m| m.state() == TelescopeState::Parked);
    b.cycle();
    assert!(
        b.axes.iter().all(|a| a.abs() < SETTLE_TOL_DEG),
        "{:?}",
        b.axes
    );
    assert!(!b.mount.is_tracking());
    for refused in [
        TelescopeCommand::Goto(BETELGEUSE),
        TelescopeCommand::Home,
        TelescopeCommand::Guide {
            direction: GuideDirection::North,
            duration_ms: 100,
        },
    ] {
        assert!(b.command(refused).is_err());
        assert_eq!(b.mount.refusal().0, RefusalCode::Parked);
    }

    let mut b = Bench::new().tracking();
    b.command(TelescopeCommand::Home).expect("home");
    b.run_until(120.0, |m| m.state() == TelescopeState::Stopped);
    assert!(b.mount.at_home());
    assert!(!b.mount.is_tracking());
}

#[test]
fn settings_that_move_the_sky_wait_for_the_slew_and_are_persisted_once() {
    let mut b = Bench::new().unparked();
    b.command(TelescopeCommand::Goto(BETELGEUSE)).expect("goto");
    b.cycle();
    let latitude = TelescopeCommand::Set {
        key: SettingKey::Latitude,
        value: 4.7,
    };
    assert!(b.command(latitude).is_err());
    assert_eq!(b.mount.refusal().0, RefusalCode::Busy);
    let guide = TelescopeCommand::Set {
        key: SettingKey::GuideRateRa,
        value: 5.0,
    };
    b.command(guide).expect("a guide rate moves nothing");
    assert!(
        b.command(TelescopeCommand::SetPark).is_err(),
        "not while slewing"
    );
    assert_eq!(
        b.mount
            .take_changed_settings()
            .map(|s| s.guide_rate_arcsec_s),
        Some([5.0, GUIDE_RATE_DEFAULT])
    );
    assert_eq!(b.mount.take_changed_settings(), None);
    let bad = TelescopeCommand::Set {
        key: SettingKey::Longitude,
        value: 200.0,
    };
    b.run_until(120.0, |m| m.state() == TelescopeState::Tracking);
    assert!(b.command(bad).is_err());
    assert_eq!(b.mount.refusal().0, RefusalCode::BadRequest);
    b.command(latitude).expect("arrived");
    assert_eq!(b.mount.setting(SettingKey::Latitude), 4.7);
    // The pose where it stands becomes the park, persisted with the rest.
    b.command(TelescopeCommand::Stop).expect("stop");
    b.cycle();
    b.command(TelescopeCommand::SetPark).expect("set park");
    let park = b.mount.take_changed_settings().expect("changed").park_deg;
    let here = b.mount.measured_axes().expect("axes");
    assert!((park[0] - here.ra_deg).abs() < 1e-9 && (park[1] - here.dec_deg).abs() < 1e-9);
}

#[test]
fn a_faulted_axis_stops_the_slew_and_says_which() {
    let mut b = Bench::new().unparked();
    b.command(TelescopeCommand::Goto(BETELGEUSE)).expect("goto");
    for _ in 0..100 {
        b.cycle();
    }
    b.mount.on_axis_state(1, AxisState::Fault);
    assert_eq!(b.cycle(), None, "nothing commanded to a faulted axis");
    assert_eq!(b.mount.state(), TelescopeState::Stopped);
    let (code, reason) = b.mount.refusal();
    assert_eq!(code, RefusalCode::NotReady);
    assert!(reason.contains("declination"), "{reason}");
    assert!(b.command(TelescopeCommand::Goto(BETELGEUSE)).is_err());
}
