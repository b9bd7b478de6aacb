//! The audit chain: each row's hash covers its fields and the previous row's hash, and the
//! tenant row keeps the chain's head, so a row changed, removed or inserted by hand is found.

use serde::Serialize;
use sha2::{Digest, Sha256};

use crate::model::AuditEntry;

/// The `prev_hash` of a tenant's first row.
pub const GENESIS_HASH: &str = "0000000000000000000000000000000000000000000000000000000000000000";

/// An audit row before it is chained.
#[derive(Debug, Clone, PartialEq)]
pub struct NewAudit {
    /// Who acted.
    pub actor: String,
    /// What was done.
    pub action: &'static str,
    /// What it was done to.
    pub target: String,
    /// Details as JSON.
    pub detail: serde_json::Value,
}

impl NewAudit {
    /// An entry with an empty detail object.
    pub fn new(actor: impl Into<String>, action: &'static str, target: impl Into<String>) -> Self {
        NewAudit {
            actor: actor.into(),
            action,
            target: target.into(),
            detail: serde_json::json!({}),
        }
    }

    /// Sets the detail object.
    pub fn with_detail(mut self, detail: serde_json::Value) -> Self {
        self.detail = detail;
        self
    }
}

/// The hash of one row: SHA-256 over its fields, each length-prefixed, and the previous hash.
#[allow(clippy::too_many_arguments)]
pub fn entry_hash(
    tenant_id: i64,
    seq: i64,
    actor: &str,
    action: &str,
    target: &str,
    detail: &str,
    at_ms: i64,
    prev_hash: &str,
) -> String {
    let mut h = Sha256::new();
    h.update(b"nirf-audit/1");
    h.update(tenant_id.to_le_bytes());
    h.update(seq.to_le_bytes());
    for field in [actor, action, target, detail, prev_hash] {
        h.update((field.len() as u64).to_le_bytes());
        h.update(field.as_bytes());
    }
    h.update(at_ms.to_le_bytes());
    hex::encode(h.finalize())
}

/// The outcome of checking a tenant's chain.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct AuditVerification {
    /// Rows checked.
    pub rows: i64,
    /// `None` when the chain is intact, else the first problem found.
    pub problem: Option<String>,
}

impl AuditVerification {
    /// Whether the chain is intact.
    pub fn is_intact(&self) -> bool {
        self.problem.is_none()
    }
}

/// Checks rows (in `seq` order) against each other and against the head kept on the tenant.
pub fn verify_chain(entries: &[AuditEntry], head_seq: i64, head_hash: &str) -> AuditVerification {
    let mut prev = GENESIS_HASH.to_string();
    let fail = |problem: String| AuditVerification {
        rows: entries.len() as i64,
        problem: Some(problem),
    };
    for (i, e) in entries.iter().enumerate() {
        let expected_seq = i as i64 + 1;
        if e.seq != expected_seq {
            return fail(format!(
                "row seq {} found where seq {expected_seq} was expected (a row was removed or inserted)",
                e.seq
            ));
        }
        if e.prev_hash != prev {
            return fail(format!(
                "row {}: prev_hash does not match row {}'s hash",
                e.seq,
                e.seq - 1
            ));
        }
        let h = entry_hash(
            e.tenant_id,
            e.seq,
            &e.actor,
            &e.action,
            &e.target,
            &e.detail,
            e.at_ms,
            &e.prev_hash,
        );
        if h != e.hash {
            return fail(format!(
                "row {}: contents do not match its hash (the row was changed)",
                e.seq
            ));
        }
        prev = h;
    }
    if head_seq != entries.len() as i64 || (head_seq > 0 && head_hash != prev) {
        return fail(format!(
            "chain ends at row {} but the tenant's head says row {head_seq} (rows were removed from the end)",
            entries.len()
        ));
    }
    AuditVerification {
        rows: entries.len() as i64,
        problem: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain(n: i64) -> Vec<AuditEntry> {
        let mut prev = GENESIS_HASH.to_string();
        (1..=n)
            .map(|seq| {
                let hash = entry_hash(
                    7,
                    seq,
                    "operator:1",
                    "scan.open",
                    "scan:1",
                    "{}",
                    seq * 10,
                    &prev,
                );
                let e = AuditEntry {
                    tenant_id: 7,
                    seq,
                    actor: "operator:1".into(),
                    action: "scan.open".into(),
                    target: "scan:1".into(),
                    detail: "{}".into(),
                    at_ms: seq * 10,
                    prev_hash: prev.clone(),
                    hash: hash.clone(),
                };
                prev = hash;
                e
            })
            .collect()
    }

    #[test]
    fn intact_chain_verifies_and_each_kind_of_tampering_is_found() {
        let rows = chain(5);
        let head = rows[4].hash.clone();
        assert!(verify_chain(&rows, 5, &head).is_intact());

        let mut changed = rows.clone();
        changed[2].target = "scan:2".into();
        let v = verify_chain(&changed, 5, &head);
        assert!(
            v.problem.as_deref().unwrap_or("").contains("row 3"),
            "{v:?}"
        );

        let mut removed = rows.clone();
        removed.remove(1);
        assert!(!verify_chain(&removed, 5, &head).is_intact());

        let truncated = rows[..4].to_vec();
        let v = verify_chain(&truncated, 5, &head);
        assert!(
            v.problem
                .as_deref()
                .unwrap_or("")
                .contains("removed from the end"),
            "{v:?}"
        );
    }
}
