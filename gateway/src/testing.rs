//! An in-memory telescope service for the gateways' unit tests: it holds a view and records
//! the commands it is sent.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use tokio::sync::watch;
use torus_bridge::{LinkError, MountView};
use torus_protocol::can::{
    PierSideCode, RefusalCode, SettingKey, TelescopeRequest, TelescopeState,
};
use torus_protocol::documents::{
    AxisLimitsDocument, AxisPair, ConfigDocument, ProtocolVersions, TelescopeDocument,
    UnreachableSky,
};
use torus_protocol::remote::{
    TelescopeCommandMsg, TelescopeReplyMsg, TelescopeSettingsMsg, TelescopeStatusMsg, VERSION,
};
use torus_protocol::telescope::Equatorial;

use crate::service::TelescopeService;

pub(crate) struct FakeMount {
    pub(crate) view: watch::Sender<MountView>,
    pub(crate) sent: Mutex<Vec<TelescopeCommandMsg>>,
    pub(crate) refuse: Mutex<Option<(RefusalCode, String)>>,
    /// The bridge's `config/*` documents by name.
    pub(crate) documents: Mutex<std::collections::HashMap<String, serde_json::Value>>,
    pub(crate) axis_states: tokio::sync::broadcast::Sender<torus_protocol::remote::AxisStateMsg>,
}

/// A status as a tracking mount would send it; `flags` as `TelescopeMotion.flags` (bit 0
/// tracking, bit 1 at home).
pub(crate) fn status(state: TelescopeState, flags: u8) -> TelescopeStatusMsg {
    TelescopeStatusMsg {
        time_s: 1.0,
        pier_side: PierSideCode::West,
        alt_deg: 45.0,
        az_deg: 90.0,
        tracking: flags & 1 != 0,
        at_home: flags & 2 != 0,
        position: Some(Equatorial {
            ra_h: 5.5,
            dec_deg: -5.0,
        }),
        utc_unix_s: 1_797_523_200.5,
        lst_h: 7.25,
        ..TelescopeStatusMsg::new(state)
    }
}

/// A `config/config` document as the shipped configuration writes it, with this horizon.
pub(crate) fn config_document(horizon_deg: f64) -> ConfigDocument {
    let limits = AxisLimitsDocument {
        max_velocity_deg_s: 20.0,
        min_position_deg: -190.0,
        max_position_deg: 190.0,
    };
    ConfigDocument {
        period_s: 0.01,
        u_limit_hz: 350_000.0,
        counts_per_rev: 101_600.0,
        limits: AxisPair {
            ascension: limits,
            declination: limits,
        },
        bridge: serde_json::Value::Null,
        telescope: TelescopeDocument {
            slew_velocity_deg_s: 4.0,
            move_rate_min_deg_s: 0.0001,
            horizon_deg,
            unreachable_sky: UnreachableSky {
                step_deg: 5.0,
                cells: vec![[12.5, 2.5]],
            },
        },
        protocol: ProtocolVersions {
            can: torus_protocol::can::VERSION,
            remote: VERSION,
        },
    }
}

impl FakeMount {
    pub(crate) fn new(s: TelescopeStatusMsg) -> Self {
        let mut v = MountView::default();
        v.status = Some(s);
        v.heard = Some(Instant::now());
        v.settings = Some(TelescopeSettingsMsg::from_values([
            4.6015, -74.0661, 2600.0, 0.0, 7.52, 7.52, 0.0, 0.0, 0.0, -90.0,
        ]));
        Self {
            view: watch::channel(v).0,
            sent: Mutex::new(vec![]),
            refuse: Mutex::new(None),
            documents: Mutex::default(),
            axis_states: tokio::sync::broadcast::channel(64).0,
        }
    }
    pub(crate) fn set_state(&self, state: TelescopeState, flags: u8) {
        self.view.send_modify(|v| {
            v.status = Some(status(state, flags));
            v.heard = Some(Instant::now());
        });
    }
}

impl TelescopeService for FakeMount {
    fn view(&self) -> MountView {
        self.view.borrow().clone()
    }
    fn changes(&self) -> watch::Receiver<MountView> {
        self.view.subscribe()
    }
    fn axis_states(
        &self,
    ) -> tokio::sync::broadcast::Receiver<torus_protocol::remote::AxisStateMsg> {
        self.axis_states.subscribe()
    }
    async fn request(&self, cmd: TelescopeCommandMsg) -> Result<TelescopeReplyMsg, LinkError> {
        self.sent.lock().expect("lock").push(cmd.clone());
        let (refusal, reason) = self
            .refuse
            .lock()
            .expect("lock")
            .clone()
            .unwrap_or((RefusalCode::None, String::new()));
        Ok(TelescopeReplyMsg {
            version: VERSION,
            request: cmd.request(),
            refusal,
            pier_side: PierSideCode::East,
            reason,
            status: None,
        })
    }
    async fn document(&self, name: &str) -> Result<serde_json::Value, LinkError> {
        let doc = self.documents.lock().expect("lock").get(name).cloned();
        doc.ok_or_else(|| LinkError::NoAnswer(format!("config/{name}"), Duration::ZERO))
    }
    fn note_setting(&self, key: SettingKey, value: f64) {
        self.view.send_modify(|v| {
            if let Some(s) = &mut v.settings {
                let mut x = s.values();
                x[key as usize] = value;
                *s = TelescopeSettingsMsg::from_values(x);
            }
        });
    }
}

pub(crate) fn requests(m: &FakeMount) -> Vec<TelescopeRequest> {
    m.sent
        .lock()
        .expect("lock")
        .iter()
        .map(|c| c.request())
        .collect()
}
