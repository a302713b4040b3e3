//! LX200 sessions over an in-memory telescope service: what each command answers and what it
//! asks of the mount.

use std::sync::Arc;

use torus_protocol::can::{
    GuideDirection, RefusalCode, SettingKey, TelescopeAxis, TelescopeRequest, TelescopeState,
};

use torus_protocol::remote::TelescopeCommandMsg;
use torus_protocol::telescope::TelescopeCommand;

use super::command::{Command, Frame, Framer};
use super::*;
use crate::mount_client::Epoch;
use crate::testing::{FakeMount, requests, status};

const OPTS: Lx200Options = Lx200Options {
    epoch: Epoch::J2000,
    move_min_deg_s: 0.0021,
    move_max_deg_s: 4.0,
};

struct Client {
    mount: MountClient<Arc<FakeMount>>,
    session: Lx200Session,
    clock: SharedClock,
    opts: Lx200Options,
}

impl Client {
    fn new(m: &Arc<FakeMount>, read_only: bool) -> Self {
        Self {
            mount: MountClient::new(Arc::clone(m), read_only),
            session: Lx200Session::default(),
            clock: SharedClock::default(),
            opts: OPTS,
        }
    }

    /// Send `bytes`; every reply, concatenated.
    async fn send(&mut self, bytes: &[u8]) -> String {
        let mut f = Framer::default();
        let mut frames = Vec::new();
        f.push(bytes, &mut frames);
        let mut out = Vec::new();
        for fr in frames {
            let Frame::Command(c) = fr else {
                out.push(b'0');
                continue;
            };
            if let Some(r) = self
                .session
                .answer(c, &self.mount, &self.opts, &self.clock)
                .await
            {
                out.extend(r);
            }
        }
        String::from_utf8_lossy(&out).into_owned()
    }
}

fn tracking() -> Arc<FakeMount> {
    Arc::new(FakeMount::new(status(TelescopeState::Tracking, 1)))
}

#[tokio::test]
async fn position_in_both_precisions_and_the_handshake_of_indi_lx200generic() {
    let m = tracking();
    let mut c = Client::new(&m, false);
    // ACK, then what lx200generic asks at connection.
    assert_eq!(c.send(b"\x06").await, "P");
    // The fake mount is at 5.5 h, −5°, alt 45°, az 90°.
    assert_eq!(c.send(b":GR#").await, "05:30:00#");
    assert_eq!(c.send(b":GD#").await, "-05*00:00#");
    assert_eq!(c.send(b":U#:GR#:GD#").await, "05:30.0#-05*00#");
    assert_eq!(c.send(b":U#:GA#:GZ#").await, "+45*00:00#090*00:00#");
    assert_eq!(c.send(b":Gc#:GM#:GT#").await, "24#Torus#60.2#");
    // Bogotá: 4.6015° N, 74.0661° W (LX200: west-positive), UTC−5 (LX200: +05).
    assert_eq!(c.send(b":Gt#:Gg#:GG#").await, "+04*36#+074*04#+05#");
    // 1_797_523_200.5 = 2026-12-17 16:00:00.5 UTC = 11:00 local.
    let t = c.send(b":GL#:GC#").await;
    assert!(t.starts_with("11:00:0") && t.ends_with("#12/17/26#"), "{t}");
    assert_eq!(c.send(b":GS#").await, "07:15:00#");
    assert_eq!(c.send(b":Gm#").await, "W#");
    assert_eq!(c.send(b":D#").await, "#");
    assert_eq!(c.send(b":GVP#").await, "Torus Mount#");
    assert!(requests(&m).is_empty());
}

#[tokio::test]
async fn slew_sync_and_their_refusals_with_the_meade_digits() {
    let m = tracking();
    let mut c = Client::new(&m, false);
    assert_eq!(c.send(b"#:Sr 06:45:09#:Sd -16\xDF42:58#").await, "11");
    assert_eq!(c.send(b":Gr#:Gd#").await, "06:45:09#-16*42:58#");
    assert_eq!(c.send(b":MS#").await, "0");
    let sent = m.sent.lock().expect("lock").last().cloned().expect("goto");
    assert_eq!(sent.request(), TelescopeRequest::Goto);
    let TelescopeCommand::Goto(p) = sent.command else {
        panic!("{sent:?}")
    };
    assert!((p.ra_h - (6.0 + 45.0 / 60.0 + 9.0 / 3600.0)).abs() < 1e-9);
    assert!((p.dec_deg + (16.0 + 42.0 / 60.0 + 58.0 / 3600.0)).abs() < 1e-9);
    assert_eq!(c.send(b":CM#").await, "Coordinates     matched.        #");
    assert_eq!(requests(&m).last(), Some(&TelescopeRequest::Sync));

    *m.refuse.lock().expect("lock") = Some((RefusalCode::BelowHorizon, String::new()));
    assert_eq!(c.send(b":MS#").await, "1Object below the horizon#");
    *m.refuse.lock().expect("lock") = Some((RefusalCode::Parked, String::new()));
    assert_eq!(c.send(b":MS#").await, "4Parked: unpark first#");
    let r = c.send(b":CM#").await;
    assert!(
        r.starts_with("E ") && r.ends_with('#') && r.matches('#').count() == 1,
        "{r}"
    );
    *m.refuse.lock().expect("lock") = None;

    // Bad values are refused and change nothing; a new session has no target.
    assert_eq!(c.send(b":Sr25:00:00#:Sd+95*00#:Srjunk#").await, "000");
    assert_eq!(c.send(b":Gr#").await, "06:45:09#");
    let mut fresh = Client::new(&m, false);
    let before = requests(&m).len();
    assert!(fresh.send(b":MS#").await.starts_with('9'));
    assert_eq!(requests(&m).len(), before, "no target, no command");
}

#[tokio::test]
async fn manual_motion_guiding_rates_park_and_tracking() {
    let m = tracking();
    let mut c = Client::new(&m, false);
    assert_eq!(c.send(b":RS#:Mn#:Qn#:RG#:Mw#:Q#").await, "");
    let sent = m.sent.lock().expect("lock").clone();
    assert_eq!(sent.len(), 4);
    let mv = |axis, rate| TelescopeCommand::move_axis(axis, rate);
    assert_eq!(sent[0].command, mv(TelescopeAxis::Declination, 4.0));
    assert_eq!(sent[1].command, mv(TelescopeAxis::Declination, 0.0));
    // Guide rate 7.52″/s, westwards (−RA), but no slower than the mount moves (7.56″/s).
    assert_eq!(sent[2].command, mv(TelescopeAxis::Ascension, -0.0021));
    assert_eq!(sent[3].request(), TelescopeRequest::Stop);

    assert_eq!(c.send(b":Mgs1500#").await, "");
    let g = m.sent.lock().expect("lock").last().cloned().expect("guide");
    assert_eq!(
        g.command,
        TelescopeCommand::guide(GuideDirection::South, 1500)
    );

    assert_eq!(c.send(b":hP#").await, "");
    assert_eq!(requests(&m).last(), Some(&TelescopeRequest::Park));
    assert_eq!(c.send(b":hR#").await, "1");
    assert_eq!(c.send(b":Td#:Te#").await, "11");
    assert_eq!(requests(&m).last(), Some(&TelescopeRequest::Track));
    m.set_state(TelescopeState::Slewing, 1);
    assert_eq!(c.send(b":D#").await, "\u{7f}#");
}

#[tokio::test]
async fn site_and_time_with_lx200_signs() {
    let m = tracking();
    let mut c = Client::new(&m, false);
    assert_eq!(c.send(b":St+04*35#:Sg074*04#").await, "11");
    let sent = m.sent.lock().expect("lock").clone();
    let set = |c: &TelescopeCommandMsg| match c.command {
        TelescopeCommand::Set { key, value } => (key, value),
        _ => panic!("{c:?}"),
    };
    assert_eq!(set(&sent[0]).0, SettingKey::Latitude);
    assert!((set(&sent[0]).1 - (4.0 + 35.0 / 60.0)).abs() < 1e-9);
    assert_eq!(set(&sent[1]).0, SettingKey::Longitude);
    assert!(
        (set(&sent[1]).1 + (74.0 + 4.0 / 60.0)).abs() < 1e-9,
        "east-positive"
    );
    // Local 11:00:10 on 12/17/26 at UTC−5 is 10 s after the mount's clock (16:00:00.5
    // UTC): the clock offset moves by about 9.5 s.
    assert_eq!(c.send(b":SG+05#:SL11:00:10#").await, "11");
    let r = c.send(b":SC12/17/26#").await;
    assert!(r.starts_with('1') && r.matches('#').count() == 2, "{r}");
    let last = m.sent.lock().expect("lock").last().cloned().expect("set");
    let (key, value) = set(&last);
    assert_eq!(key, SettingKey::UtcOffset);
    assert!((value - 9.5).abs() < 0.5, "{value}");
    // A date far off is refused, not applied.
    let before = requests(&m).len();
    assert_eq!(c.send(b":SL19:00:00#:SC01/01/20#").await, "10");
    assert_eq!(requests(&m).len(), before);
}

#[tokio::test]
async fn a_read_only_server_moves_nothing() {
    let m = tracking();
    let mut c = Client::new(&m, true);
    assert_eq!(c.send(b":Sr06:45:09#:Sd-16*42:58#").await, "11");
    assert!(c.send(b":MS#").await.starts_with('9'));
    assert!(c.send(b":CM#").await.starts_with("E "));
    assert_eq!(c.send(b":Mn#:Q#:Mgn0500#:hP#").await, "");
    assert_eq!(c.send(b":hR#:St+04*35#").await, "00");
    assert!(requests(&m).is_empty());
    // Reading still works.
    assert_eq!(c.send(b":GR#").await, "05:30:00#");
}

#[tokio::test]
async fn jnow_clients_get_and_give_apparent_places() {
    let m = tracking();
    let mut c = Client::new(&m, false);
    c.opts.epoch = Epoch::JNow;
    // ICRS 5.5 h −5° in December 2026 is about 1.4′ of RA later in JNow (precession).
    let ra = c.send(b":GR#").await;
    let got = command::ra(ra.trim_end_matches('#')).expect("ra");
    let shift_s = (got - 5.5) * 3600.0;
    assert!((70.0..100.0).contains(&shift_s), "{ra}: {shift_s} s");
    // A JNow target goes to the mount as ICRS: the same shift back.
    assert_eq!(c.send(b":Sr05:31:24#:Sd-05*00:00#:MS#").await, "110");
    let sent = m.sent.lock().expect("lock").last().cloned().expect("goto");
    let TelescopeCommand::Goto(p) = sent.command else {
        panic!("{sent:?}")
    };
    let back_s = (5.0 + 31.0 / 60.0 + 24.0 / 3600.0 - p.ra_h) * 3600.0;
    assert!((back_s - shift_s).abs() < 2.0, "{back_s} vs {shift_s}");
    let _ = Command::Ack;
}
