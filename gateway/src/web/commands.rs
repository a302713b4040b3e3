//! The commands an operator's page sends, and who carries them to the mount.
//!
//! A command is JSON (`{"command": "goto", "ra_h": 5.5, "dec_deg": 22}`), read strictly: an
//! unknown command or field, a missing or out-of-range value is refused with the reason before
//! anything is sent. It goes out through the operator's own link, so the router judges it by
//! the operator's rights, and the mount node gives the verdict.

use std::future::Future;

use serde::{Deserialize, Serialize};
use torus_bridge::{CommandLink, LinkOptions};
use torus_protocol::can::{MountCommandKind, RefusalCode, TelescopeRequest, TrackMode};
use torus_protocol::remote::{RemoteCommand, TelescopeCommandMsg};

/// What the page's controls send.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "command", rename_all = "snake_case", deny_unknown_fields)]
// Commands without fields are empty structs, not unit variants: serde then refuses a field
// they do not have, as it does for the others.
pub enum PageCommand {
    Unpark {},
    Park {},
    /// Every motion ends; the axes hold.
    Stop {},
    /// Slew to an ICRS place and track it.
    Goto {
        ra_h: f64,
        dec_deg: f64,
    },
    Track {
        mode: PageTrack,
    },
    /// The emergency stop: both axes' controllers e-stop at once.
    Estop {},
    /// Clear both axes' latched faults (after an e-stop, once the cause is gone).
    Clear {},
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PageTrack {
    Off,
    Sidereal,
    Lunar,
    Solar,
}

/// How a command reaches the mount.
#[derive(Debug, Clone, PartialEq)]
pub enum Outgoing {
    /// The telescope service; the mount node answers with its verdict.
    Telescope(TelescopeCommandMsg),
    /// A mount command to both axes, published (the status shows its effect).
    Mount(RemoteCommand),
}

impl PageCommand {
    /// Parse and check a command's JSON.
    pub fn parse(body: &[u8]) -> Result<Self, String> {
        let c: Self = serde_json::from_slice(body).map_err(|e| format!("bad command: {e}"))?;
        if let Self::Goto { ra_h, dec_deg } = c {
            if !(ra_h.is_finite() && (0.0..24.0).contains(&ra_h)) {
                return Err(format!("ra_h {ra_h}: must be 0 ≤ ra_h < 24 (hours)"));
            }
            if !(dec_deg.is_finite() && (-90.0..=90.0).contains(&dec_deg)) {
                return Err(format!("dec_deg {dec_deg}: must be -90 ≤ dec_deg ≤ 90"));
            }
        }
        Ok(c)
    }

    /// What goes on the wire.
    pub fn outgoing(&self) -> Outgoing {
        let telescope = |r: TelescopeRequest| Outgoing::Telescope(TelescopeCommandMsg::new(r));
        match *self {
            Self::Unpark {} => telescope(TelescopeRequest::Unpark),
            Self::Park {} => telescope(TelescopeRequest::Park),
            Self::Stop {} => telescope(TelescopeRequest::Stop),
            Self::Goto { ra_h, dec_deg } => {
                Outgoing::Telescope(TelescopeCommandMsg::goto(ra_h, dec_deg))
            }
            Self::Track { mode } => Outgoing::Telescope(TelescopeCommandMsg::track(
                match mode {
                    PageTrack::Off => TrackMode::Off,
                    PageTrack::Sidereal => TrackMode::Sidereal,
                    PageTrack::Lunar => TrackMode::Lunar,
                    PageTrack::Solar => TrackMode::Solar,
                },
                0.0,
                0.0,
            )),
            Self::Estop {} => Outgoing::Mount(RemoteCommand::EStop),
            Self::Clear {} => Outgoing::Mount(RemoteCommand::Mount(MountCommandKind::ClearFaults)),
        }
    }
}

/// What the page is told.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verdict {
    /// `accepted`, `refused` (by the mount, with the reason), `sent` (a published mount
    /// command: its effect shows in the status) or `failed` (it never got an answer).
    pub verdict: &'static str,
    pub reason: String,
}

impl Verdict {
    pub fn failed(reason: impl Into<String>) -> Self {
        Self {
            verdict: "failed",
            reason: reason.into(),
        }
    }
}

/// Carries operators' commands to the mount: each operator's own link, opened at login.
pub trait Commander: Send + Sync + 'static {
    type Link: Send + Sync + 'static;
    /// Open `user`'s link; the router may refuse the credentials.
    fn open(
        &self,
        user: &str,
        password: &str,
    ) -> impl Future<Output = Result<Self::Link, String>> + Send;
    fn send(&self, link: &Self::Link, out: Outgoing) -> impl Future<Output = Verdict> + Send;
}

/// A dashboard without logins: it shows, and nobody commands through it.
pub struct NoCommands;

impl Commander for NoCommands {
    type Link = ();
    async fn open(&self, _: &str, _: &str) -> Result<(), String> {
        Err("this dashboard takes no logins".into())
    }
    async fn send(&self, _: &(), _: Outgoing) -> Verdict {
        Verdict::failed("this dashboard takes no commands")
    }
}

/// Operators' links over Zenoh, to the router the dashboard reads through.
pub struct ZenohCommander {
    /// Where the router is and the prefix; the user is each operator.
    pub link: LinkOptions,
}

impl Commander for ZenohCommander {
    type Link = CommandLink;

    async fn open(&self, user: &str, password: &str) -> Result<CommandLink, String> {
        let o = LinkOptions {
            user: Some(user.to_string()),
            password: Some(password.to_string()),
            ..self.link.clone()
        };
        CommandLink::connect(&o)
            .await
            .map_err(|e| format!("the router did not take {user}'s login: {e}"))
    }

    async fn send(&self, link: &CommandLink, out: Outgoing) -> Verdict {
        match out {
            Outgoing::Telescope(m) => match link.request(&m).await {
                Ok(r) if r.refusal == RefusalCode::None as u8 => Verdict {
                    verdict: "accepted",
                    reason: String::new(),
                },
                Ok(r) => Verdict {
                    verdict: "refused",
                    reason: r.reason,
                },
                Err(e) => Verdict::failed(e.to_string()),
            },
            Outgoing::Mount(c) => match link.mount_command(c, 0b11).await {
                Ok(()) => Verdict {
                    verdict: "sent",
                    reason: String::new(),
                },
                Err(e) => Verdict::failed(e.to_string()),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_parse_strictly_and_map_to_the_wire() {
        let goto =
            PageCommand::parse(br#"{"command":"goto","ra_h":5.5,"dec_deg":-22.25}"#).expect("goto");
        assert_eq!(
            goto,
            PageCommand::Goto {
                ra_h: 5.5,
                dec_deg: -22.25
            }
        );
        assert_eq!(
            goto.outgoing(),
            Outgoing::Telescope(TelescopeCommandMsg::goto(5.5, -22.25))
        );
        let track = PageCommand::parse(br#"{"command":"track","mode":"lunar"}"#).expect("track");
        match track.outgoing() {
            Outgoing::Telescope(m) => assert_eq!(m.track_mode(), Some(TrackMode::Lunar)),
            o => panic!("{o:?}"),
        }
        assert_eq!(
            PageCommand::parse(br#"{"command":"estop"}"#).map(|c| c.outgoing()),
            Ok(Outgoing::Mount(RemoteCommand::EStop))
        );
        for (body, says) in [
            (&br#"{"command":"goto","ra_h":24,"dec_deg":0}"#[..], "ra_h"),
            (br#"{"command":"goto","ra_h":1,"dec_deg":91}"#, "dec_deg"),
            (br#"{"command":"goto","ra_h":1}"#, "dec_deg"),
            (
                br#"{"command":"goto","ra_h":"1","dec_deg":0}"#,
                "invalid type",
            ),
            (br#"{"command":"park","now":true}"#, "unknown field"),
            (br#"{"command":"selfdestruct"}"#, "unknown variant"),
            (br#"{"command":"track","mode":"custom"}"#, "unknown variant"),
            (br#"{}"#, "command"),
            (b"\xff\xfe", "bad command"),
            (b"", "bad command"),
        ] {
            let e = PageCommand::parse(body).expect_err(&String::from_utf8_lossy(body));
            assert!(e.contains(says), "{}: {e}", String::from_utf8_lossy(body));
        }
    }
}
