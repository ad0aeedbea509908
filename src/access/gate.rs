//! The decision for one request: who is calling (a bearer key, else a verified client certificate), whether
//! their role allows the operation, and whether their bucket has a token. The accepted keys can be replaced
//! while the server runs (SIGHUP, or the keys file changing); a replacement that does not parse is refused
//! and the keys in force stay.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use parking_lot::{Mutex, RwLock};

use super::keys::KeySet;
use super::limit::{Limiter, Rate};
use super::{Operation, Role, ANONYMOUS};
use crate::config::AccessConfig;
use crate::error::{Error, Result};
use crate::telemetry::metrics;

/// An authenticated caller: the name that goes into logs and the audit trail (never the key), and the role.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller {
    pub actor: String,
    pub role: Role,
}

impl Caller {
    /// Every caller while no keys are configured.
    pub fn anonymous() -> Caller {
        Caller {
            actor: ANONYMOUS.to_owned(),
            role: Role::Operator,
        }
    }
}

pub struct Gate {
    /// Whether keys are required. Decided once at start (a keys file or environment keys were given), so a
    /// reload that empties the file locks everyone out instead of opening the service.
    enforced: bool,
    file: Option<PathBuf>,
    env: KeySet,
    keys: RwLock<Arc<KeySet>>,
    /// The file contents last looked at (loaded or refused), so polling reacts to changes only.
    seen: Mutex<Option<Vec<u8>>>,
    rates: [Rate; 4],
    limiter: Limiter,
}

fn rate_index(role: Role) -> usize {
    match role {
        Role::Monitor => 0,
        Role::Robot => 1,
        Role::Tutor => 2,
        Role::Operator => 3,
    }
}

impl Gate {
    /// A gate that admits everyone as `anonymous`.
    pub fn open() -> Gate {
        Gate::with_keys(false, None, KeySet::default(), [Rate::UNLIMITED; 4])
    }

    fn with_keys(enforced: bool, file: Option<PathBuf>, env: KeySet, rates: [Rate; 4]) -> Gate {
        Gate {
            enforced,
            file,
            keys: RwLock::new(Arc::new(env.clone())),
            env,
            seen: Mutex::new(None),
            rates,
            limiter: Limiter::default(),
        }
    }

    /// The gate `config` describes, with keys from the file and from `env` (the process environment).
    pub fn from_config(
        config: &AccessConfig,
        env: impl IntoIterator<Item = (String, String)>,
    ) -> Result<Gate> {
        let env = KeySet::from_env(env)?;
        let rate = |per_second: f64, flag: &str| {
            if per_second.is_finite() && per_second >= 0.0 {
                Ok(Rate::per_second(per_second))
            } else {
                Err(Error::Config(format!("{flag} must be a number >= 0")))
            }
        };
        let rates = [
            rate(config.rate_limit_monitor, "--rate-limit-monitor")?,
            rate(config.rate_limit_robot, "--rate-limit-robot")?,
            rate(config.rate_limit_tutor, "--rate-limit-tutor")?,
            rate(config.rate_limit_operator, "--rate-limit-operator")?,
        ];
        let enforced = config.api_keys.is_some() || !env.is_empty();
        let gate = Gate::with_keys(enforced, config.api_keys.clone(), env, rates);
        if gate.file.is_some() {
            // At start a broken file is fatal: there are no old keys to keep.
            gate.reload()?;
        }
        Ok(gate)
    }

    /// Whether requests need a key (otherwise everyone is `anonymous`).
    pub fn enforced(&self) -> bool {
        self.enforced
    }

    pub fn key_count(&self) -> usize {
        let keys = self.keys.read();
        keys.keys.len() + keys.clients.len()
    }

    /// Reads the keys file again and puts its keys (with the environment's) in force. On error the keys in
    /// force stay.
    pub fn reload(&self) -> Result<usize> {
        let Some(path) = &self.file else {
            return Ok(self.key_count());
        };
        let bytes = std::fs::read(path)
            .map_err(|e| Error::Config(format!("cannot read {}: {e}", path.display())));
        let result = bytes
            .as_ref()
            .map_err(|e| Error::Config(e.to_string()))
            .and_then(|b| {
                let text = std::str::from_utf8(b)
                    .map_err(|_| Error::Config(format!("{} is not UTF-8", path.display())))?;
                KeySet::parse(text, &path.display().to_string())?.merge(self.env.clone())
            });
        *self.seen.lock() = bytes.ok();
        let set = result?;
        let count = set.keys.len() + set.clients.len();
        self.limiter.retain(|name| {
            set.keys.iter().any(|k| k.name == name) || set.clients.iter().any(|c| c.subject == name)
        });
        *self.keys.write() = Arc::new(set);
        Ok(count)
    }

    /// Reloads when the keys file's contents differ from the last look; logs the outcome. For the poller.
    pub fn reload_if_changed(&self) {
        let Some(path) = &self.file else { return };
        let current = std::fs::read(path).ok();
        if *self.seen.lock() == current {
            return;
        }
        self.reload_logged("the keys file changed");
    }

    /// Reloads and logs the outcome loudly either way.
    pub fn reload_logged(&self, why: &str) {
        match self.reload() {
            Ok(keys) => tracing::info!(keys, reason = why, "API keys reloaded"),
            Err(e) => tracing::error!(
                error = %e,
                reason = why,
                keys_in_force = self.key_count(),
                "API keys NOT reloaded: the file is invalid; the previous keys stay in force"
            ),
        }
    }

    /// Decides one request. `authorization` is the raw `authorization` header (or metadata) value, `subject`
    /// the verified client certificate's subject.
    pub fn admit(
        &self,
        operation: Operation,
        authorization: Option<&str>,
        subject: Option<&str>,
    ) -> Result<Caller> {
        if operation.minimum() == super::Minimum::Public {
            return Ok(Caller::anonymous());
        }
        if !self.enforced {
            return Ok(Caller::anonymous());
        }
        let caller = self.authenticate(authorization, subject)?;
        if !caller.role.may(operation) {
            metrics().count_auth_refusal("forbidden");
            return Err(Error::Forbidden(format!(
                "`{}` has the {} role; this operation ({}) needs {}",
                caller.actor,
                caller.role,
                operation.name(),
                operation.minimum().describe()
            )));
        }
        self.limit(&caller)?;
        Ok(caller)
    }

    fn authenticate(&self, authorization: Option<&str>, subject: Option<&str>) -> Result<Caller> {
        let keys = self.keys.read().clone();
        // A bearer key wins over a certificate: it is the more specific statement of who is calling.
        if let Some(value) = authorization {
            let token = value
                .split_once(' ')
                .filter(|(scheme, _)| scheme.eq_ignore_ascii_case("bearer"))
                .map(|(_, token)| token.trim());
            let Some(token) = token.filter(|t| !t.is_empty()) else {
                metrics().count_auth_refusal("malformed");
                return Err(Error::Unauthenticated(
                    "the authorization header must be `Bearer <key>`".into(),
                ));
            };
            return match keys.find_key(token) {
                Some(entry) => Ok(Caller {
                    actor: entry.name.clone(),
                    role: entry.role,
                }),
                None => {
                    metrics().count_auth_refusal("unknown_key");
                    Err(Error::Unauthenticated("the API key is not valid".into()))
                }
            };
        }
        if let Some(client) = subject.and_then(|s| keys.find_client(s)) {
            return Ok(Caller {
                actor: client.subject.clone(),
                role: client.role,
            });
        }
        metrics().count_auth_refusal(if subject.is_some() {
            "unknown_client"
        } else {
            "missing_key"
        });
        Err(Error::Unauthenticated(
            "an API key is required: send `authorization: Bearer <key>`".into(),
        ))
    }

    fn rate_of(&self, caller: &Caller) -> Rate {
        let keys = self.keys.read();
        let own = keys
            .keys
            .iter()
            .find(|k| k.name == caller.actor)
            .and_then(|k| k.rate);
        let role = self.rates[rate_index(caller.role)];
        match own {
            Some(o) => Rate {
                per_second: o.rate,
                burst: o.burst.unwrap_or(Rate::per_second(o.rate).burst),
            },
            None => role,
        }
    }

    fn limit(&self, caller: &Caller) -> Result<()> {
        let rate = self.rate_of(caller);
        self.limiter
            .take(&caller.actor, rate, Instant::now())
            .map_err(|wait| {
                metrics().count_auth_refusal("rate_limited");
                metrics().count_rate_limited(caller.role.name());
                // Whole seconds, rounded up, as Retry-After has no fractions.
                let retry_after_secs = wait.as_secs() + u64::from(wait.subsec_nanos() > 0);
                Error::RateLimited {
                    message: format!(
                        "`{}` is over its rate limit of {} requests/s (burst {})",
                        caller.actor, rate.per_second, rate.burst
                    ),
                    retry_after_secs: retry_after_secs.max(1),
                }
            })
    }
}

#[cfg(test)]
mod tests {
    use super::super::keys::{hash_key, to_hex};
    use super::*;

    fn config(file: Option<PathBuf>) -> AccessConfig {
        AccessConfig {
            api_keys: file,
            allow_unauthenticated: false,
            rate_limit_monitor: 0.0,
            rate_limit_robot: 0.0,
            rate_limit_tutor: 0.0,
            rate_limit_operator: 0.0,
        }
    }

    fn entry(name: &str, role: &str, key: &str) -> String {
        format!(
            "[[key]]\nname = \"{name}\"\nrole = \"{role}\"\nsha256 = \"{}\"\n",
            to_hex(&hash_key(key))
        )
    }

    #[test]
    fn without_keys_everyone_is_anonymous() {
        let gate = Gate::from_config(&config(None), Vec::new()).unwrap();
        assert!(!gate.enforced());
        let caller = gate.admit(Operation::Forget, None, None).unwrap();
        assert_eq!(caller, Caller::anonymous());
    }

    #[test]
    fn keys_roles_and_certificates_decide() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys.toml");
        std::fs::write(
            &path,
            format!(
                "{}{}[[client]]\nsubject = \"CN=arm-9\"\nrole = \"robot\"\n",
                entry("arm-7", "robot", "rk"),
                entry("alice", "operator", "ok")
            ),
        )
        .unwrap();
        let gate = Gate::from_config(&config(Some(path)), Vec::new()).unwrap();
        let code = |r: Result<Caller>| r.map(|c| c.actor).map_err(|e| e.code());
        assert_eq!(
            code(gate.admit(Operation::Health, None, None)),
            Ok(ANONYMOUS.into())
        );
        assert_eq!(
            code(gate.admit(Operation::Classify, None, None)),
            Err("unauthenticated")
        );
        assert_eq!(
            code(gate.admit(Operation::Classify, Some("Bearer nope"), None)),
            Err("unauthenticated")
        );
        assert_eq!(
            code(gate.admit(Operation::Classify, Some("rk"), None)),
            Err("unauthenticated")
        );
        assert_eq!(
            code(gate.admit(Operation::Classify, Some("Bearer rk"), None)),
            Ok("arm-7".into())
        );
        assert_eq!(
            code(gate.admit(Operation::Classify, Some("bearer rk"), None)),
            Ok("arm-7".into())
        );
        let refused = gate
            .admit(Operation::Forget, Some("Bearer rk"), None)
            .unwrap_err();
        assert_eq!(refused.code(), "forbidden");
        assert!(refused.to_string().contains("operator role"), "{refused}");
        assert_eq!(
            code(gate.admit(Operation::Forget, Some("Bearer ok"), None)),
            Ok("alice".into())
        );
        // A verified certificate with a listed subject authenticates; a bearer key still wins.
        assert_eq!(
            code(gate.admit(Operation::Classify, None, Some("CN=arm-9"))),
            Ok("CN=arm-9".into())
        );
        assert_eq!(
            code(gate.admit(Operation::Classify, None, Some("CN=other"))),
            Err("unauthenticated")
        );
        assert_eq!(
            code(gate.admit(Operation::Forget, Some("Bearer ok"), Some("CN=arm-9"))),
            Ok("alice".into())
        );
        assert_eq!(
            code(gate.admit(Operation::Classify, Some("Bearer bad"), Some("CN=arm-9"))),
            Err("unauthenticated")
        );
    }

    #[test]
    fn a_bad_reload_keeps_the_old_keys_and_a_good_one_replaces_them() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys.toml");
        std::fs::write(&path, entry("old", "robot", "k1")).unwrap();
        let gate = Gate::from_config(&config(Some(path.clone())), Vec::new()).unwrap();
        std::fs::write(&path, "[[key]]\nname = \"broken\"\n").unwrap();
        assert!(gate.reload().is_err());
        gate.reload_if_changed();
        assert!(gate
            .admit(Operation::Classify, Some("Bearer k1"), None)
            .is_ok());
        std::fs::write(&path, entry("new", "robot", "k2")).unwrap();
        gate.reload_if_changed();
        assert!(gate
            .admit(Operation::Classify, Some("Bearer k2"), None)
            .is_ok());
        assert_eq!(
            gate.admit(Operation::Classify, Some("Bearer k1"), None)
                .unwrap_err()
                .code(),
            "unauthenticated"
        );
        // An emptied file locks everyone out rather than opening the service.
        std::fs::write(&path, "").unwrap();
        gate.reload().unwrap();
        assert!(gate.enforced());
        assert!(gate
            .admit(Operation::Classify, Some("Bearer k2"), None)
            .is_err());
    }

    #[test]
    fn a_key_over_its_rate_is_told_when_to_retry() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys.toml");
        std::fs::write(
            &path,
            format!("{}rate = 0.5\nburst = 1.0\n", entry("slow", "robot", "k")),
        )
        .unwrap();
        let gate = Gate::from_config(&config(Some(path)), Vec::new()).unwrap();
        gate.admit(Operation::Classify, Some("Bearer k"), None)
            .unwrap();
        match gate
            .admit(Operation::Classify, Some("Bearer k"), None)
            .unwrap_err()
        {
            Error::RateLimited {
                retry_after_secs, ..
            } => assert_eq!(retry_after_secs, 2),
            other => panic!("{other}"),
        }
    }
}
