//! The keys a server accepts: from the keys file (`--api-keys`, TOML) and from `LORE_API_KEY_<NAME>`
//! environment variables.
//!
//! Only SHA-256 digests are stored. The keys are random 256-bit tokens that `lore keys new` generates, not
//! passwords a person chose, so a plain hash is enough: nobody can guess a preimage, and a slow password hash
//! would only cost time on every request. A presented key is hashed and compared with every configured digest
//! by a constant-time equality, all of them every time, so the answer's timing says nothing about which digest
//! came close.

use std::collections::BTreeSet;
use std::path::Path;

use serde::Deserialize;
use sha2::{Digest, Sha256};

use super::Role;
use crate::error::{Error, Result};

/// Prefix of the environment variables that define keys: `LORE_API_KEY_ARM_7=robot:<sha256 hex>` defines the key
/// named `arm-7` (lower case, `_` becomes `-`).
pub const ENV_PREFIX: &str = "LORE_API_KEY_";

/// Prefix of generated keys, so secret scanners and people recognise one.
pub const KEY_PREFIX: &str = "lore_";

pub type Digest32 = [u8; 32];

/// One accepted key.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyEntry {
    pub name: String,
    pub role: Role,
    pub digest: Digest32,
    /// Per-key rate limit, overriding the role's.
    pub rate: Option<RateOverride>,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RateOverride {
    /// Requests per second (0 = unlimited).
    pub rate: f64,
    /// Bucket size; defaults to the role's burst rule.
    #[serde(default)]
    pub burst: Option<f64>,
}

/// A client certificate subject that authenticates without a key (mutual TLS).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ClientEntry {
    pub subject: String,
    pub role: Role,
}

/// Everything one load of the key sources yields.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct KeySet {
    pub keys: Vec<KeyEntry>,
    pub clients: Vec<ClientEntry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct KeysFile {
    #[serde(default)]
    key: Vec<KeyLine>,
    #[serde(default)]
    client: Vec<ClientLine>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct KeyLine {
    name: String,
    role: String,
    sha256: String,
    #[serde(default)]
    rate: Option<f64>,
    #[serde(default)]
    burst: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ClientLine {
    subject: String,
    role: String,
}

fn role_of(text: &str, whose: &str) -> Result<Role> {
    Role::parse(text).ok_or_else(|| {
        Error::Config(format!(
            "{whose}: unknown role `{text}`; known: monitor, robot, tutor, operator"
        ))
    })
}

pub fn to_hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn from_hex(text: &str) -> Option<Digest32> {
    let text = text.trim();
    if text.len() != 64 || !text.is_ascii() {
        return None;
    }
    let mut out = [0u8; 32];
    for (i, byte) in out.iter_mut().enumerate() {
        *byte = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(out)
}

fn digest_of(hex: &str, whose: &str) -> Result<Digest32> {
    from_hex(hex).ok_or_else(|| {
        Error::Config(format!(
            "{whose}: `sha256` must be 64 hex digits (the SHA-256 of the key; `lore keys new` prints it)"
        ))
    })
}

/// The digest a presented key is looked up by.
pub fn hash_key(key: &str) -> Digest32 {
    Sha256::digest(key.as_bytes()).into()
}

/// Equality that reads every byte whatever the contents.
fn constant_time_eq(a: &Digest32, b: &Digest32) -> bool {
    let mut difference = 0u8;
    for (x, y) in a.iter().zip(b) {
        difference |= x ^ y;
    }
    std::hint::black_box(difference) == 0
}

/// A fresh key: 32 random bytes from the operating system's generator, hex, prefixed.
pub fn generate_key() -> String {
    use rand::TryRngCore;
    let mut bytes = [0u8; 32];
    rand::rngs::OsRng
        .try_fill_bytes(&mut bytes)
        .unwrap_or_else(|_| rand::Rng::fill(&mut rand::rng(), &mut bytes));
    format!("{KEY_PREFIX}{}", to_hex(&bytes))
}

/// The keys-file line of a key, for `lore keys new`.
pub fn toml_entry(name: &str, role: Role, key: &str) -> String {
    format!(
        "[[key]]\nname = \"{name}\"\nrole = \"{role}\"\nsha256 = \"{}\"\n",
        to_hex(&hash_key(key))
    )
}

fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | '@'))
}

impl KeySet {
    /// Parses a keys file's text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<KeySet> {
        let file: KeysFile =
            toml::from_str(text).map_err(|e| Error::Config(format!("{origin}: {e}")))?;
        let mut set = KeySet::default();
        for line in file.key {
            let whose = format!("{origin}: key `{}`", line.name);
            if !valid_name(&line.name) {
                return Err(Error::Config(format!(
                    "{whose}: a name is 1 to 64 letters, digits, `-`, `_`, `.` or `@`"
                )));
            }
            let rate = match (line.rate, line.burst) {
                (None, None) => None,
                (rate, burst) => {
                    let rate = rate.unwrap_or(0.0);
                    if !(rate.is_finite() && rate >= 0.0)
                        || burst.is_some_and(|b| !(b.is_finite() && b >= 1.0))
                    {
                        return Err(Error::Config(format!(
                            "{whose}: `rate` must be >= 0 and `burst` >= 1"
                        )));
                    }
                    Some(RateOverride { rate, burst })
                }
            };
            set.keys.push(KeyEntry {
                role: role_of(&line.role, &whose)?,
                digest: digest_of(&line.sha256, &whose)?,
                name: line.name,
                rate,
            });
        }
        for line in file.client {
            let whose = format!("{origin}: client `{}`", line.subject);
            if line.subject.trim().is_empty() {
                return Err(Error::Config(format!("{whose}: an empty subject")));
            }
            set.clients.push(ClientEntry {
                role: role_of(&line.role, &whose)?,
                subject: line.subject,
            });
        }
        Ok(set)
    }

    /// Reads the keys file.
    pub fn read(path: &Path) -> Result<KeySet> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| Error::Config(format!("cannot read {}: {e}", path.display())))?;
        KeySet::parse(&text, &path.display().to_string())
    }

    /// Keys from `LORE_API_KEY_<NAME>=<role>:<sha256 hex>` variables.
    pub fn from_env(vars: impl IntoIterator<Item = (String, String)>) -> Result<KeySet> {
        let mut set = KeySet::default();
        let mut vars: Vec<_> = vars
            .into_iter()
            .filter(|(k, _)| k.starts_with(ENV_PREFIX) && k.len() > ENV_PREFIX.len())
            .collect();
        vars.sort();
        for (var, value) in vars {
            let name = var[ENV_PREFIX.len()..]
                .to_ascii_lowercase()
                .replace('_', "-");
            let whose = format!("${var}");
            let (role, hex) = value
                .split_once(':')
                .ok_or_else(|| Error::Config(format!("{whose}: expected `<role>:<sha256 hex>`")))?;
            if !valid_name(&name) {
                return Err(Error::Config(format!("{whose}: not a valid key name")));
            }
            set.keys.push(KeyEntry {
                name,
                role: role_of(role, &whose)?,
                digest: digest_of(hex, &whose)?,
                rate: None,
            });
        }
        Ok(set)
    }

    /// Both sources together, refusing a name, digest or subject given twice: two keys under one name would
    /// make the audit trail ambiguous, and one digest under two names would make the actor depend on order.
    pub fn merge(mut self, other: KeySet) -> Result<KeySet> {
        self.keys.extend(other.keys);
        self.clients.extend(other.clients);
        let mut names = BTreeSet::new();
        let mut digests = BTreeSet::new();
        for key in &self.keys {
            if !names.insert(key.name.as_str()) {
                return Err(Error::Config(format!(
                    "the key name `{}` is given twice",
                    key.name
                )));
            }
            if !digests.insert(key.digest) {
                return Err(Error::Config(format!(
                    "the key `{}` has the same sha256 as another key",
                    key.name
                )));
            }
        }
        let mut subjects = BTreeSet::new();
        for client in &self.clients {
            if !subjects.insert(client.subject.as_str()) || names.contains(client.subject.as_str())
            {
                return Err(Error::Config(format!(
                    "the client subject `{}` is given twice or is also a key name",
                    client.subject
                )));
            }
        }
        Ok(self)
    }

    pub fn is_empty(&self) -> bool {
        self.keys.is_empty() && self.clients.is_empty()
    }

    /// The entry whose digest matches `key`. Every digest is compared, whatever matched earlier.
    pub fn find_key(&self, key: &str) -> Option<&KeyEntry> {
        let presented = hash_key(key);
        let mut found = None;
        for entry in &self.keys {
            if constant_time_eq(&entry.digest, &presented) {
                found = Some(entry);
            }
        }
        found
    }

    pub fn find_client(&self, subject: &str) -> Option<&ClientEntry> {
        self.clients.iter().find(|c| c.subject == subject)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(name: &str, role: &str, key: &str) -> String {
        format!(
            "[[key]]\nname = \"{name}\"\nrole = \"{role}\"\nsha256 = \"{}\"\n",
            to_hex(&hash_key(key))
        )
    }

    #[test]
    fn a_generated_key_is_found_by_its_printed_entry_and_nothing_else() {
        let key = generate_key();
        assert!(key.starts_with(KEY_PREFIX) && key.len() == KEY_PREFIX.len() + 64);
        assert_ne!(key, generate_key());
        let set = KeySet::parse(&toml_entry("arm-7", Role::Robot, &key), "test").unwrap();
        let found = set.find_key(&key).unwrap();
        assert_eq!((found.name.as_str(), found.role), ("arm-7", Role::Robot));
        assert!(set.find_key("lore_wrong").is_none());
        assert!(set.find_key("").is_none());
    }

    #[test]
    fn several_keys_per_role_and_clients_parse() {
        let text = format!(
            "{}{}rate = 2.0\nburst = 4.0\n[[client]]\nsubject = \"CN=arm-9\"\nrole = \"robot\"\n",
            line("old", "tutor", "k1"),
            line("new", "tutor", "k2"),
        );
        let set = KeySet::parse(&text, "t")
            .unwrap()
            .merge(KeySet::default())
            .unwrap();
        assert_eq!(set.find_key("k1").unwrap().name, "old");
        assert_eq!(set.find_key("k2").unwrap().name, "new");
        assert_eq!(
            set.find_key("k2").unwrap().rate,
            Some(RateOverride {
                rate: 2.0,
                burst: Some(4.0)
            })
        );
        assert_eq!(set.find_client("CN=arm-9").unwrap().role, Role::Robot);
        assert!(set.find_client("CN=arm-10").is_none());
    }

    #[test]
    fn bad_files_are_refused_with_a_reason() {
        for (text, needle) in [
            (line("a", "admin", "k"), "unknown role"),
            (
                "[[key]]\nname = \"a\"\nrole = \"robot\"\nsha256 = \"abc\"\n".to_string(),
                "64 hex",
            ),
            (
                "[[key]]\nname = \"a\"\nrole = \"robot\"\nkey = \"plain\"\n".to_string(),
                "unknown field",
            ),
            (line("has space", "robot", "k"), "a name is"),
            ("not toml [".to_string(), "t:"),
        ] {
            let err = KeySet::parse(&text, "t").unwrap_err().to_string();
            assert!(err.contains(needle), "{err}");
        }
        let twice_named = format!("{}{}", line("a", "robot", "k1"), line("a", "tutor", "k2"));
        let err = KeySet::parse(&twice_named, "t")
            .unwrap()
            .merge(KeySet::default());
        assert!(err.unwrap_err().to_string().contains("given twice"));
        let twice_hashed = format!("{}{}", line("a", "robot", "k"), line("b", "tutor", "k"));
        let err = KeySet::parse(&twice_hashed, "t")
            .unwrap()
            .merge(KeySet::default());
        assert!(err.unwrap_err().to_string().contains("same sha256"));
    }

    #[test]
    fn environment_keys_are_named_from_the_variable() {
        let hex = to_hex(&hash_key("secret"));
        let set = KeySet::from_env([
            ("LORE_API_KEY_ARM_7".to_string(), format!("robot:{hex}")),
            ("LORE_API_KEYS".to_string(), "/etc/keys.toml".to_string()),
            ("LORE_API_KEY".to_string(), "client side".to_string()),
            ("PATH".to_string(), "/bin".to_string()),
        ])
        .unwrap();
        assert_eq!(set.keys.len(), 1);
        assert_eq!(set.find_key("secret").unwrap().name, "arm-7");
        let err = KeySet::from_env([("LORE_API_KEY_X".to_string(), hex)]).unwrap_err();
        assert!(err.to_string().contains("<role>:"), "{err}");
    }
}
