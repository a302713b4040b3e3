//! The one INDI device, "Torus Mount": the standard telescope properties, named as INDI's own
//! telescope drivers name them, refreshed from the mount's status, and what a client's
//! `new*Vector` asks of the telescope service. No mount logic: each property maps onto a
//! command or a status field.

use torus_protocol::can::{
    AxisState, GuideDirection, ModelTerm, PierSideCode, RefusalCode, SettingKey, TelescopeAxis,
    TelescopeState, TrackMode,
};
use torus_protocol::documents::PointingDocument;
use torus_protocol::remote::{TelescopeCommandMsg, TelescopeStatusMsg};
use torus_protocol::telescope::{TelescopeCommand, rate};

mod apply;

use super::property::{Kind, Perm, State, Vector};
use super::xml::Element;
use crate::mount_client::{Epoch, MountClient, Refusal, is_slewing};
use crate::service::TelescopeService;

pub const DEVICE: &str = "Torus Mount";
/// DRIVER_INTERFACE: TELESCOPE (1) | GUIDER (4), how KStars classifies the device.
pub const DRIVER_INTERFACE: u32 = 1 | 4;
pub(super) const SIDEREAL: f64 = rate::SIDEREAL;

/// TELESCOPE_TRACK_MODE's switches, from the vocabulary: `TRACK_SIDEREAL`, `TRACK_LUNAR`, … as
/// INDI's drivers name them, one per mode a person picks (`King` included).
pub(super) fn track_switches() -> &'static [(TrackMode, &'static str, &'static str)] {
    static SWITCHES: std::sync::LazyLock<Vec<(TrackMode, &'static str, &'static str)>> =
        std::sync::LazyLock::new(|| {
            TrackMode::rates()
                .map(|m| {
                    // Once per process: the property builder keeps `&'static str` names.
                    let name: &'static str =
                        Box::leak(format!("TRACK_{}", m.name().to_uppercase()).into_boxed_str());
                    (m, name, m.name())
                })
                .collect()
        });
    &SWITCHES
}

fn track_switch(mode: TrackMode) -> Option<&'static str> {
    track_switches()
        .iter()
        .find(|(m, ..)| *m == mode)
        .map(|(_, name, _)| *name)
}

#[derive(Debug, Clone, Copy)]
pub struct IndiOptions {
    pub move_min_deg_s: f64,
    pub move_max_deg_s: f64,
}

/// What a client's message led to: messages for every client.
pub type Broadcast = Vec<String>;

pub struct TorusDevice {
    props: Vec<Vector>,
    opts: IndiOptions,
    /// A refusal or alert shown on a property until its state changes on its own.
    alerts: Vec<&'static str>,
}

impl TorusDevice {
    pub fn new(opts: IndiOptions) -> Self {
        let props = super::vectors::all();
        Self {
            props,
            opts,
            alerts: Vec::new(),
        }
    }

    fn prop(&self, name: &str) -> Option<&Vector> {
        self.props.iter().find(|p| p.name == name)
    }

    fn prop_mut(&mut self, name: &str) -> Option<&mut Vector> {
        self.props.iter_mut().find(|p| p.name == name)
    }

    /// `getProperties`: every property (or the one named), for one client.
    pub fn defs(&self, device: Option<&str>, name: Option<&str>, ts: &str) -> Vec<String> {
        if device.is_some_and(|d| d != DEVICE) {
            return Vec::new();
        }
        self.props
            .iter()
            .filter(|p| name.is_none_or(|n| n == p.name))
            .map(|p| p.def(DEVICE, ts))
            .collect()
    }

    /// Bring the properties up to the mount's last status; a `set*Vector` for each that
    /// changed.
    pub fn refresh<S: TelescopeService>(&mut self, mount: &MountClient<S>, ts: &str) -> Broadcast {
        let before = self.props.clone();
        self.update(mount);
        self.props
            .iter()
            .zip(&before)
            .filter(|(now, was)| now != was)
            .map(|(now, _)| now.set(DEVICE, ts, None))
            .collect()
    }

    fn update<S: TelescopeService>(&mut self, mount: &MountClient<S>) {
        let heard = mount.status();
        let light = if heard.is_ok() {
            State::Ok
        } else {
            State::Alert
        };
        if let Some(p) = self.prop_mut("TORUS_LINK") {
            p.state = light;
            p.members[0].value = super::property::Value::Light(light);
        }
        let Ok(s) = heard else { return };
        if let Some(p) = self.prop_mut("CONNECTION")
            && p.state == State::Busy
            && p.chosen() == Some("CONNECT")
        {
            p.state = State::Ok;
        }
        self.show_position(&s, mount);
        self.show_state(&s);
        self.show_axes(mount);
        self.show_time_and_site(mount);
    }

    /// Where it points (JNow), where it is to go, alt/az.
    fn show_position<S: TelescopeService>(
        &mut self,
        s: &TelescopeStatusMsg,
        mount: &MountClient<S>,
    ) {
        let alerted = |me: &Self, name: &str| me.alerts.contains(&name);
        let slewing = is_slewing(s);
        if let Ok(Some((ra, dec))) = mount.position(Epoch::JNow) {
            let alert = alerted(self, "EQUATORIAL_EOD_COORD");
            if let Some(p) = self.prop_mut("EQUATORIAL_EOD_COORD") {
                p.set_number("RA", ra);
                p.set_number("DEC", dec);
                p.state = if slewing {
                    State::Busy
                } else if alert {
                    State::Alert
                } else {
                    State::Ok
                };
            }
        }
        if let Some(t) = s.target
            && let Ok((ra, dec)) = mount.from_icrs(Epoch::JNow, t.ra_h, t.dec_deg)
            && let Some(p) = self.prop_mut("TARGET_EOD_COORD")
        {
            p.set_number("RA", ra);
            p.set_number("DEC", dec);
            p.state = State::Ok;
        }
        if let Some(p) = self.prop_mut("HORIZONTAL_COORD") {
            p.set_number("AZ", s.az_deg.rem_euclid(360.0));
            p.set_number("ALT", s.alt_deg);
            p.state = State::Ok;
        }
    }

    /// Park, tracking, pier side, guiding and motion, the mount's state and reason, LST, the
    /// axes' angles.
    fn show_state(&mut self, s: &TelescopeStatusMsg) {
        let state = Some(s.state);
        if let Some(p) = self.prop_mut("TELESCOPE_PARK") {
            match state {
                Some(TelescopeState::Parked) => {
                    p.choose("PARK");
                    p.state = State::Ok;
                }
                Some(TelescopeState::Parking) => {
                    p.choose("PARK");
                    p.state = State::Busy;
                }
                _ => {
                    p.choose("UNPARK");
                    p.state = State::Ok;
                }
            }
        }
        let tracking = s.tracking;
        if let Some(p) = self.prop_mut("TELESCOPE_TRACK_STATE") {
            p.choose(if tracking { "TRACK_ON" } else { "TRACK_OFF" });
            p.state = if tracking { State::Busy } else { State::Idle };
        }
        if tracking && let Some(p) = self.prop_mut("TELESCOPE_TRACK_MODE") {
            p.choose(track_switch(s.track).unwrap_or("TRACK_SIDEREAL"));
            p.state = State::Ok;
        }
        if let Some(p) = self.prop_mut("TELESCOPE_PIER_SIDE") {
            match Some(s.pier_side) {
                Some(PierSideCode::West) => p.choose("PIER_WEST"),
                Some(PierSideCode::East) => p.choose("PIER_EAST"),
                _ => p.choose(""),
            }
            p.state = State::Ok;
        }
        for (name, bits) in [
            ("TELESCOPE_TIMED_GUIDE_NS", 0b0011u8),
            ("TELESCOPE_TIMED_GUIDE_WE", 0b1100),
        ] {
            let busy = s.guiding & bits != 0;
            if let Some(p) = self.prop_mut(name) {
                if busy {
                    p.state = State::Busy;
                } else if p.state == State::Busy {
                    p.state = State::Ok;
                    for m in p.members.iter().map(|m| m.name).collect::<Vec<_>>() {
                        p.set_number(m, 0.0);
                    }
                }
            }
        }
        for (name, bit) in [
            ("TELESCOPE_MOTION_NS", 0b10u8),
            ("TELESCOPE_MOTION_WE", 0b01),
        ] {
            if s.moving & bit == 0
                && let Some(p) = self.prop_mut(name)
                && p.chosen().is_some()
            {
                p.choose("");
                p.state = State::Idle;
            }
        }
        if let Some(p) = self.prop_mut("TORUS_STATE") {
            let words = state.map_or("unknown".to_string(), |st| format!("{st:?}"));
            p.set_text("STATE", &words);
            p.set_text("REASON", &s.reason);
            p.state = if s.refusal == RefusalCode::None {
                State::Ok
            } else {
                State::Alert
            };
        }
        if let Some(p) = self.prop_mut("TIME_LST") {
            p.set_number("LST", s.lst_h);
            p.state = State::Ok;
        }
        if let Some(p) = self.prop_mut("TORUS_AXES") {
            p.set_number("AXIS_HA", s.axis_ra_deg);
            p.set_number("AXIS_DEC", s.axis_dec_deg);
            p.set_number("FOLLOWING_ERROR", f64::from(s.following_error_arcsec));
            p.state = State::Ok;
        }
    }

    /// Each axis's state and faults, from the bridge's telemetry.
    fn show_axes<S: TelescopeService>(&mut self, mount: &MountClient<S>) {
        let axes = mount.service().view().axes;
        if let Some(p) = self.prop_mut("TORUS_AXIS_STATE") {
            let mut trouble = false;
            for (a, state, faults) in [(0, "RA_STATE", "RA_FAULTS"), (1, "DEC_STATE", "DEC_FAULTS")]
            {
                let Some(msg) = &axes[a] else { continue };
                let st = Some(msg.state);
                trouble |=
                    msg.faults != 0 || matches!(st, Some(AxisState::Fault | AxisState::EStopped));
                p.set_text(state, st.map_or("unknown", AxisState::name));
                p.set_text(faults, &msg.fault_words());
            }
            if axes.iter().any(Option::is_some) {
                p.state = if trouble { State::Alert } else { State::Ok };
            }
        }
    }

    /// The mount's clock and the site, guide and tracking rates, park from its settings.
    fn show_time_and_site<S: TelescopeService>(&mut self, mount: &MountClient<S>) {
        if let Ok(unix) = mount.utc_now()
            && let Some(p) = self.prop_mut("TIME_UTC")
        {
            let iso = crate::civil_time::iso8601(unix.floor());
            p.set_text("UTC", &iso[..19]);
            p.state = State::Ok;
        }
        if let Ok(st) = mount.settings() {
            let zone = (st.longitude_deg / 15.0).round();
            if let Some(p) = self.prop_mut("TIME_UTC") {
                p.set_text("OFFSET", &format!("{zone:.2}"));
            }
            if let Some(p) = self.prop_mut("GEOGRAPHIC_COORD") {
                p.set_number("LAT", st.latitude_deg);
                p.set_number("LONG", st.longitude_deg.rem_euclid(360.0));
                p.set_number("ELEV", st.elevation_m);
                p.state = State::Ok;
            }
            if let Some(p) = self.prop_mut("GUIDE_RATE") {
                p.set_number("GUIDE_RATE_WE", st.guide_rate_ra_arcsec_s / SIDEREAL);
                p.set_number("GUIDE_RATE_NS", st.guide_rate_dec_arcsec_s / SIDEREAL);
                p.state = State::Ok;
            }
            if let Some(p) = self.prop_mut("TELESCOPE_TRACK_RATE") {
                p.set_number("TRACK_RATE_RA", SIDEREAL + st.ra_rate_offset_arcsec_s);
                p.set_number("TRACK_RATE_DE", st.dec_rate_offset_arcsec_s);
                p.state = State::Ok;
            }
            if let Some(p) = self.prop_mut("TELESCOPE_PARK_POSITION") {
                p.set_number("PARK_HA", st.park_ra_deg);
                p.set_number("PARK_DEC", st.park_dec_deg);
                p.state = State::Ok;
            }
        }
    }

    /// The pointing model in force, from the bridge's `config/pointing` document; a
    /// `set*Vector` if it changed.
    pub fn take_pointing(&mut self, doc: &PointingDocument, ts: &str) -> Broadcast {
        let Some(p) = self.prop_mut("TORUS_POINTING") else {
            return Vec::new();
        };
        let before = p.clone();
        let number = |v: Option<f32>| v.map_or(0.0, f64::from);
        p.set_number("OBSERVATIONS", f64::from(doc.observations));
        p.set_number("RMS_BEFORE", number(doc.rms_before_arcsec));
        p.set_number("RMS_AFTER", number(doc.rms_after_arcsec));
        for t in ModelTerm::ALL.iter().filter(|t| **t != ModelTerm::Rms) {
            // A term not fitted reads 0: it contributes nothing.
            p.set_number(
                t.name(),
                number(doc.terms_arcsec.get(t.name()).map(|t| t.value)),
            );
        }
        p.state = if doc.observations > 0 {
            State::Ok
        } else {
            State::Idle
        };
        if *p == before {
            Vec::new()
        } else {
            vec![p.set(DEVICE, ts, None)]
        }
    }

    fn alert(&mut self, name: &'static str, ts: &str, reason: String) -> Broadcast {
        tracing::info!("INDI {name}: {reason}");
        if !self.alerts.contains(&name) {
            self.alerts.push(name);
        }
        match self.prop_mut(name) {
            Some(p) => {
                p.state = State::Alert;
                vec![p.set(DEVICE, ts, Some(&reason))]
            }
            None => vec![super::property::message(DEVICE, ts, &reason)],
        }
    }

    fn choose(&mut self, name: &str, member: &str) {
        if let Some(p) = self.prop_mut(name) {
            p.choose(member);
        }
    }

    fn chosen(&self, name: &str) -> Option<&'static str> {
        self.prop(name).and_then(Vector::chosen)
    }

    /// The mode TELESCOPE_TRACK_MODE names, and the custom rates with it.
    async fn track<S: TelescopeService>(
        &self,
        mount: &MountClient<S>,
        on: bool,
    ) -> Result<(), String> {
        let s = mount.status().map_err(|e| e.to_string())?;
        if s.state == TelescopeState::Parked {
            return Err("parked: unpark first".into());
        }
        let mode = if !on {
            TrackMode::Off
        } else {
            let chosen = self.chosen("TELESCOPE_TRACK_MODE");
            track_switches()
                .iter()
                .find(|(_, name, _)| Some(*name) == chosen)
                .map_or(TrackMode::Sidereal, |(m, ..)| *m)
        };
        let rates = self.prop("TELESCOPE_TRACK_RATE");
        let ra = rates
            .and_then(|p| p.number_of("TRACK_RATE_RA"))
            .unwrap_or(SIDEREAL);
        let de = rates
            .and_then(|p| p.number_of("TRACK_RATE_DE"))
            .unwrap_or(0.0);
        ask(
            mount,
            TelescopeCommandMsg::new(TelescopeCommand::track(mode, ra, de)),
        )
        .await
    }

    /// EQUATORIAL_EOD_COORD set: ON_COORD_SET says slew (TRACK and SLEW both track on
    /// arrival: the mount tracks what it went to) or sync.
    async fn coord_set<S: TelescopeService>(
        &mut self,
        mount: &MountClient<S>,
        ra: f64,
        dec: f64,
    ) -> Result<Option<String>, String> {
        torus_protocol::telescope::Equatorial::new(ra, dec)?;
        let (ira, idec) = mount
            .to_icrs(Epoch::JNow, ra, dec)
            .map_err(|e| e.to_string())?;
        if self.chosen("ON_COORD_SET") == Some("SYNC") {
            ask(
                mount,
                TelescopeCommandMsg::new(TelescopeCommand::sync(ira, idec)),
            )
            .await?;
            return Ok(Some("synced".into()));
        }
        ask(
            mount,
            TelescopeCommandMsg::new(TelescopeCommand::goto(ira, idec)),
        )
        .await?;
        if let Some(p) = self.prop_mut("EQUATORIAL_EOD_COORD") {
            p.state = State::Busy;
        }
        if let Some(p) = self.prop_mut("TARGET_EOD_COORD") {
            p.set_number("RA", ra);
            p.set_number("DEC", dec);
        }
        Ok(Some("slewing".into()))
    }

    fn move_rate<S: TelescopeService>(&self, mount: &MountClient<S>) -> f64 {
        let guide = mount
            .settings()
            .map(|s| s.guide_rate_ra_arcsec_s)
            .unwrap_or(SIDEREAL / 2.0)
            / 3600.0;
        let max = self.opts.move_max_deg_s;
        let r = match self.chosen("TELESCOPE_SLEW_RATE") {
            Some("SLEW_GUIDE") => guide,
            Some("SLEW_FIND") => max / 4.0,
            Some("SLEW_MAX") => max,
            _ => 16.0 * SIDEREAL / 3600.0,
        };
        r.clamp(self.opts.move_min_deg_s, max.max(self.opts.move_min_deg_s))
    }
}

/// INDI numbers are decimal or sexagesimal (`5:55:10.3`, `-16 42 58`).
pub fn parse_number(t: &str) -> Option<f64> {
    let t = t.trim();
    if let Ok(x) = t.parse::<f64>() {
        return Some(x);
    }
    let neg = t.starts_with('-');
    let parts: Vec<f64> = t
        .trim_start_matches(['-', '+'])
        .split([':', ' ', ';'])
        .filter(|p| !p.is_empty())
        .map(|p| p.parse::<f64>().ok())
        .collect::<Option<_>>()?;
    if parts.is_empty() || parts.len() > 3 || parts.iter().skip(1).any(|p| *p < 0.0 || *p >= 60.0) {
        return None;
    }
    let v = parts[0] + parts.get(1).unwrap_or(&0.0) / 60.0 + parts.get(2).unwrap_or(&0.0) / 3600.0;
    Some(if neg { -v } else { v })
}

async fn ask<S: TelescopeService>(
    mount: &MountClient<S>,
    cmd: TelescopeCommandMsg,
) -> Result<(), String> {
    mount.ask(cmd).await.map(|_| ()).map_err(|e| match e {
        Refusal::Mount {
            code: RefusalCode::Parked,
            ..
        } => "parked: unpark first".into(),
        e => e.to_string(),
    })
}

/// A number member that writes a mount setting: which values it takes, the refusal of the
/// others, and how its value becomes the setting's.
struct SettingMember {
    member: &'static str,
    key: SettingKey,
    valid: fn(f64) -> bool,
    invalid: fn(&str, f64) -> String,
    to_setting: fn(f64) -> f64,
}

/// Write every member the client sent; each valid one is set, and the last failure (a value
/// out of range, not a number, or the mount's refusal) is the property's outcome.
async fn set_members<S: TelescopeService>(
    mount: &MountClient<S>,
    number: &(impl Fn(&str) -> Result<Option<f64>, String> + Sync),
    members: &[SettingMember],
) -> Result<Option<String>, String> {
    let mut r = Ok(None);
    for m in members {
        match number(m.member) {
            Ok(Some(x)) if (m.valid)(x) => {
                if let Err(e) = set(mount, m.key, (m.to_setting)(x)).await {
                    r = Err(e);
                }
            }
            Ok(Some(x)) => r = Err((m.invalid)(m.member, x)),
            Ok(None) => {}
            Err(e) => r = Err(e),
        }
    }
    r
}

async fn set<S: TelescopeService>(
    mount: &MountClient<S>,
    key: SettingKey,
    value: f64,
) -> Result<(), String> {
    mount.set(key, value).await.map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{FakeMount, status};
    use torus_protocol::can::{FaultCode, SetpointMode};
    use torus_protocol::documents::PointingTerm;
    use torus_protocol::remote::{AxisStateMsg, VERSION};

    fn device() -> TorusDevice {
        TorusDevice::new(IndiOptions {
            move_min_deg_s: 0.01,
            move_max_deg_s: 4.0,
        })
    }

    fn axis(axis: u8, state: AxisState, faults: u32) -> AxisStateMsg {
        AxisStateMsg {
            version: VERSION,
            axis,
            time_s: 1.0,
            mode: SetpointMode::Velocity,
            state,
            setpoint: 0.0,
            position_deg: 0.0,
            velocity_deg_s: 0.0,
            command_hz: 0.0,
            faults,
        }
    }

    #[test]
    fn the_torus_group_is_defined_with_the_standard_properties() {
        let defs = device().defs(None, None, "2026-12-18T00:00:00").join("");
        for name in [
            "EQUATORIAL_EOD_COORD",
            "TELESCOPE_TIMED_GUIDE_NS",
            "TORUS_AXIS_STATE",
            "TORUS_POINTING",
            "TORUS_LINK",
        ] {
            assert!(defs.contains(&format!("name=\"{name}\"")), "{name}");
        }
        assert!(defs.contains("name=\"DAF\""), "every TPOINT term");
        assert!(device().defs(Some("Other"), None, "t").is_empty());
    }

    #[test]
    fn axis_states_and_faults_in_words_alert_when_an_axis_faulted() {
        let mount = MountClient::new(FakeMount::new(status(TelescopeState::Tracking, 0)), false);
        let mut d = device();
        mount.service().view.send_modify(|v| {
            v.axes = [
                Some(axis(0, AxisState::Running, 0)),
                Some(axis(1, AxisState::Running, 0)),
            ]
        });
        d.refresh(&mount, "t");
        let p = d.prop("TORUS_AXIS_STATE").expect("defined");
        assert_eq!(p.state, State::Ok);
        let faults = FaultCode::EncoderTimeout.bit() | (FaultCode::CommandTimeout.bit() << 16);
        mount
            .service()
            .view
            .send_modify(|v| v.axes[1] = Some(axis(1, AxisState::Fault, faults)));
        let sent = d.refresh(&mount, "t").join("");
        assert!(sent.contains("TORUS_AXIS_STATE"), "{sent}");
        assert!(sent.contains("state=\"Alert\""), "{sent}");
        assert!(
            sent.contains("controller EncoderTimeout; drive CommandTimeout"),
            "{sent}"
        );
        let dec = d
            .prop("TORUS_AXIS_STATE")
            .and_then(|p| p.member("DEC_STATE"))
            .map(|m| m.value.clone());
        assert_eq!(
            dec,
            Some(super::super::property::Value::Text("Fault".into()))
        );
    }

    fn element(xml: &str) -> Element {
        let mut out = Vec::new();
        super::super::xml::XmlStream::default()
            .push(xml.as_bytes(), &mut out)
            .expect("XML");
        out.pop().expect("an element")
    }

    #[tokio::test]
    async fn number_members_set_settings_each_checked_the_last_failure_reported() {
        let mount = MountClient::new(FakeMount::new(status(TelescopeState::Tracking, 0)), false);
        let mut d = device();
        let el = element(
            "<newNumberVector device='Torus Mount' name='GEOGRAPHIC_COORD'>\
             <oneNumber name='LAT'>95</oneNumber><oneNumber name='LONG'>285.934</oneNumber>\
             <oneNumber name='ELEV'>2600</oneNumber></newNumberVector>",
        );
        let sent = d.apply(&el, &mount, "t").await.join("");
        assert!(
            sent.contains("GEOGRAPHIC_COORD.LAT 95 is outside -90..90"),
            "{sent}"
        );
        let set: Vec<(Option<SettingKey>, f64)> = mount
            .service()
            .sent
            .lock()
            .expect("lock")
            .iter()
            .filter_map(|c| match c.command {
                TelescopeCommand::Set { key, value } => Some((Some(key), value)),
                _ => None,
            })
            .collect();
        // LAT refused; LONG from INDI's 0..360 east to ±180; ELEV as given.
        assert_eq!(set.len(), 2, "{set:?}");
        assert_eq!(set[0].0, Some(SettingKey::Longitude));
        assert!((set[0].1 + 74.066).abs() < 1e-9, "{set:?}");
        assert_eq!(set[1], (Some(SettingKey::Elevation), 2600.0));
        let el = element(
            "<newNumberVector device='Torus Mount' name='TELESCOPE_TRACK_RATE'>\
             <oneNumber name='TRACK_RATE_RA'>15.541067</oneNumber>\
             <oneNumber name='TRACK_RATE_DE'>400</oneNumber></newNumberVector>",
        );
        let sent = d.apply(&el, &mount, "t").await.join("");
        assert!(
            sent.contains("TRACK_RATE_DE 400: |rate| ≤ 300″/s"),
            "{sent}"
        );
        let last = mount.service().sent.lock().expect("lock").last().cloned();
        let last = last.expect("the RA offset set");
        let TelescopeCommand::Set { key, value } = last.command else {
            panic!("{last:?}")
        };
        assert_eq!(key, SettingKey::RaRateOffset);
        assert!((value - 0.5).abs() < 1e-9);
    }

    #[test]
    fn the_pointing_model_is_shown_and_sent_only_when_it_changes() {
        let mut d = device();
        let term = |value, sigma| PointingTerm { value, sigma };
        let doc = PointingDocument {
            observations: 12,
            terms_arcsec: [
                ("IH".to_string(), term(-42.5, Some(1.5))),
                ("NP".to_string(), term(7.0, None)),
            ]
            .into(),
            rms_after_arcsec: Some(3.25),
            rms_before_arcsec: Some(150.0),
        };
        let sent = d.take_pointing(&doc, "t").join("");
        assert!(
            sent.contains("TORUS_POINTING") && sent.contains("-42.5"),
            "{sent}"
        );
        let p = d.prop("TORUS_POINTING").expect("defined");
        assert_eq!(p.state, State::Ok);
        assert_eq!(p.number_of("IH"), Some(-42.5));
        assert_eq!(p.number_of("NP"), Some(7.0));
        assert_eq!(p.number_of("CH"), Some(0.0), "not fitted");
        assert_eq!(p.number_of("RMS_AFTER"), Some(3.25));
        assert!(
            d.take_pointing(&doc, "t").is_empty(),
            "unchanged: nothing sent"
        );
        let none = PointingDocument {
            observations: 0,
            terms_arcsec: Default::default(),
            rms_after_arcsec: None,
            rms_before_arcsec: None,
        };
        d.take_pointing(&none, "t");
        assert_eq!(d.prop("TORUS_POINTING").map(|p| p.state), Some(State::Idle));
    }
}
