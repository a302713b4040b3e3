//! Who may command, as the observatory router's configuration says: its user dictionary and
//! its access control, read so a gateway that logs people in (the dashboard) gives each the
//! rights the router will give their own session, from the same file.
//!
//! The decision follows Zenoh's own (`policy_decision_point`): a deny rule that includes the
//! key wins; otherwise the default permission if it is `allow`; otherwise an allow rule that
//! includes the key. Subjects are matched by user name only; a subject that names no users
//! grants nobody here, nor one that needs a certificate name: the sessions a gateway opens for
//! the people it logs in show no certificate of theirs (the dashboard reaches the router over
//! loopback TCP, where the shipped configuration lets the password decide).

use std::path::{Path, PathBuf};

use serde::Deserialize;
use zenoh::key_expr::keyexpr;

#[derive(Debug, thiserror::Error)]
pub enum AccessError {
    #[error("{path}: {reason}")]
    Config { path: PathBuf, reason: String },
    #[error("access control: {0}")]
    Acl(String),
}

#[derive(Debug, Clone, Deserialize)]
struct Rule {
    id: String,
    messages: Vec<String>,
    /// Omitted: both flows.
    #[serde(default)]
    flows: Option<Vec<String>>,
    permission: Permission,
    key_exprs: Vec<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
enum Permission {
    Allow,
    Deny,
}

#[derive(Debug, Clone, Deserialize)]
struct Subject {
    id: String,
    /// Zenoh writes an absent list as null.
    #[serde(default)]
    usernames: Option<Vec<String>>,
    #[serde(default)]
    cert_common_names: Option<Vec<String>>,
}

#[derive(Debug, Clone, Deserialize)]
struct Policy {
    rules: Vec<String>,
    subjects: Vec<String>,
}

#[derive(Debug, Clone, Deserialize)]
struct AclConfig {
    #[serde(default)]
    enabled: bool,
    #[serde(default = "deny")]
    default_permission: Permission,
    #[serde(default)]
    rules: Vec<Rule>,
    #[serde(default)]
    subjects: Vec<Subject>,
    #[serde(default)]
    policies: Vec<Policy>,
}

fn deny() -> Permission {
    Permission::Deny
}

/// A router's access control, as far as user names go.
#[derive(Debug, Clone)]
pub struct RouterAccess {
    /// `transport.auth.usrpwd.dictionary_file`: the users and their passwords.
    pub dictionary_file: Option<PathBuf>,
    acl: AclConfig,
}

impl RouterAccess {
    /// Read a router's configuration file (JSON5, as `torus router --zenoh-config` takes).
    pub fn load(path: &Path) -> Result<Self, AccessError> {
        let err = |reason: String| AccessError::Config {
            path: path.to_path_buf(),
            reason,
        };
        let config = zenoh::Config::from_file(path).map_err(|e| err(e.to_string()))?;
        let dictionary_file = config
            .get_json("transport/auth/usrpwd/dictionary_file")
            .ok()
            .and_then(|j| serde_json::from_str::<Option<String>>(&j).ok().flatten())
            .map(PathBuf::from);
        let acl = config
            .get_json("access_control")
            .map_err(|e| err(e.to_string()))?;
        let mut access = Self::from_acl_json(&acl).map_err(|e| err(e.to_string()))?;
        access.dictionary_file = dictionary_file;
        Ok(access)
    }

    /// From the `access_control` section as JSON.
    pub fn from_acl_json(json: &str) -> Result<Self, AccessError> {
        let acl: AclConfig =
            serde_json::from_str(json).map_err(|e| AccessError::Acl(e.to_string()))?;
        for r in &acl.rules {
            for k in &r.key_exprs {
                keyexpr::new(k.as_str())
                    .map_err(|e| AccessError::Acl(format!("rule {}: {k}: {e}", r.id)))?;
            }
        }
        for p in &acl.policies {
            for id in &p.rules {
                if !acl.rules.iter().any(|r| &r.id == id) {
                    return Err(AccessError::Acl(format!("a policy names no rule {id:?}")));
                }
            }
            for id in &p.subjects {
                if !acl.subjects.iter().any(|s| &s.id == id) {
                    return Err(AccessError::Acl(format!(
                        "a policy names no subject {id:?}"
                    )));
                }
            }
        }
        Ok(Self {
            dictionary_file: None,
            acl,
        })
    }

    /// Whether the router lets `user` send `message` (`put`, `query`, …) on `key` into it.
    pub fn allows(&self, user: &str, message: &str, key: &str) -> bool {
        let acl = &self.acl;
        if !acl.enabled {
            return true;
        }
        let Ok(key) = keyexpr::new(key) else {
            return false;
        };
        let subjects: Vec<&str> = acl
            .subjects
            .iter()
            .filter(|s| {
                s.cert_common_names.is_none() && s.usernames.iter().flatten().any(|u| u == user)
            })
            .map(|s| s.id.as_str())
            .collect();
        let rules = acl
            .policies
            .iter()
            .filter(|p| p.subjects.iter().any(|s| subjects.contains(&s.as_str())))
            .flat_map(|p| p.rules.iter())
            .filter_map(|id| acl.rules.iter().find(|r| &r.id == id))
            .filter(|r| {
                r.messages.iter().any(|m| m == message)
                    && r.flows
                        .as_ref()
                        .is_none_or(|f| f.iter().any(|f| f == "ingress"))
                    && r.key_exprs
                        .iter()
                        .any(|k| keyexpr::new(k.as_str()).is_ok_and(|k| k.includes(key)))
            });
        let mut allowed = false;
        for r in rules {
            match r.permission {
                Permission::Deny => return false,
                Permission::Allow => allowed = true,
            }
        }
        allowed || acl.default_permission == Permission::Allow
    }

    /// Whether `user` may command the mount under `prefix`: ask the telescope service and put
    /// mount commands (the e-stop, clearing faults).
    pub fn may_command(&self, user: &str, prefix: &str) -> bool {
        let p = prefix.trim_end_matches('/');
        self.allows(user, "query", &format!("{p}/mount/telescope/request"))
            && self.allows(user, "put", &format!("{p}/mount/command"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> RouterAccess {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/zenoh/router.json5");
        RouterAccess::load(Path::new(path)).expect("shipped router config")
    }

    #[test]
    fn the_shipped_router_lets_operators_command_and_observers_read() {
        let a = shipped();
        assert_eq!(
            a.dictionary_file.as_deref(),
            Some(Path::new("/etc/torus/zenoh-users"))
        );
        assert!(a.may_command("operator", "torus"));
        assert!(!a.may_command("observer", "torus"));
        assert!(!a.may_command("nobody", "torus"));
        assert!(a.allows("observer", "declare_subscriber", "torus/axis/0/state"));
        assert!(!a.allows("observer", "put", "torus/axis/0/setpoint"));
        // Another prefix is not in the shipped rules.
        assert!(!a.may_command("operator", "elsewhere"));
        // The bridge's rule covers torus/**.
        assert!(a.may_command("bridge", "torus"));
    }

    #[test]
    fn deny_rules_win_and_the_default_applies_when_nothing_denies() {
        let json = r#"{
            "enabled": true, "default_permission": "allow",
            "rules": [{"id": "no-commands", "messages": ["query", "put"], "flows": ["ingress"],
                       "permission": "deny", "key_exprs": ["torus/mount/**"]}],
            "subjects": [{"id": "guests", "usernames": ["guest"]}],
            "policies": [{"rules": ["no-commands"], "subjects": ["guests"]}]
        }"#;
        let a = RouterAccess::from_acl_json(json).expect("acl");
        assert!(!a.may_command("guest", "torus"));
        assert!(a.may_command("anyone-else", "torus"));
        // Access control off: everyone who may connect may command.
        let off = RouterAccess::from_acl_json(r#"{"enabled": false}"#).expect("acl");
        assert!(off.may_command("guest", "torus"));
    }

    #[test]
    fn a_subject_that_needs_a_certificate_grants_no_login() {
        let json = r#"{
            "enabled": true,
            "rules": [{"id": "cmd", "messages": ["query", "put"], "flows": ["ingress"],
                       "permission": "allow", "key_exprs": ["torus/mount/**"]}],
            "subjects": [{"id": "campus", "cert_common_names": ["operator"], "usernames": ["alice"]}],
            "policies": [{"rules": ["cmd"], "subjects": ["campus"]}]
        }"#;
        let a = RouterAccess::from_acl_json(json).expect("acl");
        assert!(!a.may_command("alice", "torus"));
    }

    #[test]
    fn broken_access_control_is_an_error_not_a_guess() {
        for (json, says) in [
            (
                r#"{"enabled": true, "policies": [{"rules": ["x"], "subjects": []}]}"#,
                "no rule",
            ),
            (
                r#"{"enabled": true, "rules": [{"id": "r", "messages": ["put"], "permission": "allow", "key_exprs": ["a//b"]}]}"#,
                "a//b",
            ),
            (r#"{"enabled": "yes"}"#, "boolean"),
            (
                r#"{"rules": [{"id": "r", "messages": ["put"], "permission": "maybe", "key_exprs": ["a"]}]}"#,
                "maybe",
            ),
        ] {
            let e = RouterAccess::from_acl_json(json)
                .expect_err(json)
                .to_string();
            assert!(e.contains(says), "{json}: {e}");
        }
        let e = RouterAccess::load(Path::new("/nonexistent/router.json5"))
            .expect_err("missing")
            .to_string();
        assert!(e.contains("/nonexistent/router.json5"), "{e}");
    }
}
