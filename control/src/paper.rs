//! The paper's numbers, transcribed once: specification (Table 1), designs (Tables 4 and 5) and
//! reported results (Tables 6, 7 and 8). Everything that compares against the paper reads them
//! from here.

use crate::axis::{Axis, LoopKind};
use crate::controller::ControllerKind;
use crate::pid::PidGains;

/// Earth's rotation rate used by the paper, deg/s.
pub const SIDEREAL_RATE_DEG_S: f64 = 0.004166;
/// Drive limit, Hz.
pub const U_LIMIT_HZ: f64 = 350_000.0;
/// Sampling time of the paper's STM32 and of the control nodes, s.
pub const TS: f64 = 0.01;

/// Table 1 row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Requirement {
    pub reference: f64,
    pub tss_s: f64,
    pub overshoot_pct: f64,
    pub ess: f64,
}

pub fn requirement(axis: Axis, lp: LoopKind) -> Requirement {
    match (axis, lp) {
        (Axis::Ascension, LoopKind::Velocity) => Requirement {
            reference: 10.0,
            tss_s: 0.2,
            overshoot_pct: 5.0,
            ess: 0.0,
        },
        (Axis::Ascension, LoopKind::Position) => Requirement {
            reference: 90.0,
            tss_s: 60.0,
            overshoot_pct: 10.0,
            ess: 0.0,
        },
        (Axis::Declination, LoopKind::Velocity) => Requirement {
            reference: 10.0,
            tss_s: 0.5,
            overshoot_pct: 10.0,
            ess: 0.0,
        },
        (Axis::Declination, LoopKind::Position) => Requirement {
            reference: 180.0,
            tss_s: 60.0,
            overshoot_pct: 10.0,
            ess: 0.0,
        },
    }
}

/// Table 4 (position loops are PI: Kd = 0). The paper gives no derivative filter.
pub fn pid_gains(axis: Axis, lp: LoopKind) -> PidGains {
    let (kp, ki, kd) = match (axis, lp) {
        (Axis::Ascension, LoopKind::Velocity) => (73906.004, 1664184.219, 1916.48),
        (Axis::Ascension, LoopKind::Position) => (4277.848, 151.872, 0.0),
        (Axis::Declination, LoopKind::Velocity) => (-4430.4656, 115298.0189, 481.80),
        (Axis::Declination, LoopKind::Position) => (4530.099, 152.818, 0.0),
    };
    PidGains {
        kp,
        ki,
        kd,
        tf: 0.0,
    }
}

/// Table 5: `(K1, K2)` in MATLAB `tf2ss` state order.
pub fn sf_gains(axis: Axis, lp: LoopKind) -> (Vec<f64>, f64) {
    match (axis, lp) {
        (Axis::Ascension, LoopKind::Velocity) => (vec![187.98, 7248.94], 1664014.57),
        (Axis::Ascension, LoopKind::Position) => (vec![-45.34, -1542.6, 83.47], 80.0),
        (Axis::Declination, LoopKind::Velocity) => (vec![61.05, -561.74], 115297.94),
        (Axis::Declination, LoopKind::Position) => (vec![-28.05, -1994.56, 83.74], 60.0),
    }
}

/// What the paper reports for one scenario (Tables 6/7 and 8; Table 8 has one value per loop
/// and controller, shared by both tests).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Reported {
    pub tss_s: f64,
    pub overshoot_pct: f64,
    pub ess: f64,
    pub u_max_hz: f64,
}

/// `disturbance = false`: Table 6 (tracking); `true`: Table 7. `None` for MPC, which the
/// paper proposes but does not test.
pub fn reported(
    axis: Axis,
    lp: LoopKind,
    controller: ControllerKind,
    disturbance: bool,
) -> Option<Reported> {
    use Axis::*;
    use ControllerKind::*;
    use LoopKind::*;
    let (tss_s, overshoot_pct) = match (disturbance, controller, axis, lp) {
        (false, Pid, Ascension, Velocity) => (0.2, 10.0),
        (false, Pid, Ascension, Position) => (60.0, 4.74),
        (false, Pid, Declination, Velocity) => (0.56, 11.11),
        (false, Pid, Declination, Position) => (60.0, 1.62),
        (false, StateFeedback, Ascension, Velocity) => (0.22, 4.5),
        (false, StateFeedback, Ascension, Position) => (60.0, 0.0),
        (false, StateFeedback, Declination, Velocity) => (0.5, 9.8),
        (false, StateFeedback, Declination, Position) => (60.0, 0.0),
        (true, Pid, Ascension, Velocity) => (0.160, 15.3),
        (true, Pid, Ascension, Position) => (60.0, 10.0),
        (true, Pid, Declination, Velocity) => (0.5, 115.6),
        (true, Pid, Declination, Position) => (69.7, 20.11),
        (true, StateFeedback, Ascension, Velocity) => (0.160, 15.6),
        (true, StateFeedback, Ascension, Position) => (55.0, 111.11),
        (true, StateFeedback, Declination, Velocity) => (0.5, 116.4),
        (true, StateFeedback, Declination, Position) => (57.0, 137.77),
        (_, Mpc, _, _) => return None,
    };
    let u_max_hz = match (controller, axis, lp) {
        (Pid, _, _) => 350_000.0,
        (StateFeedback, Ascension, Velocity) => 162_000.0,
        (StateFeedback, Ascension, Position) => 190_000.0,
        (StateFeedback, Declination, Velocity) => 170_000.0,
        (StateFeedback, Declination, Position) => 180_000.0,
        (Mpc, _, _) => return None,
    };
    Some(Reported {
        tss_s,
        overshoot_pct,
        ess: 0.0,
        u_max_hz,
    })
}

/// The observatory of the paper: Observatorio Astronómico, Universidad Sergio Arboleda,
/// Bogotá, with a typical night's air for refraction. The shipped `[site]` holds the same
/// (`tests/config.rs` keeps them equal); a deployment's configuration is what the mount uses.
pub fn site() -> crate::astro::Site {
    crate::astro::Site {
        latitude_deg: 4.6015,
        longitude_deg: -74.0661,
        height_m: 2640.0,
        dut1_s: 0.0,
        pressure_hpa: 750.0,
        temperature_c: 14.0,
        relative_humidity: 0.7,
        wavelength_um: 0.55,
    }
}

/// The paper's park (section VI): RA 0°, Dec −90°, counterweight down and the tube on the
/// polar axis; the incremental encoders count from here.
pub const PARK_DEG: [f64; 2] = [0.0, -90.0];

/// The mount's working area with the paper's links (section VI) and the shipped limits
/// (`[mount]`; `tests/config.rs` keeps them equal).
pub fn working_area() -> crate::mount::WorkingArea {
    crate::mount::WorkingArea {
        geometry: crate::kinematics::MountGeometry {
            alpha_deg: 85.3985,
            l1_m: 0.35,
            l2_m: 1.1,
            rear_m: 0.45,
            tube_radius_m: 0.2,
        },
        ra_range_deg: [-100.0, 100.0],
        dec_range_deg: [-180.0, 180.0],
        horizon_deg: 10.0,
        flip_limit_deg: 5.0,
        pier: crate::mount::Pier {
            radius_m: 0.12,
            top_m: -0.5,
        },
        zones: Vec::new(),
    }
}
