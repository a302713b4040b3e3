//! What the mount says on the bus: its status, motion, position, horizontal place and clock,
//! as CAN frames of the telescope block (the shell sends them).

use super::*;

impl MountCoordinator {
    pub fn status(&self) -> Message {
        Message::TelescopeStatus {
            state: self.state(),
            pier_side: match self.side {
                Some(PierSide::East) => PierSideCode::East,
                Some(PierSide::West) => PierSideCode::West,
                None => PierSideCode::Unknown,
            },
            track: self.sky.mode(),
            refusal: self.refusal,
            time_to_target_s: self.time_to_target_s as f32,
            following_error_arcsec: self.following_error_arcsec as f32,
        }
    }

    /// Guiding and manual motion, for the status that goes with every `status`.
    pub fn motion(&self, t: f64) -> Message {
        let left = self
            .guide_left(t)
            .map(|s| (s * 1000.0).round().min(65535.0) as u16);
        Message::TelescopeMotion {
            guiding: self.guiding_bits(),
            moving: self.moving_bits(),
            guide_left_ra_ms: left[0],
            guide_left_dec_ms: left[1],
            flags: u8::from(self.is_tracking()) | (u8::from(self.at_home()) << 1),
        }
    }

    /// The frames that say where the tube points and the mount's time, sent before every
    /// status (none for what the mount does not know yet).
    pub fn pointing_frames(&self, t: f64) -> Vec<Message> {
        let mut out = Vec::with_capacity(3);
        if let Some(utc) = self.utc_at(t) {
            let unix = utc.unix_seconds();
            if (0.0..f64::from(u32::MAX)).contains(&unix) {
                let s = unix.floor();
                out.push(Message::TelescopeClock {
                    utc_s: s as u32,
                    utc_us: (((unix - s) * 1e6) as u32).min(999_999),
                });
            }
        }
        if let Some(p) = self.pointing_at(t) {
            // f32 rounding must not carry a place onto the open end of its range.
            let wrap = |v: f64, top: f32| {
                let v = v as f32;
                if v >= top { 0.0 } else { v }
            };
            out.push(Message::TelescopePosition {
                ra_h: wrap(p.ra_h, 24.0),
                dec_deg: p.dec_deg as f32,
            });
            out.push(Message::TelescopeHorizontal {
                alt_deg: p.alt_deg as f32,
                az_deg: wrap(p.az_deg, 360.0),
            });
        }
        out
    }
}
