//! The commands an operator's page sends, and who carries them to the mount.
//!
//! A command is JSON (`{"command": "goto", "ra_h": 5.5, "dec_deg": 22}`), read strictly: an
//! unknown command or field, a missing or out-of-range value is refused with the reason before
//! anything is sent. It goes out through the operator's own link, so the router judges it by
//! the operator's rights, and the mount node gives the verdict.

use std::future::Future;

use serde::{Deserialize, Serialize};
use torus_bridge::{CommandLink, LinkOptions};
use torus_protocol::can::{MountCommandKind, RefusalCode, TrackMode};
use torus_protocol::remote::{RemoteCommand, TelescopeCommandMsg};
use torus_protocol::telescope::{Equatorial, TelescopeCommand};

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
    /// A mode by its label (`TrackMode::label`: sidereal, lunar, solar, king, off); custom
    /// rates are not the page's.
    Track {
        mode: String,
    },
    /// The emergency stop: both axes' controllers e-stop at once.
    Estop {},
    /// Clear both axes' latched faults (after an e-stop, once the cause is gone).
    Clear {},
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
        match &c {
            Self::Goto { ra_h, dec_deg } => {
                Equatorial::new(*ra_h, *dec_deg)?;
            }
            Self::Track { mode } => match TrackMode::from_label(mode) {
                Some(TrackMode::Custom) | None => {
                    let menu: Vec<&str> = TrackMode::ALL
                        .iter()
                        .filter(|m| **m != TrackMode::Custom)
                        .map(|m| m.label())
                        .collect();
                    return Err(format!(
                        "track mode {mode:?}: one of {} (custom rates are not the page's)",
                        menu.join(", ")
                    ));
                }
                Some(_) => {}
            },
            _ => {}
        }
        Ok(c)
    }

    /// What goes on the wire.
    pub fn outgoing(&self) -> Outgoing {
        let telescope = |c: TelescopeCommand| Outgoing::Telescope(TelescopeCommandMsg::new(c));
        match *self {
            Self::Unpark {} => telescope(TelescopeCommand::Unpark),
            Self::Park {} => telescope(TelescopeCommand::Park),
            Self::Stop {} => telescope(TelescopeCommand::Stop),
            Self::Goto { ra_h, dec_deg } => Outgoing::Telescope(TelescopeCommandMsg::new(
                TelescopeCommand::goto(ra_h, dec_deg),
            )),
            Self::Track { ref mode } => {
                // `parse` let only a known mode through.
                let mode = TrackMode::from_label(mode).unwrap_or(TrackMode::Sidereal);
                telescope(TelescopeCommand::track_at(mode))
            }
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
                Ok(r) if r.refusal == RefusalCode::None => Verdict {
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
            Outgoing::Telescope(TelescopeCommandMsg::new(TelescopeCommand::goto(
                5.5, -22.25
            )))
        );
        let track = PageCommand::parse(br#"{"command":"track","mode":"lunar"}"#).expect("track");
        match track.outgoing() {
            Outgoing::Telescope(m) => {
                assert_eq!(m.command, TelescopeCommand::track_at(TrackMode::Lunar))
            }
            o => panic!("{o:?}"),
        }
        assert_eq!(
            PageCommand::parse(br#"{"command":"estop"}"#).map(|c| c.outgoing()),
            Ok(Outgoing::Mount(RemoteCommand::EStop))
        );
        for (body, says) in [
            (
                &br#"{"command":"goto","ra_h":24,"dec_deg":0}"#[..],
                "right ascension",
            ),
            (
                br#"{"command":"goto","ra_h":1,"dec_deg":91}"#,
                "declination",
            ),
            (br#"{"command":"goto","ra_h":1}"#, "dec_deg"),
            (
                br#"{"command":"goto","ra_h":"1","dec_deg":0}"#,
                "invalid type",
            ),
            (br#"{"command":"park","now":true}"#, "unknown field"),
            (br#"{"command":"selfdestruct"}"#, "unknown variant"),
            (br#"{"command":"track","mode":"custom"}"#, "not the page's"),
            (
                br#"{"command":"track","mode":"warp"}"#,
                "one of off, sidereal",
            ),
            (br#"{}"#, "command"),
            (b"\xff\xfe", "bad command"),
            (b"", "bad command"),
        ] {
            let e = PageCommand::parse(body).expect_err(&String::from_utf8_lossy(body));
            assert!(e.contains(says), "{}: {e}", String::from_utf8_lossy(body));
        }
    }
}
