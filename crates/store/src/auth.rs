//! Principals, scopes and bearer tokens.
//!
//! A token reads `nirf_<lookup>_<secret>`: `lookup` (12 hex digits) finds the row, `secret`
//! (64 hex digits, 256 random bits) is checked against `SHA-256(salt || secret)`. Only the salt
//! and the hash are stored; the plain token is shown once, when it is issued. The secret is
//! high-entropy, so one salted hash is enough (a slow password hash buys nothing here and would
//! cost every request).

use std::collections::BTreeSet;
use std::fmt;

use sha2::{Digest, Sha256};

use crate::error::{StoreError, StoreResult};

/// What a token may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Scope {
    /// Open scans, upload frames and commit them (edge agents).
    ScansWrite,
    /// Read scans, their frames and their progress.
    ScansRead,
    /// Read detection results and meshes (each read is audited).
    ResultsRead,
    /// Read and enqueue jobs, see dead jobs.
    JobsRead,
    /// Manage the tenant: sites, rooms, devices, operators, tokens; read the audit log.
    Admin,
}

impl Scope {
    /// Every scope.
    pub const ALL: [Scope; 5] = [
        Scope::ScansWrite,
        Scope::ScansRead,
        Scope::ResultsRead,
        Scope::JobsRead,
        Scope::Admin,
    ];

    /// The scope's name in tokens and on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            Scope::ScansWrite => "scans:write",
            Scope::ScansRead => "scans:read",
            Scope::ResultsRead => "results:read",
            Scope::JobsRead => "jobs:read",
            Scope::Admin => "tenant:admin",
        }
    }

    /// Parses a scope name.
    pub fn parse(name: &str) -> StoreResult<Scope> {
        Scope::ALL
            .into_iter()
            .find(|s| s.as_str() == name)
            .ok_or_else(|| StoreError::Invalid {
                field: "scope",
                message: format!(
                    "unknown scope {name:?}, expected one of {}",
                    Scope::ALL.map(Scope::as_str).join(", ")
                ),
            })
    }

    /// The scopes a device token gets unless told otherwise.
    pub fn device_defaults() -> Vec<Scope> {
        vec![Scope::ScansWrite]
    }

    /// The scopes an operator token gets unless told otherwise.
    pub fn operator_defaults() -> Vec<Scope> {
        vec![Scope::ScansRead, Scope::ResultsRead, Scope::JobsRead]
    }
}

/// Serialises scopes as the space-separated list kept in the `tokens.scopes` column.
pub(crate) fn scopes_to_column(scopes: &BTreeSet<Scope>) -> String {
    scopes
        .iter()
        .map(|s| s.as_str())
        .collect::<Vec<_>>()
        .join(" ")
}

/// Parses the `tokens.scopes` column.
pub(crate) fn scopes_from_column(column: &str) -> StoreResult<BTreeSet<Scope>> {
    column
        .split_whitespace()
        .map(|s| {
            Scope::parse(s).map_err(|_| StoreError::Corrupt {
                table: "tokens",
                message: format!("unknown scope {s:?}"),
            })
        })
        .collect()
}

/// Who is acting.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Subject {
    /// An edge agent, bound to one room.
    Device {
        /// The device.
        device_id: i64,
        /// Its room.
        room_id: i64,
        /// The token it presented.
        token_id: i64,
    },
    /// A person using the query API.
    Operator {
        /// The operator.
        operator_id: i64,
        /// The token presented.
        token_id: i64,
    },
    /// A trusted in-process component (a worker, the CLI with database access).
    Service {
        /// Its name, as written to the audit log.
        name: String,
    },
}

/// An authenticated caller: a tenant, a subject and what it may do. Every read and change of
/// tenant data goes through one, and sees only its tenant's rows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Principal {
    /// The tenant whose rows this principal sees.
    pub tenant_id: i64,
    /// Who is acting.
    pub subject: Subject,
    /// What it may do.
    pub scopes: BTreeSet<Scope>,
}

impl Principal {
    /// A trusted service acting for `tenant_id` with every scope.
    pub fn service(tenant_id: i64, name: impl Into<String>) -> Principal {
        Principal {
            tenant_id,
            subject: Subject::Service { name: name.into() },
            scopes: Scope::ALL.into_iter().collect(),
        }
    }

    /// The actor as the audit log names it: `device:7`, `operator:3`, `service:worker-a`.
    pub fn actor(&self) -> String {
        match &self.subject {
            Subject::Device { device_id, .. } => format!("device:{device_id}"),
            Subject::Operator { operator_id, .. } => format!("operator:{operator_id}"),
            Subject::Service { name } => format!("service:{name}"),
        }
    }

    /// Fails with [`StoreError::Forbidden`] unless the principal holds `scope`.
    pub fn require(&self, scope: Scope) -> StoreResult<()> {
        if self.scopes.contains(&scope) {
            Ok(())
        } else {
            Err(StoreError::Forbidden(format!(
                "{} lacks scope {}",
                self.actor(),
                scope.as_str()
            )))
        }
    }
}

/// A token just issued: the plain text is available only here, once.
#[derive(Clone)]
pub struct IssuedToken {
    /// The token's row id.
    pub token_id: i64,
    /// The bearer token to hand to the device or operator.
    pub token: String,
    /// When it expires (Unix milliseconds).
    pub expires_ms: i64,
}

impl fmt::Debug for IssuedToken {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("IssuedToken")
            .field("token_id", &self.token_id)
            .field("token", &"<redacted>")
            .field("expires_ms", &self.expires_ms)
            .finish()
    }
}

/// A freshly generated token's parts.
pub(crate) struct TokenParts {
    /// The public lookup id.
    pub lookup: String,
    /// The salt stored beside the hash.
    pub salt: Vec<u8>,
    /// `SHA-256(salt || secret)`.
    pub secret_hash: Vec<u8>,
    /// The full token text.
    pub token: String,
}

/// Generates a token from the operating system's random source.
pub(crate) fn generate_token() -> StoreResult<TokenParts> {
    let mut lookup = [0u8; 6];
    let mut secret = [0u8; 32];
    let mut salt = [0u8; 16];
    for buf in [&mut lookup[..], &mut secret[..], &mut salt[..]] {
        getrandom::fill(buf).map_err(|e| StoreError::Config {
            what: "random source",
            message: e.to_string(),
        })?;
    }
    let lookup = hex::encode(lookup);
    let secret = hex::encode(secret);
    let secret_hash = hash_secret(&salt, &secret);
    Ok(TokenParts {
        token: format!("nirf_{lookup}_{secret}"),
        lookup,
        salt: salt.to_vec(),
        secret_hash,
    })
}

/// `SHA-256(salt || secret)`.
pub(crate) fn hash_secret(salt: &[u8], secret: &str) -> Vec<u8> {
    let mut h = Sha256::new();
    h.update(salt);
    h.update(secret.as_bytes());
    h.finalize().to_vec()
}

/// Splits a presented token into its lookup id and secret, checking the shape only.
pub(crate) fn split_token(token: &str) -> StoreResult<(&str, &str)> {
    let malformed = || {
        StoreError::Unauthenticated(
            "malformed token: expected nirf_<12 hex digits>_<64 hex digits>".into(),
        )
    };
    let rest = token.strip_prefix("nirf_").ok_or_else(malformed)?;
    let (lookup, secret) = rest.split_once('_').ok_or_else(malformed)?;
    let is_hex = |s: &str, n: usize| s.len() == n && s.bytes().all(|b| b.is_ascii_hexdigit());
    if !is_hex(lookup, 12) || !is_hex(secret, 64) {
        return Err(malformed());
    }
    Ok((lookup, secret))
}

/// Compares two byte strings in time independent of where they differ.
pub(crate) fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_tokens_split_and_verify() {
        let parts = generate_token().expect("token");
        let (lookup, secret) = split_token(&parts.token).expect("well formed");
        assert_eq!(lookup, parts.lookup);
        assert!(constant_time_eq(
            &hash_secret(&parts.salt, secret),
            &parts.secret_hash
        ));
        let other = generate_token().expect("token");
        assert_ne!(other.token, parts.token);
        assert!(!constant_time_eq(
            &hash_secret(&parts.salt, "0".repeat(64).as_str()),
            &parts.secret_hash
        ));
    }

    #[test]
    fn malformed_tokens_are_refused_without_echo() {
        for bad in [
            "",
            "Bearer x",
            "nirf_abc_def",
            "nirf_zzzzzzzzzzzz_0000000000000000000000000000000000000000000000000000000000000000",
        ] {
            let err = split_token(bad).expect_err("malformed");
            let text = err.to_string();
            assert!(text.contains("malformed token"), "{text}");
            assert!(
                bad.is_empty() || !text.contains(bad),
                "error echoes the token: {text}"
            );
        }
    }

    #[test]
    fn scopes_round_trip_through_the_column() {
        let set: BTreeSet<Scope> = Scope::ALL.into_iter().collect();
        assert_eq!(
            scopes_from_column(&scopes_to_column(&set)).expect("parse"),
            set
        );
        assert!(Scope::parse("scans:delete").is_err());
    }

    #[test]
    fn issued_token_debug_redacts_the_secret() {
        let t = IssuedToken {
            token_id: 1,
            token: "nirf_secret".into(),
            expires_ms: 0,
        };
        assert!(!format!("{t:?}").contains("nirf_secret"));
    }
}
