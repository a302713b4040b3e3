//! What a gateway needs of the mount: the telescope as last heard and the telescope service.
//! [`MountLink`] (Zenoh, through the bridge) is the real one; unit tests use an in-memory one.

use std::future::Future;
use std::time::Duration;

use tokio::sync::{broadcast, watch};
use torus_bridge::{LinkError, MountLink, MountView};
use torus_protocol::can::SettingKey;
use torus_protocol::documents::Document;
use torus_protocol::remote::{AxisStateMsg, TelescopeCommandMsg, TelescopeReplyMsg};

pub trait TelescopeService: Send + Sync + 'static {
    /// The telescope as last heard.
    fn view(&self) -> MountView;
    /// Changes of the view (to wait for a slew to end).
    fn changes(&self) -> watch::Receiver<MountView>;
    /// Every axis state as it arrives, for plots.
    fn axis_states(&self) -> broadcast::Receiver<AxisStateMsg>;
    /// A command to the mount; its verdict and the status it led to.
    fn request(
        &self,
        cmd: TelescopeCommandMsg,
    ) -> impl Future<Output = Result<TelescopeReplyMsg, LinkError>> + Send;
    /// A setting the mount accepted, into the view at once.
    fn note_setting(&self, key: SettingKey, value: f64);
    /// One of the bridge's JSON documents (`config/<name>`: `pointing`, `status`, ...).
    fn document(
        &self,
        name: &str,
    ) -> impl Future<Output = Result<serde_json::Value, LinkError>> + Send;
    /// One of the bridge's documents, read as its type.
    fn read<D: Document>(&self) -> impl Future<Output = Result<D, LinkError>> + Send {
        async move { Ok(D::from_json(&self.document(D::NAME).await?)?) }
    }
}

impl TelescopeService for MountLink {
    fn view(&self) -> MountView {
        MountLink::view(self)
    }
    fn changes(&self) -> watch::Receiver<MountView> {
        self.subscribe()
    }
    fn axis_states(&self) -> broadcast::Receiver<AxisStateMsg> {
        MountLink::axis_states(self)
    }
    async fn request(&self, cmd: TelescopeCommandMsg) -> Result<TelescopeReplyMsg, LinkError> {
        MountLink::request(self, &cmd).await
    }
    fn note_setting(&self, key: SettingKey, value: f64) {
        MountLink::note_setting(self, key, value)
    }
    async fn document(&self, name: &str) -> Result<serde_json::Value, LinkError> {
        MountLink::document(self, name).await
    }
}

/// Several servers of one gateway share one link.
impl<T: TelescopeService> TelescopeService for std::sync::Arc<T> {
    fn view(&self) -> MountView {
        T::view(self)
    }
    fn changes(&self) -> watch::Receiver<MountView> {
        T::changes(self)
    }
    fn axis_states(&self) -> broadcast::Receiver<AxisStateMsg> {
        T::axis_states(self)
    }
    fn request(
        &self,
        cmd: TelescopeCommandMsg,
    ) -> impl Future<Output = Result<TelescopeReplyMsg, LinkError>> + Send {
        T::request(self, cmd)
    }
    fn note_setting(&self, key: SettingKey, value: f64) {
        T::note_setting(self, key, value)
    }
    fn document(
        &self,
        name: &str,
    ) -> impl Future<Output = Result<serde_json::Value, LinkError>> + Send {
        T::document(self, name)
    }
}

/// How recent the mount's status must be for a gateway to report it as the telescope's.
pub const FRESH: Duration = Duration::from_secs(3);
