//! ITelescopeV4's members, by family: each family answers its members and gives `None` for
//! the others, so [`AlpacaTelescope::member`](super::AlpacaTelescope) tries them in turn.

use super::*;

/// The mount's status, or the answer that says why there is none (from a member's family).
macro_rules! status {
    ($device:expr) => {
        match $device.status() {
            Ok(s) => s,
            Err(a) => return Ok(Some(a)),
        }
    };
}

/// The mount's settings, or the answer that says why there are none.
macro_rules! settings {
    ($device:expr) => {
        match $device.settings() {
            Ok(s) => s,
            Err(a) => return Ok(Some(a)),
        }
    };
}

/// The value, or the answer that refuses it.
macro_rules! check {
    ($e:expr) => {
        match $e {
            Ok(x) => x,
            Err(a) => return Ok(Some(a)),
        }
    };
}

/// A value answered.
fn v(x: Value) -> Result<Answer, BadRequest> {
    Ok(Answer::Value(x))
}

impl<S: TelescopeService> AlpacaTelescope<S> {
    /// One member, by family; a member of the interface asked with the other method is a bad
    /// request.
    pub(super) async fn member(&self, member: &str, req: &Request) -> Result<Answer, BadRequest> {
        if let Some(a) = self.identity(member, req)? {
            return Ok(a);
        }
        if let Some(a) = self.connection(member, req)? {
            return Ok(a);
        }
        if let Some(a) = self.position_and_time(member, req).await? {
            return Ok(a);
        }
        if let Some(a) = self.state(member, req)? {
            return Ok(a);
        }
        if let Some(a) = self.tracking(member, req).await? {
            return Ok(a);
        }
        if let Some(a) = self.targets(member, req)? {
            return Ok(a);
        }
        if let Some(a) = self.slews(member, req).await? {
            return Ok(a);
        }
        if let Some(a) = self.park_and_home(member, req).await? {
            return Ok(a);
        }
        if let Some(a) = self.guiding_and_motion(member, req).await? {
            return Ok(a);
        }
        Err(wrong_method(member, req.method))
    }

    /// Identity and capabilities. `None`: not a member of this family.
    fn identity(&self, member: &str, req: &Request) -> Result<Option<Answer>, BadRequest> {
        use Method::{Get, Put};
        let p = &req.params;
        let method = req.method;
        let answer = match (member, method) {
            ("name", Get) => v(json!("Torus Mount"))?,
            ("description", Get) => v(json!(
                "Torus Classic Cassegrain on a German equatorial mount, Observatorio Astronómico, Universidad Sergio Arboleda"
            ))?,
            ("driverinfo", Get) => v(json!(
                "torus alpaca: ASCOM Alpaca gateway of the Torus mount control stack, over the bridge's telescope service"
            ))?,
            ("driverversion", Get) => v(json!(env!("CARGO_PKG_VERSION")))?,
            ("interfaceversion", Get) => v(json!(4))?,
            ("supportedactions", Get) => v(json!([]))?,
            ("alignmentmode", Get) => v(json!(2))?, // algGermanPolar
            ("equatorialsystem", Get) => v(json!(2))?, // equJ2000
            (
                "canfindhome"
                | "canpark"
                | "canpulseguide"
                | "cansetdeclinationrate"
                | "cansetguiderates"
                | "cansetpark"
                | "cansetrightascensionrate"
                | "cansettracking"
                | "canslew"
                | "canslewaltaz"
                | "canslewaltazasync"
                | "canslewasync"
                | "cansync"
                | "canunpark",
                Get,
            ) => v(json!(true))?,
            // No forced flip (the mount flips by itself at the meridian limit) and no alt/az
            // sync (the pointing model learns from RA/Dec plate solves).
            ("cansetpierside" | "cansyncaltaz", Get) => v(json!(false))?,
            ("canmoveaxis", Get) => {
                let a = check!(Self::axis(p)?);
                v(json!(a.is_some()))?
            }
            ("axisrates", Get) => {
                let a = check!(Self::axis(p)?);
                let (lo, hi) = self.info.move_rates;
                match a {
                    Some(_) => v(json!([{"Minimum": lo, "Maximum": hi}]))?,
                    None => v(json!([]))?,
                }
            }
            ("trackingrates", Get) => v(json!([0, 1, 2, 3]))?,
            ("aperturearea" | "aperturediameter" | "focallength", Get) => err(
                error::NOT_IMPLEMENTED,
                format!("{member}: the optics are not configured in this stack"),
            ),
            ("doesrefraction", Get) => v(json!(true))?,
            ("doesrefraction", Put) => err(
                error::NOT_IMPLEMENTED,
                "refraction is always applied (SOFA, with the site's pressure and temperature)",
            ),
            ("action", Put) => err(
                error::ACTION_NOT_IMPLEMENTED,
                format!(
                    "action {:?}: this server supports no actions",
                    p.get("Action").unwrap_or("")
                ),
            ),
            ("commandblind" | "commandbool" | "commandstring", Put) => err(
                error::NOT_IMPLEMENTED,
                "raw commands are not supported: the mount speaks the telescope service",
            ),

            _ => return Ok(None),
        };
        Ok(Some(answer))
    }

    /// Connection, per client. `None`: not a member of this family.
    fn connection(&self, member: &str, req: &Request) -> Result<Option<Answer>, BadRequest> {
        use Method::{Get, Put};
        let p = &req.params;
        let method = req.method;
        let answer = match (member, method) {
            ("connected", Get) => v(json!(self.shared().connected.contains(&req.client_id)))?,
            ("connecting", Get) => v(json!(false))?,
            ("connected", Put) => {
                if p.bool("Connected")? {
                    self.connect(req.client_id)
                } else {
                    self.shared().connected.remove(&req.client_id);
                    Answer::Done
                }
            }
            ("connect", Put) => self.connect(req.client_id),
            ("disconnect", Put) => {
                self.shared().connected.remove(&req.client_id);
                Answer::Done
            }

            _ => return Ok(None),
        };
        Ok(Some(answer))
    }

    /// Where it points, and time; the site. `None`: not a member of this family.
    async fn position_and_time(
        &self,
        member: &str,
        req: &Request,
    ) -> Result<Option<Answer>, BadRequest> {
        use Method::{Get, Put};
        let p = &req.params;
        let method = req.method;
        let answer = match (member, method) {
            ("rightascension" | "declination", Get) => {
                let s = status!(self);
                match s.position() {
                    Some((ra, dec)) => v(json!(if member == "rightascension" { ra } else { dec }))?,
                    None => err(
                        error::DRIVER,
                        "the mount has not said where it points yet (no telemetry or time)",
                    ),
                }
            }
            ("altitude", Get) => v(json!(status!(self).alt_deg))?,
            ("azimuth", Get) => v(json!(status!(self).az_deg))?,
            ("siderealtime", Get) => v(json!(status!(self).lst_h))?,
            ("utcdate", Get) => match self.mount.utc_now() {
                Ok(unix) => v(json!(iso8601(unix)))?,
                Err(r) => ascom_error(r),
            },
            ("utcdate", Put) => {
                let text = p.text("UTCDate")?;
                let Ok(want) = torus_control::astro::Utc::parse_rfc3339(text) else {
                    return Ok(Some(err(
                        error::INVALID_VALUE,
                        format!("UTCDate {text:?} is not an ISO 8601 date and time"),
                    )));
                };
                match self.mount.set_utc(want.unix_seconds()).await {
                    Ok(()) => Answer::Done,
                    Err(r) => ascom_error(r),
                }
            }
            ("sitelatitude", Get) => v(json!(settings!(self).latitude_deg))?,
            ("sitelongitude", Get) => v(json!(settings!(self).longitude_deg))?,
            ("siteelevation", Get) => v(json!(settings!(self).elevation_m))?,
            ("sitelatitude" | "sitelongitude" | "siteelevation", Put) => {
                let (name, key, lo, hi) = match member {
                    "sitelatitude" => ("SiteLatitude", SettingKey::Latitude, -90.0, 90.0),
                    "sitelongitude" => ("SiteLongitude", SettingKey::Longitude, -180.0, 180.0),
                    _ => ("SiteElevation", SettingKey::Elevation, -300.0, 10_000.0),
                };
                let x = p.f64(name)?;
                if !(lo..=hi).contains(&x) {
                    return Ok(Some(err(
                        error::INVALID_VALUE,
                        format!("{name} {x} is outside {lo}..={hi}"),
                    )));
                }
                self.set(key, x).await
            }

            _ => return Ok(None),
        };
        Ok(Some(answer))
    }

    /// State. `None`: not a member of this family.
    fn state(&self, member: &str, req: &Request) -> Result<Option<Answer>, BadRequest> {
        use Method::{Get, Put};
        let method = req.method;
        let answer = match (member, method) {
            ("slewing", Get) => {
                let s = status!(self);
                v(json!(self.slewing(&s)))?
            }
            ("atpark", Get) => v(json!(status!(self).state == TelescopeState::Parked))?,
            ("athome", Get) => v(json!(status!(self).at_home))?,
            ("ispulseguiding", Get) => v(json!(status!(self).guiding != 0))?,
            ("tracking", Get) => v(json!(status!(self).tracking))?,
            ("sideofpier", Get) => v(json!(ascom_pier_side(status!(self).pier_side)))?,
            ("sideofpier", Put) => err(
                error::NOT_IMPLEMENTED,
                "the pier side cannot be forced: the mount chooses it for each GOTO and flips by itself past the meridian limit (slew to the target again after the meridian)",
            ),
            ("devicestate", Get) => {
                let s = status!(self);
                let mut items = vec![
                    json!({"Name": "Altitude", "Value": s.alt_deg}),
                    json!({"Name": "AtHome", "Value": s.at_home}),
                    json!({"Name": "AtPark", "Value": s.state == TelescopeState::Parked}),
                    json!({"Name": "Azimuth", "Value": s.az_deg}),
                    json!({"Name": "IsPulseGuiding", "Value": s.guiding != 0}),
                    json!({"Name": "SideOfPier", "Value": ascom_pier_side(s.pier_side)}),
                    json!({"Name": "SiderealTime", "Value": s.lst_h}),
                    json!({"Name": "Slewing", "Value": self.slewing(&s)}),
                    json!({"Name": "Tracking", "Value": s.tracking}),
                    json!({"Name": "UTCDate", "Value": iso8601(s.utc_unix_s)}),
                    json!({"Name": "TimeStamp", "Value": iso8601(std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64()))}),
                ];
                if let Some((ra, dec)) = s.position() {
                    items.push(json!({"Name": "RightAscension", "Value": ra}));
                    items.push(json!({"Name": "Declination", "Value": dec}));
                }
                v(json!(items))?
            }

            _ => return Ok(None),
        };
        Ok(Some(answer))
    }

    /// Tracking and its rates. `None`: not a member of this family.
    async fn tracking(&self, member: &str, req: &Request) -> Result<Option<Answer>, BadRequest> {
        use Method::{Get, Put};
        let p = &req.params;
        let method = req.method;
        let answer = match (member, method) {
            ("tracking", Put) => {
                let on = p.bool("Tracking")?;
                let s = status!(self);
                if on {
                    check!(self.not_parked(&s, "Tracking on"));
                    let mode = self.drive_rate(&s);
                    self.act(TelescopeCommandMsg::new(TelescopeCommand::track(
                        mode, 0.0, 0.0,
                    )))
                    .await
                } else {
                    if let Some(m) = Some(s.track).filter(|m| drive_rate_code(*m).is_some()) {
                        self.shared().drive_rate = Some(m);
                    }
                    if s.state == TelescopeState::Parked {
                        return Ok(Some(Answer::Done));
                    }
                    self.act(TelescopeCommandMsg::new(TelescopeCommand::track(
                        TrackMode::Off,
                        0.0,
                        0.0,
                    )))
                    .await
                }
            }
            ("trackingrate", Get) => {
                let s = status!(self);
                v(json!(drive_rate_code(self.drive_rate(&s)).unwrap_or(0)))?
            }
            ("trackingrate", Put) => {
                let code = p.i64("TrackingRate")?;
                let Some(mode) = drive_rate_of(code) else {
                    return Ok(Some(err(
                        error::INVALID_VALUE,
                        format!("TrackingRate {code}: 0 sidereal, 1 lunar, 2 solar, 3 King"),
                    )));
                };
                let s = status!(self);
                self.shared().drive_rate = Some(mode);
                if s.tracking {
                    self.act(TelescopeCommandMsg::new(TelescopeCommand::track(
                        mode, 0.0, 0.0,
                    )))
                    .await
                } else {
                    Answer::Done
                }
            }
            ("rightascensionrate", Get) => v(json!(
                settings!(self).ra_rate_offset_arcsec_s * SI_PER_SIDEREAL_S / 15.0
            ))?,
            ("declinationrate", Get) => v(json!(settings!(self).dec_rate_offset_arcsec_s))?,
            ("rightascensionrate" | "declinationrate", Put) => {
                let (name, key, per_si) = if member == "rightascensionrate" {
                    (
                        "RightAscensionRate",
                        SettingKey::RaRateOffset,
                        15.0 / SI_PER_SIDEREAL_S,
                    )
                } else {
                    ("DeclinationRate", SettingKey::DecRateOffset, 1.0)
                };
                let x = p.f64(name)?;
                let s = status!(self);
                if self.drive_rate(&s) != TrackMode::Sidereal {
                    return Ok(Some(err(
                        error::INVALID_OPERATION,
                        format!(
                            "{name} is an offset to the sidereal rate: set TrackingRate to sidereal (0) first"
                        ),
                    )));
                }
                self.set(key, x * per_si).await
            }
            ("guideraterightascension", Get) => {
                v(json!(settings!(self).guide_rate_ra_arcsec_s / 3600.0))?
            }
            ("guideratedeclination", Get) => {
                v(json!(settings!(self).guide_rate_dec_arcsec_s / 3600.0))?
            }
            ("guideraterightascension" | "guideratedeclination", Put) => {
                let (name, key) = if member == "guideraterightascension" {
                    ("GuideRateRightAscension", SettingKey::GuideRateRa)
                } else {
                    ("GuideRateDeclination", SettingKey::GuideRateDec)
                };
                let x = p.f64(name)?;
                if !(x > 0.0 && x <= 4.0 * 15.041_067 / 3600.0) {
                    return Ok(Some(err(
                        error::INVALID_VALUE,
                        format!("{name} {x} deg/s: above 0, at most 4× sidereal (0.0167)"),
                    )));
                }
                self.set(key, x * 3600.0).await
            }

            _ => return Ok(None),
        };
        Ok(Some(answer))
    }

    /// Targets. `None`: not a member of this family.
    fn targets(&self, member: &str, req: &Request) -> Result<Option<Answer>, BadRequest> {
        use Method::{Get, Put};
        let p = &req.params;
        let method = req.method;
        let answer = match (member, method) {
            ("targetrightascension", Get) => match self.shared().target_ra_h {
                Some(x) => v(json!(x))?,
                None => err(
                    error::VALUE_NOT_SET,
                    "TargetRightAscension has not been set",
                ),
            },
            ("targetdeclination", Get) => match self.shared().target_dec_deg {
                Some(x) => v(json!(x))?,
                None => err(error::VALUE_NOT_SET, "TargetDeclination has not been set"),
            },
            ("targetrightascension", Put) => {
                let x = p.f64("TargetRightAscension")?;
                if let Err(e) = check_ra_h(x) {
                    return Ok(Some(err(
                        error::INVALID_VALUE,
                        format!("TargetRightAscension: {e}"),
                    )));
                }
                self.shared().target_ra_h = Some(x);
                Answer::Done
            }
            ("targetdeclination", Put) => {
                let x = p.f64("TargetDeclination")?;
                if let Err(e) = check_dec_deg(x) {
                    return Ok(Some(err(
                        error::INVALID_VALUE,
                        format!("TargetDeclination: {e}"),
                    )));
                }
                self.shared().target_dec_deg = Some(x);
                Answer::Done
            }

            _ => return Ok(None),
        };
        Ok(Some(answer))
    }

    /// Slews and syncs. `None`: not a member of this family.
    async fn slews(&self, member: &str, req: &Request) -> Result<Option<Answer>, BadRequest> {
        use Method::{Get, Put};
        let p = &req.params;
        let method = req.method;
        let answer = match (member, method) {
            ("slewtocoordinatesasync" | "slewtocoordinates", Put) => {
                let (ra, dec) = check!(Self::ra_dec(p)?);
                let a = self.slew_radec(ra, dec).await;
                if a == Answer::Done && member == "slewtocoordinates" {
                    self.wait_slew().await
                } else {
                    a
                }
            }
            ("slewtotargetasync" | "slewtotarget", Put) => {
                let (ra, dec) = check!(self.target());
                let a = self.slew_radec(ra, dec).await;
                if a == Answer::Done && member == "slewtotarget" {
                    self.wait_slew().await
                } else {
                    a
                }
            }
            ("slewtoaltazasync" | "slewtoaltaz", Put) => {
                let (az, alt) = (p.f64("Azimuth")?, p.f64("Altitude")?);
                if let Err(e) = Horizontal::new(alt, az) {
                    return Ok(Some(err(error::INVALID_VALUE, e)));
                }
                let s = status!(self);
                check!(self.not_parked(&s, "slewing"));
                if s.tracking {
                    return Ok(Some(err(
                        error::INVALID_OPERATION,
                        "an alt/az slew needs Tracking off (the mount stops there)",
                    )));
                }
                let a = self
                    .act(TelescopeCommandMsg::new(TelescopeCommand::goto_altaz(
                        alt, az,
                    )))
                    .await;
                if a == Answer::Done && member == "slewtoaltaz" {
                    self.wait_slew().await
                } else {
                    a
                }
            }
            ("synctocoordinates", Put) => {
                let (ra, dec) = check!(Self::ra_dec(p)?);
                self.sync(ra, dec).await
            }
            ("synctotarget", Put) => {
                let (ra, dec) = check!(self.target());
                self.sync(ra, dec).await
            }
            ("synctoaltaz", Put) => err(
                error::NOT_IMPLEMENTED,
                "CanSyncAltAz is false: sync on RA/Dec (a plate solve)",
            ),
            ("destinationsideofpier", Get) => {
                let (ra, dec) = check!(Self::ra_dec(p)?);
                match self
                    .ask(TelescopeCommandMsg::new(TelescopeCommand::destination(
                        ra, dec,
                    )))
                    .await
                {
                    Ok(r) => v(json!(ascom_pier_side(r.pier_side)))?,
                    Err(a) => a,
                }
            }
            ("abortslew", Put) => {
                let s = status!(self);
                check!(self.not_parked(&s, "AbortSlew"));
                if !is_slewing(&s) {
                    Answer::Done
                } else {
                    let resume = s.tracking && s.state != TelescopeState::Moving;
                    match self
                        .act(TelescopeCommandMsg::new(TelescopeCommand::Stop))
                        .await
                    {
                        Answer::Done if resume => {
                            // A GOTO aborted leaves tracking on where it stopped, as ASCOM has it.
                            let mode = self.drive_rate(&s);
                            self.act(TelescopeCommandMsg::new(TelescopeCommand::track(
                                mode, 0.0, 0.0,
                            )))
                            .await
                        }
                        a => a,
                    }
                }
            }

            _ => return Ok(None),
        };
        Ok(Some(answer))
    }

    /// Park and home. `None`: not a member of this family.
    async fn park_and_home(
        &self,
        member: &str,
        req: &Request,
    ) -> Result<Option<Answer>, BadRequest> {
        use Method::{Get, Put};
        let p = &req.params;
        let method = req.method;
        let answer = match (member, method) {
            ("park", Put) => {
                let s = status!(self);
                if s.state == TelescopeState::Parked {
                    Answer::Done
                } else {
                    self.act(TelescopeCommandMsg::new(TelescopeCommand::Park))
                        .await
                }
            }
            ("unpark", Put) => {
                self.act(TelescopeCommandMsg::new(TelescopeCommand::Unpark))
                    .await
            }
            ("setpark", Put) => {
                self.act(TelescopeCommandMsg::new(TelescopeCommand::SetPark))
                    .await
            }
            ("findhome", Put) => {
                let s = status!(self);
                check!(self.not_parked(&s, "FindHome"));
                self.act(TelescopeCommandMsg::new(TelescopeCommand::Home))
                    .await
            }
            ("slewsettletime", Get) => v(json!(self.shared().settle_s.round() as i64))?,
            ("slewsettletime", Put) => {
                let x = p.i64("SlewSettleTime")?;
                if !(0..=600).contains(&x) {
                    return Ok(Some(err(
                        error::INVALID_VALUE,
                        format!("SlewSettleTime {x} s: 0..=600"),
                    )));
                }
                self.shared().settle_s = x as f64;
                Answer::Done
            }

            _ => return Ok(None),
        };
        Ok(Some(answer))
    }

    /// Guiding and manual motion. `None`: not a member of this family.
    async fn guiding_and_motion(
        &self,
        member: &str,
        req: &Request,
    ) -> Result<Option<Answer>, BadRequest> {
        use Method::Put;
        let p = &req.params;
        let method = req.method;
        let answer = match (member, method) {
            ("pulseguide", Put) => {
                let (d, ms) = (p.i64("Direction")?, p.i64("Duration")?);
                let direction = match d {
                    0 => GuideDirection::North,
                    1 => GuideDirection::South,
                    2 => GuideDirection::East,
                    3 => GuideDirection::West,
                    _ => {
                        return Ok(Some(err(
                            error::INVALID_VALUE,
                            format!("Direction {d}: 0 north, 1 south, 2 east, 3 west"),
                        )));
                    }
                };
                if !(0..=60_000).contains(&ms) {
                    return Ok(Some(err(
                        error::INVALID_VALUE,
                        format!("Duration {ms} ms: 0..=60000"),
                    )));
                }
                let s = status!(self);
                check!(self.not_parked(&s, "PulseGuide"));
                if ms == 0 {
                    Answer::Done
                } else {
                    self.act(TelescopeCommandMsg::new(TelescopeCommand::guide(
                        direction, ms as u32,
                    )))
                    .await
                }
            }
            ("moveaxis", Put) => {
                let axis = check!(Self::axis(p)?);
                let rate = p.f64("Rate")?;
                let Some(axis) = axis else {
                    return Ok(Some(err(
                        error::INVALID_VALUE,
                        "Axis 2: this mount has no tertiary axis",
                    )));
                };
                let (lo, hi) = self.info.move_rates;
                if rate != 0.0 && !(lo..=hi).contains(&rate.abs()) {
                    return Ok(Some(err(
                        error::INVALID_VALUE,
                        format!(
                            "Rate {rate} deg/s: 0 stops, else {lo:.5}..={hi} either way (AxisRates)"
                        ),
                    )));
                }
                let s = status!(self);
                check!(self.not_parked(&s, "MoveAxis"));
                self.act(TelescopeCommandMsg::new(TelescopeCommand::move_axis(
                    axis, rate,
                )))
                .await
            }
            _ => return Ok(None),
        };
        Ok(Some(answer))
    }
}
