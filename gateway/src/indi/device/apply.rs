//! What a client's `new*Vector` asks of the telescope, property by property.

use super::*;

/// How a set ends: the outcome to report, or a reply already made (a client waits).
enum Applied {
    Done(Result<Option<String>, String>),
    Replied(Broadcast),
}

/// What a `new*Vector` asked: the property and its members' texts (every member exists).
struct Asked {
    pname: &'static str,
    values: Vec<(String, String)>,
}

impl Asked {
    /// A member's number, if given; an error names the member when it does not parse.
    fn number(&self, m: &str) -> Result<Option<f64>, String> {
        match self.values.iter().find(|(n, _)| n == m) {
            None => Ok(None),
            Some((_, t)) => parse_number(t)
                .filter(|x| x.is_finite())
                .map(Some)
                .ok_or_else(|| format!("{}.{m}: {t:?} is not a number", self.pname)),
        }
    }

    /// A switch member given as On.
    fn on(&self, m: &str) -> bool {
        self.values.iter().any(|(n, t)| n == m && t.trim() == "On")
    }
}

impl TorusDevice {
    /// A client's `new*Vector`: what it asks goes to the mount; the property's new state (Busy,
    /// Ok, or Alert with the reason) goes to every client.
    pub async fn apply<S: TelescopeService>(
        &mut self,
        el: &Element,
        mount: &MountClient<S>,
        ts: &str,
    ) -> Broadcast {
        let (Some(device), Some(name)) = (el.attr("device"), el.attr("name")) else {
            return vec![super::super::property::message(
                DEVICE,
                ts,
                &format!("{}: no device or name attribute", el.name),
            )];
        };
        if device != DEVICE {
            return Vec::new();
        }
        let Some(p) = self.prop(name) else {
            return vec![super::super::property::message(
                DEVICE,
                ts,
                &format!("no property {name} on {DEVICE}"),
            )];
        };
        let pname = p.name;
        let kind_ok = matches!(
            (el.name.as_str(), p.kind),
            ("newNumberVector", Kind::Number)
                | ("newSwitchVector", Kind::Switch)
                | ("newTextVector", Kind::Text)
        );
        if !kind_ok {
            return self.alert(pname, ts, format!("{} is not how {pname} is set", el.name));
        }
        if p.perm == Perm::Ro {
            return self.alert(pname, ts, format!("{pname} is read-only"));
        }
        // Every member named must exist; values must parse.
        let mut values: Vec<(String, String)> = Vec::new();
        for c in &el.children {
            let Some(m) = c.attr("name") else {
                return self.alert(pname, ts, format!("{pname}: a member without a name"));
            };
            if p.member(m).is_none() {
                return self.alert(pname, ts, format!("{pname} has no member {m}"));
            }
            values.push((m.to_string(), c.text.clone()));
        }
        let asked = Asked { pname, values };
        let applied = match self.apply_switches(&asked, mount, ts).await {
            Some(a) => Some(a),
            None => match self.apply_motion(&asked, mount, ts).await {
                Some(a) => Some(a),
                None => self.apply_site(&asked, mount).await,
            },
        };
        let outcome = match applied {
            Some(Applied::Done(r)) => r,
            Some(Applied::Replied(b)) => return b,
            None => Err(format!("{pname} cannot be set")),
        };
        match outcome {
            Ok(msg) => {
                self.alerts.retain(|a| *a != pname);
                let mut out = Vec::new();
                if let Some(p) = self.prop_mut(pname) {
                    if p.state == State::Alert || p.state == State::Idle {
                        p.state = State::Ok;
                    }
                    out.push(p.set(DEVICE, ts, msg.as_deref()));
                }
                out.extend(self.refresh(mount, ts));
                out
            }
            Err(reason) => self.alert(pname, ts, reason),
        }
    }

    /// Connection, coordinate-set mode, slew rate, tracking, parking, abort, manual motion.
    async fn apply_switches<S: TelescopeService>(
        &mut self,
        a: &Asked,
        mount: &MountClient<S>,
        ts: &str,
    ) -> Option<Applied> {
        let pname = a.pname;
        let values = &a.values;
        let on = |m: &str| a.on(m);
        Some(Applied::Done(match pname {
            "CONNECTION" => {
                if on("CONNECT") {
                    // Connected once the mount is heard: Busy until then (a client that
                    // connects as the gateway starts waits rather than being refused).
                    self.choose(pname, "CONNECT");
                    mount.heard_within(std::time::Duration::from_secs(3)).await;
                    if mount.status().is_err()
                        && let Some(p) = self.prop_mut(pname)
                    {
                        p.state = State::Busy;
                        return Some(Applied::Replied(vec![p.set(
                            DEVICE,
                            ts,
                            Some("waiting for the mount to be heard through the bridge"),
                        )]));
                    }
                    Ok(None)
                } else {
                    self.choose(pname, "DISCONNECT");
                    Ok(None)
                }
            }
            "ON_COORD_SET" | "TELESCOPE_SLEW_RATE" => {
                match values.iter().find(|(_, t)| t.trim() == "On") {
                    Some((m, _)) => {
                        let m = m.clone();
                        self.choose(pname, &m);
                        Ok(None)
                    }
                    None => Err(format!("{pname}: one switch must be On")),
                }
            }
            "TELESCOPE_TRACK_MODE" => match values.iter().find(|(_, t)| t.trim() == "On") {
                Some((m, _)) => {
                    let m = m.clone();
                    self.choose(pname, &m);
                    let tracking = mount.status().is_ok_and(|s| s.tracking);
                    if tracking {
                        self.track(mount, true).await.map(|()| None)
                    } else {
                        Ok(None)
                    }
                }
                None => Err(format!("{pname}: one switch must be On")),
            },
            "TELESCOPE_ABORT_MOTION" => {
                let r = ask(mount, TelescopeCommandMsg::new(TelescopeCommand::Stop)).await;
                if r.is_ok() {
                    self.alerts.push("EQUATORIAL_EOD_COORD");
                }
                r.map(|()| Some("aborted".into()))
            }
            "TELESCOPE_PARK" => {
                if on("PARK") {
                    ask(mount, TelescopeCommandMsg::new(TelescopeCommand::Park))
                        .await
                        .map(|()| Some("parking".into()))
                } else if on("UNPARK") {
                    ask(mount, TelescopeCommandMsg::new(TelescopeCommand::Unpark))
                        .await
                        .map(|()| Some("unparked".into()))
                } else {
                    Err("TELESCOPE_PARK: PARK or UNPARK must be On".into())
                }
            }
            "TELESCOPE_PARK_OPTION" => {
                if on("PARK_CURRENT") {
                    ask(mount, TelescopeCommandMsg::new(TelescopeCommand::SetPark))
                        .await
                        .map(|()| Some("the current pose is the park position".into()))
                } else if on("PARK_WRITE_DATA") {
                    Ok(Some("the mount keeps its park position itself".into()))
                } else {
                    Err("PARK_DEFAULT and PARK_PURGE_DATA are not supported: the default park is the configuration's".into())
                }
            }
            "TELESCOPE_TRACK_STATE" => {
                if on("TRACK_ON") {
                    self.track(mount, true).await.map(|()| None)
                } else {
                    self.track(mount, false).await.map(|()| None)
                }
            }
            "TELESCOPE_MOTION_NS" | "TELESCOPE_MOTION_WE" => {
                let (axis, plus, minus) = if pname == "TELESCOPE_MOTION_NS" {
                    (TelescopeAxis::Declination, "MOTION_NORTH", "MOTION_SOUTH")
                } else {
                    (TelescopeAxis::Ascension, "MOTION_EAST", "MOTION_WEST")
                };
                let rate = self.move_rate(mount);
                let (r, chosen) = if on(plus) {
                    (rate, plus)
                } else if on(minus) {
                    (-rate, minus)
                } else {
                    (0.0, "")
                };
                let res = ask(
                    mount,
                    TelescopeCommandMsg::new(TelescopeCommand::move_axis(axis, r)),
                )
                .await;
                if res.is_ok() {
                    self.choose(pname, chosen);
                }
                res.map(|()| None)
            }
            _ => return None,
        }))
    }

    /// Coordinates, guide pulses, guide and tracking rates.
    async fn apply_motion<S: TelescopeService>(
        &mut self,
        a: &Asked,
        mount: &MountClient<S>,
        ts: &str,
    ) -> Option<Applied> {
        let pname = a.pname;
        let number = |m: &str| a.number(m);
        Some(Applied::Done(match pname {
            "EQUATORIAL_EOD_COORD" => match (number("RA"), number("DEC")) {
                (Ok(Some(ra)), Ok(Some(dec))) => {
                    self.alerts.retain(|a| *a != "EQUATORIAL_EOD_COORD");
                    self.coord_set(mount, ra, dec).await
                }
                (Err(e), _) | (_, Err(e)) => Err(e),
                _ => Err("EQUATORIAL_EOD_COORD needs RA and DEC".into()),
            },
            "TELESCOPE_TIMED_GUIDE_NS" | "TELESCOPE_TIMED_GUIDE_WE" => {
                let pairs = if pname == "TELESCOPE_TIMED_GUIDE_NS" {
                    [
                        ("TIMED_GUIDE_N", GuideDirection::North),
                        ("TIMED_GUIDE_S", GuideDirection::South),
                    ]
                } else {
                    [
                        ("TIMED_GUIDE_W", GuideDirection::West),
                        ("TIMED_GUIDE_E", GuideDirection::East),
                    ]
                };
                let mut pulse = None;
                let mut err = None;
                for (m, dir) in pairs {
                    match number(m) {
                        Ok(Some(ms)) if ms > 0.0 => pulse = Some((m, dir, ms)),
                        Ok(_) => {}
                        Err(e) => err = Some(e),
                    }
                }
                match (err, pulse) {
                    (Some(e), _) => Err(e),
                    (None, None) => Err(format!("{pname}: no pulse longer than 0 ms")),
                    (None, Some((_, _, ms))) if ms > 60_000.0 => {
                        Err(format!("{pname}: {ms} ms is longer than 60 s"))
                    }
                    (None, Some((m, dir, ms))) => {
                        let r = ask(
                            mount,
                            TelescopeCommandMsg::new(TelescopeCommand::guide(
                                dir,
                                ms.round() as u32,
                            )),
                        )
                        .await;
                        if r.is_ok()
                            && let Some(p) = self.prop_mut(pname)
                        {
                            p.set_number(m, ms);
                            p.state = State::Busy;
                            return Some(Applied::Replied(vec![p.set(DEVICE, ts, None)]));
                        }
                        r.map(|()| None)
                    }
                }
            }
            "GUIDE_RATE" => {
                let guide = |m: &str, x: f64| format!("{m} {x}: 0 < rate ≤ 4 × sidereal");
                let members = [
                    SettingMember {
                        member: "GUIDE_RATE_WE",
                        key: SettingKey::GuideRateRa,
                        valid: |x| x > 0.0 && x <= 4.0,
                        invalid: guide,
                        to_setting: |x| x * SIDEREAL,
                    },
                    SettingMember {
                        member: "GUIDE_RATE_NS",
                        key: SettingKey::GuideRateDec,
                        valid: |x| x > 0.0 && x <= 4.0,
                        invalid: guide,
                        to_setting: |x| x * SIDEREAL,
                    },
                ];
                set_members(mount, &number, &members).await
            }
            "TELESCOPE_TRACK_RATE" => {
                let members = [
                    SettingMember {
                        member: "TRACK_RATE_RA",
                        key: SettingKey::RaRateOffset,
                        valid: |x| (x - SIDEREAL).abs() <= 100.0,
                        invalid: |m, x| format!("{m} {x}: within 100″/s of sidereal"),
                        to_setting: |x| x - SIDEREAL,
                    },
                    SettingMember {
                        member: "TRACK_RATE_DE",
                        key: SettingKey::DecRateOffset,
                        valid: |x| x.abs() <= 300.0,
                        invalid: |m, x| format!("{m} {x}: |rate| ≤ 300″/s"),
                        to_setting: |x| x,
                    },
                ];
                set_members(mount, &number, &members).await
            }
            _ => return None,
        }))
    }

    /// The site, the time, the optics.
    async fn apply_site<S: TelescopeService>(
        &mut self,
        a: &Asked,
        mount: &MountClient<S>,
    ) -> Option<Applied> {
        let pname = a.pname;
        let values = &a.values;
        let number = |m: &str| a.number(m);
        Some(Applied::Done(match pname {
            "GEOGRAPHIC_COORD" => {
                let members = [
                    SettingMember {
                        member: "LAT",
                        key: SettingKey::Latitude,
                        valid: |x| (-90.0..=90.0).contains(&x),
                        invalid: |m, x| format!("GEOGRAPHIC_COORD.{m} {x} is outside -90..90"),
                        to_setting: |x| x,
                    },
                    SettingMember {
                        member: "LONG",
                        key: SettingKey::Longitude,
                        valid: |x| (-180.0..=360.0).contains(&x),
                        invalid: |m, x| format!("GEOGRAPHIC_COORD.{m} {x} is outside -180..360"),
                        // INDI's 0..360 east to the mount's ±180.
                        to_setting: |x| if x > 180.0 { x - 360.0 } else { x },
                    },
                    SettingMember {
                        member: "ELEV",
                        key: SettingKey::Elevation,
                        valid: |x| (-300.0..=9000.0).contains(&x),
                        invalid: |m, x| format!("GEOGRAPHIC_COORD.{m} {x} is outside -300..9000"),
                        to_setting: |x| x,
                    },
                ];
                set_members(mount, &number, &members).await
            }
            "TIME_UTC" => match values.iter().find(|(n, _)| n == "UTC") {
                Some((_, t)) => {
                    let text = if t.ends_with('Z') {
                        t.clone()
                    } else {
                        format!("{t}Z")
                    };
                    match torus_control::astro::Utc::parse_rfc3339(&text) {
                        Ok(u) => mount
                            .set_utc(u.unix_seconds())
                            .await
                            .map(|()| None)
                            .map_err(|e| e.to_string()),
                        Err(_) => Err(format!("TIME_UTC.UTC {t:?} is not an ISO 8601 time")),
                    }
                }
                None => Err("TIME_UTC needs UTC".into()),
            },
            "TELESCOPE_INFO" => {
                let mut r = Ok(None);
                let mut got = Vec::new();
                for m in [
                    "TELESCOPE_APERTURE",
                    "TELESCOPE_FOCAL_LENGTH",
                    "GUIDER_APERTURE",
                    "GUIDER_FOCAL_LENGTH",
                ] {
                    match number(m) {
                        Ok(Some(x)) if x >= 0.0 => got.push((m, x)),
                        Ok(Some(x)) => r = Err(format!("{m} {x} < 0")),
                        Ok(None) => {}
                        Err(e) => r = Err(e),
                    }
                }
                if r.is_ok()
                    && let Some(p) = self.prop_mut(pname)
                {
                    for (m, x) in got {
                        p.set_number(m, x);
                    }
                }
                r
            }
            _ => return None,
        }))
    }
}
