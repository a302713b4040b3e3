//! Who is logged in to the dashboard, and with which rights.
//!
//! The accounts are the observatory router's: its user dictionary (the passwords) and its
//! access control (who may command), so one credential file governs the router and the
//! dashboard. A login gives a session: a random token in a `HttpOnly`, `SameSite=Strict`
//! cookie, and a second token the page sends back in a header with every command (a page from
//! another site can neither read it nor set that header without the browser asking first).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::time::Instant;

use crate::serving::Users;

/// The session cookie's name.
pub const COOKIE: &str = "torus_session";
/// The header every command carries its session's CSRF token in.
pub const CSRF_HEADER: &str = "x-torus-csrf";
/// A session ends this long after login, however busy.
pub const SESSION_LIFETIME: Duration = Duration::from_secs(12 * 3600);
/// …and this long after its last request.
pub const SESSION_IDLE: Duration = Duration::from_secs(3600);
/// Sessions at once (each operator's holds a Zenoh session): the oldest goes first.
pub const MAX_SESSIONS: usize = 32;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Sees the dashboard; no command controls, and any command is refused.
    Observer,
    /// Commands the telescope, with their own rights at the router.
    Operator,
}

/// The people who may log in: the router's users, each an operator if the router lets them
/// command.
pub struct Accounts {
    users: Users,
    operators: Vec<String>,
}

impl Accounts {
    pub fn new(users: Users, may_command: impl Fn(&str) -> bool) -> Self {
        let operators = users
            .names()
            .filter(|u| may_command(u))
            .map(str::to_string)
            .collect();
        Self { users, operators }
    }

    /// The role of `user` if `password` is theirs.
    pub fn check(&self, user: &str, password: &str) -> Option<Role> {
        if !self.users.check(user.as_bytes(), password.as_bytes()) {
            return None;
        }
        Some(if self.operators.iter().any(|o| o == user) {
            Role::Operator
        } else {
            Role::Observer
        })
    }

    pub fn operators(&self) -> &[String] {
        &self.operators
    }
}

impl std::fmt::Debug for Accounts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Accounts")
            .field("users", &self.users)
            .field("operators", &self.operators)
            .finish()
    }
}

/// A logged-in person as a request sees them.
pub struct Session<L> {
    pub user: String,
    pub role: Role,
    pub csrf: String,
    /// An operator's own link to the mount (none for an observer).
    pub link: Option<Arc<L>>,
}

impl<L> Clone for Session<L> {
    fn clone(&self) -> Self {
        Self {
            user: self.user.clone(),
            role: self.role,
            csrf: self.csrf.clone(),
            link: self.link.clone(),
        }
    }
}

struct Entry<L> {
    session: Session<L>,
    created: Instant,
    used: Instant,
}

impl<L> Entry<L> {
    fn live(&self, now: Instant) -> bool {
        now.duration_since(self.created) < SESSION_LIFETIME
            && now.duration_since(self.used) < SESSION_IDLE
    }
}

/// The sessions, by token.
pub struct Sessions<L> {
    map: Mutex<HashMap<String, Entry<L>>>,
}

impl<L> Default for Sessions<L> {
    fn default() -> Self {
        Self {
            map: Mutex::new(HashMap::new()),
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[error("no randomness for a session token: {0}")]
pub struct NoRandomness(String);

/// 32 random bytes as hex.
pub fn token() -> Result<String, NoRandomness> {
    let mut b = [0u8; 32];
    getrandom::getrandom(&mut b).map_err(|e| NoRandomness(e.to_string()))?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

impl<L> Sessions<L> {
    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<String, Entry<L>>> {
        // A panic elsewhere while holding it leaves the map as it was: go on with it.
        self.map
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// A new session; its token (for the cookie) and the session.
    pub fn open(
        &self,
        user: &str,
        role: Role,
        link: Option<L>,
    ) -> Result<(String, Session<L>), NoRandomness> {
        let token = token()?;
        let session = Session {
            user: user.to_string(),
            role,
            csrf: self::token()?,
            link: link.map(Arc::new),
        };
        let now = Instant::now();
        let mut map = self.lock();
        map.retain(|_, e| e.live(now));
        while map.len() >= MAX_SESSIONS {
            let oldest = map
                .iter()
                .min_by_key(|(_, e)| e.used)
                .map(|(t, _)| t.clone());
            match oldest {
                Some(t) => {
                    tracing::info!(user = %map[&t].session.user, "dashboard: session ended for a newer one");
                    map.remove(&t);
                }
                None => break,
            }
        }
        map.insert(
            token.clone(),
            Entry {
                session: session.clone(),
                created: now,
                used: now,
            },
        );
        Ok((token, session))
    }

    /// The session a request's cookie names, if it is live (which it stays for another
    /// [`SESSION_IDLE`]).
    pub fn get(&self, token: &str) -> Option<Session<L>> {
        let now = Instant::now();
        let mut map = self.lock();
        let live = map.get(token).map(|e| e.live(now))?;
        if !live {
            map.remove(token);
            return None;
        }
        let e = map.get_mut(token)?;
        e.used = now;
        Some(e.session.clone())
    }

    pub fn close(&self, token: &str) -> Option<Session<L>> {
        self.lock().remove(token).map(|e| e.session)
    }

    pub fn len(&self) -> usize {
        self.lock().len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The session token in a `Cookie` header, if any.
pub fn cookie_token(header: Option<&str>) -> Option<&str> {
    header?
        .split(';')
        .filter_map(|c| c.trim().split_once('='))
        .find(|(k, _)| *k == COOKIE)
        .map(|(_, v)| v)
        .filter(|v| v.len() == 64 && v.bytes().all(|b| b.is_ascii_hexdigit()))
}

/// The `Set-Cookie` value for a new session (`secure`: over HTTPS only).
pub fn set_cookie(token: &str, secure: bool) -> String {
    format!(
        "{COOKIE}={token}; Path=/; HttpOnly; SameSite=Strict; Max-Age={}{}",
        SESSION_LIFETIME.as_secs(),
        if secure { "; Secure" } else { "" }
    )
}

/// The `Set-Cookie` value that ends it.
pub fn clear_cookie(secure: bool) -> String {
    format!(
        "{COOKIE}=; Path=/; HttpOnly; SameSite=Strict; Max-Age=0{}",
        if secure { "; Secure" } else { "" }
    )
}

/// Whether `a` and `b` are the same token, in time that does not say where they differ.
pub fn same_token(a: &str, b: &str) -> bool {
    crate::serving::same(a.as_bytes(), b.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn accounts() -> Accounts {
        let users = Users::parse("operator:o-secret\nobserver:w-secret\n").expect("users");
        Accounts::new(users, |u| u == "operator")
    }

    #[test]
    fn passwords_decide_who_and_the_router_decides_the_role() {
        let a = accounts();
        assert_eq!(a.check("operator", "o-secret"), Some(Role::Operator));
        assert_eq!(a.check("observer", "w-secret"), Some(Role::Observer));
        assert_eq!(a.check("operator", "w-secret"), None);
        assert_eq!(a.check("nobody", "o-secret"), None);
        assert_eq!(a.check("operator", ""), None);
        assert_eq!(a.operators(), ["operator"]);
        assert!(!format!("{a:?}").contains("secret"));
    }

    #[tokio::test(start_paused = true)]
    async fn sessions_end_when_idle_or_old_and_the_oldest_makes_room() {
        let s: Sessions<()> = Sessions::default();
        let (t, first) = s.open("operator", Role::Operator, Some(())).expect("open");
        assert_eq!(t.len(), 64);
        assert_ne!(t, first.csrf);
        assert!(s.get(&t).is_some_and(|x| x.link.is_some()));
        // Used every half hour: alive for 12 h, not longer.
        for _ in 0..23 {
            tokio::time::advance(Duration::from_secs(1800)).await;
            assert!(s.get(&t).is_some());
        }
        tokio::time::advance(Duration::from_secs(1800)).await;
        assert!(s.get(&t).is_none());
        // Idle for an hour: gone.
        let (t, _) = s.open("observer", Role::Observer, None).expect("open");
        tokio::time::advance(SESSION_IDLE).await;
        assert!(s.get(&t).is_none());
        // Full: the least recently used goes.
        let mut tokens = Vec::new();
        for i in 0..MAX_SESSIONS {
            tokio::time::advance(Duration::from_millis(1)).await;
            tokens.push(
                s.open(&format!("u{i}"), Role::Observer, None)
                    .expect("open")
                    .0,
            );
        }
        assert_eq!(s.len(), MAX_SESSIONS);
        let (newest, _) = s.open("late", Role::Observer, None).expect("open");
        assert_eq!(s.len(), MAX_SESSIONS);
        assert!(s.get(&newest).is_some());
        assert_eq!(
            tokens.iter().filter(|t| s.get(t).is_some()).count(),
            MAX_SESSIONS - 1
        );
        assert!(s.close(&newest).is_some());
        assert!(s.get(&newest).is_none());
    }

    #[test]
    fn the_cookie_is_found_checked_and_strict() {
        let t = "ab".repeat(32);
        let h = format!("theme=dark; {COOKIE}={t}; other=1");
        assert_eq!(cookie_token(Some(&h)), Some(t.as_str()));
        assert_eq!(cookie_token(Some("theme=dark")), None);
        assert_eq!(cookie_token(None), None);
        assert_eq!(cookie_token(Some(&format!("{COOKIE}=short"))), None);
        assert_eq!(
            cookie_token(Some(&format!("{COOKIE}={}", "zz".repeat(32)))),
            None
        );
        let c = set_cookie(&t, true);
        for part in ["HttpOnly", "SameSite=Strict", "Secure", "Path=/"] {
            assert!(c.contains(part), "{c}");
        }
        assert!(!set_cookie(&t, false).contains("Secure"));
        assert!(clear_cookie(false).contains("Max-Age=0"));
        assert!(same_token(&t, &t) && !same_token(&t, &"ab".repeat(31)));
    }
}
