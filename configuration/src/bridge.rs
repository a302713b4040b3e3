//! What the configuration builds for the Zenoh bridge: its settings and the documents it
//! serves under `config/*` (models, gains, limits, what the gateways tell their clients).

use std::collections::BTreeMap;
use std::time::Duration;

use serde_json::json;
use torus_bridge::BridgeConfig;
use torus_control::axis::{Axis, LoopKind};
use torus_protocol::documents::{
    AxisLimitsDocument, AxisPair, ConfigDocument, Document, ProtocolVersions, TelescopeDocument,
    UnreachableSky,
};

use crate::TorusConfig;

/// Cell size of the unreachable sky in the configuration document, deg.
const UNREACHABLE_STEP_DEG: f64 = 5.0;

impl TorusConfig {
    /// The bridge's settings from the config file, and the documents it serves under
    /// `config/*`.
    pub fn bridge_config(&self) -> anyhow::Result<BridgeConfig> {
        let cfg = self;
        let t = &cfg.bus.timing;
        let mut documents = BTreeMap::new();
        documents.insert(
            "models".into(),
            json!({
                "ascension": cfg.axis(Axis::Ascension).model,
                "declination": cfg.axis(Axis::Declination).model,
            }),
        );
        let mut gains = serde_json::Map::new();
        for axis in Axis::ALL {
            for lp in LoopKind::ALL {
                let l = cfg.axis(axis).loop_config(lp);
                let (c, d) = cfg.controller(&cfg.loop_build(axis, lp, l.controller))?;
                gains.insert(
                format!("{axis}.{lp}"),
                json!({"controller": torus_control::controller::LoopController::kind(&c), "design": d}),
            );
            }
        }
        documents.insert("gains".into(), serde_json::Value::Object(gains));
        let config = ConfigDocument {
            period_s: cfg.control.period_s,
            u_limit_hz: cfg.control.u_limit_hz,
            counts_per_rev: cfg.encoder.counts_per_rev,
            limits: AxisPair {
                ascension: limits(cfg, Axis::Ascension),
                declination: limits(cfg, Axis::Declination),
            },
            bridge: serde_json::to_value(&cfg.bridge)?,
            telescope: TelescopeDocument {
                slew_velocity_deg_s: cfg.mount.slew_velocity_deg_s,
                move_rate_min_deg_s: torus_nodes::mount::MOVE_RATE_MIN_DEG_S,
                horizon_deg: cfg.mount.horizon_deg,
                // The dashboard shades these on its sky chart.
                unreachable_sky: UnreachableSky {
                    step_deg: UNREACHABLE_STEP_DEG,
                    cells: cfg
                        .mount
                        .working_area()
                        .unreachable_sky(UNREACHABLE_STEP_DEG),
                },
            },
            protocol: ProtocolVersions {
                can: torus_protocol::can::VERSION,
                remote: torus_protocol::remote::VERSION,
            },
        };
        documents.insert(ConfigDocument::NAME.into(), config.to_json());
        Ok(BridgeConfig {
            id: cfg.bus.nodes.bridge,
            ids: cfg.bus.nodes,
            prefix: cfg.bridge.prefix.clone(),
            period_s: cfg.control.period_s,
            telemetry_every: cfg.bridge.telemetry_every,
            limits: [
                cfg.axis_limits(Axis::Ascension),
                cfg.axis_limits(Axis::Declination),
            ],
            heartbeat_timeout: Duration::from_millis(
                t.heartbeat_timeout_ms.max(3 * t.heartbeat_period_ms),
            ),
            heartbeat_period: Duration::from_millis(t.heartbeat_period_ms),
            min_setpoint_interval: Duration::from_millis(cfg.bridge.min_setpoint_interval_ms),
            documents,
            telescope: Some(torus_bridge::TelescopeView {
                frame: cfg.frame()?,
                area: cfg.mount.working_area(),
                site: cfg.site,
            }),
        })
    }
}

fn limits(cfg: &TorusConfig, axis: Axis) -> AxisLimitsDocument {
    let l = cfg.axis_limits(axis);
    AxisLimitsDocument {
        max_velocity_deg_s: l.max_velocity_deg_s,
        min_position_deg: l.min_position_deg,
        max_position_deg: l.max_position_deg,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_configuration_writes_a_config_document_its_readers_read() {
        let cfg = TorusConfig::parse(include_str!("../../config/torus.toml"), "torus.toml")
            .expect("the shipped configuration");
        let b = cfg.bridge_config().expect("bridge settings");
        let doc = ConfigDocument::from_json(&b.documents["config"]).expect("reads back");
        assert_eq!(doc.telescope.horizon_deg, cfg.mount.horizon_deg);
        assert_eq!(doc.limits.declination, limits(&cfg, Axis::Declination));
        assert_eq!(doc.protocol.remote, torus_protocol::remote::VERSION);
    }
}
