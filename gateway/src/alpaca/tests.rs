//! The Alpaca server without HTTP or Zenoh: requests in, answers out, over an in-memory
//! telescope service that records the commands it is sent.

use serde_json::Value;
use torus_protocol::can::{RefusalCode, SettingKey, TelescopeRequest, TelescopeState, TrackMode};

use torus_protocol::telescope::TelescopeCommand;

use super::*;
use crate::testing::{FakeMount, requests, status};

fn server(
    mount: &Arc<FakeMount>,
    read_only: bool,
    users: Option<Users>,
) -> AlpacaServer<Arc<FakeMount>> {
    AlpacaServer::new(
        Arc::clone(mount),
        AlpacaConfig {
            device: DeviceInfo {
                read_only,
                move_rates: (0.0021, 4.0),
            },
            tls: None,
            users,
            discovery: None,
            prefix: "torus".into(),
            location: "Bogotá".into(),
        },
    )
}

async fn get(s: &AlpacaServer<Arc<FakeMount>>, member: &str, query: &str) -> Value {
    let (code, _, body) = s
        .answer(
            "GET",
            &format!("/api/v1/telescope/0/{member}"),
            Some(query),
            None,
            b"",
        )
        .await;
    assert_eq!(code, 200, "{member}: {body}");
    serde_json::from_str(&body).expect("json")
}

async fn put(s: &AlpacaServer<Arc<FakeMount>>, member: &str, form: &str) -> Value {
    let (code, _, body) = s
        .answer(
            "PUT",
            &format!("/api/v1/telescope/0/{member}"),
            None,
            None,
            form.as_bytes(),
        )
        .await;
    assert_eq!(code, 200, "{member}: {body}");
    serde_json::from_str(&body).expect("json")
}

fn error_number(v: &Value) -> u64 {
    v["ErrorNumber"].as_u64().expect("ErrorNumber")
}

#[tokio::test]
async fn management_and_identity_answer_before_connecting() {
    let m = Arc::new(FakeMount::new(status(TelescopeState::Parked, 0)));
    let s = server(&m, false, None);
    let (_, _, body) = s
        .answer("GET", "/management/apiversions", None, None, b"")
        .await;
    let v: Value = serde_json::from_str(&body).expect("json");
    assert_eq!(v["Value"], serde_json::json!([1]));
    let (_, _, body) = s
        .answer("GET", "/management/v1/configureddevices", None, None, b"")
        .await;
    let v: Value = serde_json::from_str(&body).expect("json");
    assert_eq!(v["Value"][0]["DeviceType"], "Telescope");
    assert_eq!(v["Value"][0]["UniqueID"], s.unique_id());
    assert_eq!(unique_id("torus"), unique_id("torus"));
    assert_ne!(unique_id("torus"), unique_id("other"));
    let v = get(&s, "interfaceversion", "ClientTransactionID=77").await;
    assert_eq!(
        (v["Value"].as_u64(), v["ClientTransactionID"].as_u64()),
        (Some(4), Some(77))
    );
    // Server transaction ids count from 1.
    let a = get(&s, "name", "").await["ServerTransactionID"]
        .as_u64()
        .expect("id");
    let b = get(&s, "name", "").await["ServerTransactionID"]
        .as_u64()
        .expect("id");
    assert!(a >= 1 && b == a + 1);
    // State needs a connection, per client.
    let v = get(&s, "rightascension", "ClientID=5").await;
    assert_eq!(error_number(&v), 0x407);
    assert_eq!(
        error_number(&put(&s, "connected", "Connected=True&ClientID=5").await),
        0
    );
    assert_eq!(get(&s, "connected", "ClientID=5").await["Value"], true);
    assert_eq!(get(&s, "connected", "ClientID=6").await["Value"], false);
    let v = get(&s, "rightascension", "clientid=5").await;
    assert_eq!(v["Value"].as_f64(), Some(5.5), "{v}");
    assert_eq!(
        get(&s, "utcdate", "ClientID=5").await["Value"]
            .as_str()
            .map(|d| &d[..19]),
        Some("2026-12-17T16:00:00")
    );
    assert_eq!(
        get(&s, "siderealtime", "ClientID=5").await["Value"].as_f64(),
        Some(7.25)
    );
    assert_eq!(
        get(&s, "sideofpier", "ClientID=5").await["Value"].as_i64(),
        Some(1)
    );
    assert_eq!(get(&s, "atpark", "ClientID=5").await["Value"], true);
    assert_eq!(
        get(&s, "equatorialsystem", "").await["Value"].as_i64(),
        Some(2)
    );
    let rates = get(&s, "axisrates", "Axis=0").await;
    assert_eq!(rates["Value"][0]["Maximum"].as_f64(), Some(4.0));
    assert_eq!(
        get(&s, "axisrates", "Axis=2").await["Value"],
        serde_json::json!([])
    );
    assert_eq!(error_number(&get(&s, "axisrates", "Axis=3").await), 0x401);
}

#[tokio::test]
async fn ascom_rules_are_enforced_before_the_mount_is_asked() {
    let m = Arc::new(FakeMount::new(status(TelescopeState::Parked, 0)));
    let s = server(&m, false, None);
    put(&s, "connect", "").await;
    // Parked: slews, syncs, tracking on, guiding, moving → Parked; tracking off is fine.
    for (member, form) in [
        (
            "slewtocoordinatesasync",
            "RightAscension=5.5&Declination=-5",
        ),
        ("synctocoordinates", "RightAscension=5.5&Declination=-5"),
        ("tracking", "Tracking=True"),
        ("pulseguide", "Direction=0&Duration=100"),
        ("moveaxis", "Axis=0&Rate=1"),
        ("slewtoaltazasync", "Azimuth=120&Altitude=45"),
        ("findhome", ""),
    ] {
        assert_eq!(
            error_number(&put(&s, member, form).await),
            0x408,
            "{member}"
        );
    }
    assert_eq!(
        error_number(&put(&s, "tracking", "Tracking=False").await),
        0
    );
    assert!(requests(&m).is_empty(), "{:?}", requests(&m));
    // Out of range → InvalidValue, whatever the state.
    for (member, form) in [
        ("slewtocoordinatesasync", "RightAscension=-1&Declination=0"),
        ("slewtocoordinatesasync", "RightAscension=25&Declination=0"),
        ("slewtocoordinatesasync", "RightAscension=1&Declination=100"),
        ("synctocoordinates", "RightAscension=1&Declination=-100"),
        ("targetrightascension", "TargetRightAscension=24"),
        ("targetdeclination", "TargetDeclination=-91"),
        ("sitelatitude", "SiteLatitude=91"),
        ("guideraterightascension", "GuideRateRightAscension=0"),
        ("trackingrate", "TrackingRate=4"),
        ("moveaxis", "Axis=0&Rate=10"),
        ("moveaxis", "Axis=2&Rate=1"),
        ("pulseguide", "Direction=4&Duration=100"),
    ] {
        assert_eq!(
            error_number(&put(&s, member, form).await),
            0x401,
            "{member} {form}"
        );
    }
    // Unparked but not tracking: RA/Dec slews and syncs need tracking on.
    m.set_state(TelescopeState::Stopped, 0);
    assert_eq!(
        error_number(
            &put(
                &s,
                "slewtocoordinatesasync",
                "RightAscension=5.5&Declination=-5"
            )
            .await
        ),
        0x40B
    );
    assert_eq!(error_number(&put(&s, "slewtotargetasync", "").await), 0x40B);
    assert_eq!(
        error_number(&get(&s, "targetrightascension", "").await),
        0x402
    );
    // …and alt/az slews need it off.
    assert_eq!(
        error_number(&put(&s, "slewtoaltazasync", "Azimuth=120&Altitude=45").await),
        0
    );
    m.set_state(TelescopeState::Tracking, 1);
    assert_eq!(
        error_number(&put(&s, "slewtoaltazasync", "Azimuth=120&Altitude=45").await),
        0x40B
    );
    assert_eq!(
        error_number(
            &put(
                &s,
                "slewtocoordinatesasync",
                "RightAscension=5.5&Declination=-5"
            )
            .await
        ),
        0
    );
    assert_eq!(
        get(&s, "targetrightascension", "").await["Value"].as_f64(),
        Some(5.5)
    );
    assert_eq!(
        requests(&m),
        [TelescopeRequest::GotoAltAz, TelescopeRequest::Goto]
    );
    // Wrong method, unknown member, missing or unparseable parameter: HTTP 400.
    for (method, member, body) in [
        ("PUT", "rightascension", "RightAscension=1"),
        ("GET", "slewtocoordinatesasync", ""),
        ("GET", "nosuchmember", ""),
        (
            "PUT",
            "slewtocoordinatesasync",
            "RightAscension=abc&Declination=0",
        ),
        (
            "PUT",
            "slewtocoordinatesasync",
            "rightascension=1&declination=0",
        ),
    ] {
        let (code, kind, reason) = s
            .answer(
                method,
                &format!("/api/v1/telescope/0/{member}"),
                None,
                None,
                body.as_bytes(),
            )
            .await;
        assert_eq!((code, kind), (400, "text/plain"), "{member}: {reason}");
    }
}

#[tokio::test]
async fn units_refusals_read_only_and_basic_authentication() {
    let m = Arc::new(FakeMount::new(status(TelescopeState::Tracking, 1)));
    let s = server(&m, false, None);
    put(&s, "connect", "").await;
    // ASCOM RA rate: seconds of RA per sidereal second → ″ of RA per SI second.
    assert_eq!(
        error_number(&put(&s, "rightascensionrate", "RightAscensionRate=0.1").await),
        0
    );
    let sent = m.sent.lock().expect("lock").last().cloned().expect("sent");
    let TelescopeCommand::Set { key, value } = sent.command else {
        panic!("{sent:?}")
    };
    assert_eq!(key, SettingKey::RaRateOffset);
    assert!(
        (value - 0.1 * 15.0 / 0.997_269_566_3).abs() < 1e-9,
        "{sent:?}"
    );
    assert!(
        (get(&s, "rightascensionrate", "").await["Value"]
            .as_f64()
            .expect("rate")
            - 0.1)
            .abs()
            < 1e-12
    );
    assert_eq!(
        error_number(&put(&s, "guideratedeclination", "GuideRateDeclination=0.002").await),
        0
    );
    assert!(
        (get(&s, "guideratedeclination", "").await["Value"]
            .as_f64()
            .expect("rate")
            - 0.002)
            .abs()
            < 1e-12
    );
    // Rate offsets only at the sidereal rate.
    assert_eq!(
        error_number(&put(&s, "trackingrate", "TrackingRate=1").await),
        0
    );
    m.view.send_modify(|v| {
        if let Some(st) = &mut v.status {
            st.track = TrackMode::Lunar;
        }
    });
    assert_eq!(get(&s, "trackingrate", "").await["Value"].as_i64(), Some(1));
    assert_eq!(
        error_number(&put(&s, "declinationrate", "DeclinationRate=1").await),
        0x40B
    );
    // The mount's refusal becomes its ASCOM error, with the reason.
    *m.refuse.lock().expect("lock") =
        Some((RefusalCode::BelowHorizon, "below the horizon limit".into()));
    let v = put(
        &s,
        "slewtocoordinatesasync",
        "RightAscension=17&Declination=-80",
    )
    .await;
    assert_eq!(error_number(&v), 0x401);
    assert!(
        v["ErrorMessage"].as_str().expect("msg").contains("horizon"),
        "{v}"
    );
    // Read-only: every command refused, reads work, nothing reaches the mount.
    let ro = server(&m, true, None);
    put(&ro, "connect", "").await;
    let before = requests(&m).len();
    assert_eq!(error_number(&put(&ro, "park", "").await), 0x40B);
    assert_eq!(
        error_number(&put(&ro, "pulseguide", "Direction=0&Duration=100").await),
        0x40B
    );
    assert_eq!(get(&ro, "tracking", "").await["Value"], true);
    assert_eq!(requests(&m).len(), before);
    // Basic authentication, when configured, on every request.
    let users = Users::parse("operator:s3cret\n# comment\n").expect("users");
    let auth = server(&m, false, Some(users));
    let (code, _, _) = auth
        .answer("GET", "/api/v1/telescope/0/name", None, None, b"")
        .await;
    assert_eq!(code, 401);
    let (code, _, _) = auth
        .answer(
            "GET",
            "/api/v1/telescope/0/name",
            None,
            Some("Basic b3BlcmF0b3I6d3Jvbmc="),
            b"",
        )
        .await;
    assert_eq!(code, 401);
    // operator:s3cret
    let (code, _, _) = auth
        .answer(
            "GET",
            "/api/v1/telescope/0/name",
            None,
            Some("Basic b3BlcmF0b3I6czNjcmV0"),
            b"",
        )
        .await;
    assert_eq!(code, 200);
    assert!(Users::parse("nocolon").is_err() && Users::parse("").is_err());
}
