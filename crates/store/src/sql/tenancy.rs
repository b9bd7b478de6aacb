//! Tenants, sites, rooms, devices, operators and tokens.

use std::collections::BTreeSet;
use std::time::Duration;

use async_trait::async_trait;
use sqlx::Row;

use super::SqlStore;
use crate::audit::{GENESIS_HASH, NewAudit};
use crate::auth::{
    IssuedToken, Principal, Scope, Subject, constant_time_eq, generate_token, hash_secret,
    scopes_from_column, scopes_to_column, split_token,
};
use crate::error::{DbContext, StoreError, StoreResult};
use crate::model::{Device, Operator, Room, Site, Tenant, now_ms};
use crate::repository::{TenancyRepository, TokenSubject};

/// Checks a name given to the store: 1 to 128 characters, no control characters.
pub(crate) fn check_name(field: &'static str, name: &str) -> StoreResult<()> {
    if name.is_empty() || name.chars().count() > 128 || name.chars().any(char::is_control) {
        return Err(StoreError::Invalid {
            field,
            message: format!("{name:?}: expected 1 to 128 characters without control characters"),
        });
    }
    Ok(())
}

/// Maps a unique-constraint failure to a conflict that names what was taken.
fn unique_or(e: sqlx::Error, what: String, during: &'static str) -> StoreError {
    match &e {
        sqlx::Error::Database(db) if db.is_unique_violation() => {
            StoreError::Conflict(format!("{what} already exists"))
        }
        _ => StoreError::Database { during, source: e },
    }
}

/// The named rows an admin creates.
#[derive(Debug, Clone, Copy)]
enum Named {
    Site,
    Room,
    Device,
    Operator,
}

impl Named {
    /// Table, row kind, and the parent's column, table and kind.
    fn describe(
        self,
    ) -> (
        &'static str,
        &'static str,
        Option<(&'static str, &'static str, &'static str)>,
    ) {
        match self {
            Named::Site => ("sites", "site", None),
            Named::Room => ("rooms", "room", Some(("site_id", "sites", "site"))),
            Named::Device => ("devices", "device", Some(("room_id", "rooms", "room"))),
            Named::Operator => ("operators", "operator", None),
        }
    }
}

impl SqlStore {
    /// Creates a named row of the principal's tenant, under a parent row of the same tenant
    /// where it has one, audited as `<kind>.create` in the same transaction.
    async fn create_named(
        &self,
        p: &Principal,
        what: Named,
        parent: Option<i64>,
        name: &str,
    ) -> StoreResult<i64> {
        p.require(Scope::Admin)?;
        let (table, kind, parent_of) = what.describe();
        check_name(kind, name)?;
        let mut tx = self.begin_write().await?;
        let (columns, values, detail) = match (parent_of, parent) {
            (Some((column, parent_table, parent_kind)), Some(parent_id)) => {
                self.owned(&mut tx, parent_table, parent_kind, parent_id, p.tenant_id)
                    .await?;
                (
                    format!("tenant_id, name, created_ms, {column}"),
                    "$1, $2, $3, $4",
                    serde_json::json!({ "name": name, column: parent_id }),
                )
            }
            (None, None) => (
                "tenant_id, name, created_ms".to_string(),
                "$1, $2, $3",
                serde_json::json!({ "name": name }),
            ),
            _ => {
                return Err(StoreError::Invalid {
                    field: "parent",
                    message: format!(
                        "a {kind} {} a parent row",
                        if parent_of.is_some() {
                            "needs"
                        } else {
                            "has no"
                        }
                    ),
                });
            }
        };
        let mut query = sqlx::query(sqlx::AssertSqlSafe(format!(
            "INSERT INTO {table} ({columns}) VALUES ({values}) RETURNING id"
        )))
        .bind(p.tenant_id)
        .bind(name)
        .bind(now_ms());
        if let Some(parent_id) = parent {
            query = query.bind(parent_id);
        }
        let id: i64 = query
            .fetch_one(&mut *tx)
            .await
            .map_err(|e| unique_or(e, format!("{kind} {name:?}"), "create row"))?
            .try_get("id")
            .during("create row")?;
        let action = match what {
            Named::Site => "site.create",
            Named::Room => "room.create",
            Named::Device => "device.create",
            Named::Operator => "operator.create",
        };
        self.append_audit(
            &mut tx,
            p.tenant_id,
            NewAudit::new(p.actor(), action, format!("{kind}:{id}")).with_detail(detail),
        )
        .await?;
        tx.commit().await.during("commit new row")?;
        Ok(id)
    }

    /// The id of a named row of the principal's tenant (under `parent` for rooms), if any.
    async fn find_named(
        &self,
        p: &Principal,
        what: Named,
        parent: Option<i64>,
        name: &str,
    ) -> StoreResult<Option<i64>> {
        p.require(Scope::Admin)?;
        let (table, _, parent_of) = what.describe();
        let row = match (what, parent_of, parent) {
            (Named::Room, Some((column, _, _)), Some(parent_id)) => {
                sqlx::query(sqlx::AssertSqlSafe(format!(
                    "SELECT id FROM {table} WHERE tenant_id = $1 AND name = $2 AND {column} = $3"
                )))
                .bind(p.tenant_id)
                .bind(name)
                .bind(parent_id)
                .fetch_optional(&self.pool)
                .await
            }
            _ => {
                sqlx::query(sqlx::AssertSqlSafe(format!(
                    "SELECT id FROM {table} WHERE tenant_id = $1 AND name = $2"
                )))
                .bind(p.tenant_id)
                .bind(name)
                .fetch_optional(&self.pool)
                .await
            }
        }
        .during("find row by name")?;
        row.map(|r| r.try_get("id").during("decode id")).transpose()
    }

    /// The site `name` of the principal's tenant, if there is one. Needs `tenant:admin`.
    pub async fn find_site(&self, p: &Principal, name: &str) -> StoreResult<Option<i64>> {
        self.find_named(p, Named::Site, None, name).await
    }

    /// The room `name` of a site, if there is one. Needs `tenant:admin`.
    pub async fn find_room(
        &self,
        p: &Principal,
        site_id: i64,
        name: &str,
    ) -> StoreResult<Option<i64>> {
        self.find_named(p, Named::Room, Some(site_id), name).await
    }

    /// The device `name` of the principal's tenant (names are unique per tenant), if there is
    /// one. Needs `tenant:admin`.
    pub async fn find_device(&self, p: &Principal, name: &str) -> StoreResult<Option<i64>> {
        self.find_named(p, Named::Device, None, name).await
    }

    /// Checks that a row of `table` with `id` belongs to the tenant.
    pub(crate) async fn owned(
        &self,
        conn: &mut sqlx::AnyConnection,
        table: &'static str,
        kind: &'static str,
        id: i64,
        tenant_id: i64,
    ) -> StoreResult<()> {
        let found = sqlx::query(sqlx::AssertSqlSafe(format!(
            "SELECT id FROM {table} WHERE id = $1 AND tenant_id = $2"
        )))
        .bind(id)
        .bind(tenant_id)
        .fetch_optional(&mut *conn)
        .await
        .during("check ownership")?;
        if found.is_none() {
            return Err(StoreError::NotFound {
                kind,
                id: id.to_string(),
            });
        }
        Ok(())
    }
}

#[async_trait]
impl TenancyRepository for SqlStore {
    async fn create_tenant(&self, actor: &str, name: &str) -> StoreResult<Tenant> {
        check_name("tenant name", name)?;
        let mut tx = self.begin_write().await?;
        let now = now_ms();
        let id: i64 = sqlx::query(
            "INSERT INTO tenants (name, created_ms, audit_seq, audit_hash) VALUES ($1, $2, 0, $3) RETURNING id",
        )
        .bind(name)
        .bind(now)
        .bind(GENESIS_HASH)
        .fetch_one(&mut *tx)
        .await
        .map_err(|e| unique_or(e, format!("tenant {name:?}"), "create tenant"))?
        .try_get("id")
        .during("create tenant")?;
        self.append_audit(
            &mut tx,
            id,
            NewAudit::new(actor, "tenant.create", format!("tenant:{id}"))
                .with_detail(serde_json::json!({ "name": name })),
        )
        .await?;
        tx.commit().await.during("commit tenant")?;
        Ok(Tenant {
            id,
            name: name.to_string(),
            created_ms: now,
        })
    }

    async fn tenant_by_name(&self, name: &str) -> StoreResult<Tenant> {
        let row = sqlx::query("SELECT id, name, created_ms FROM tenants WHERE name = $1")
            .bind(name)
            .fetch_optional(&self.pool)
            .await
            .during("find tenant")?
            .ok_or_else(|| StoreError::NotFound {
                kind: "tenant",
                id: name.to_string(),
            })?;
        Ok(Tenant {
            id: row.try_get("id").during("decode tenant")?,
            name: row.try_get("name").during("decode tenant")?,
            created_ms: row.try_get("created_ms").during("decode tenant")?,
        })
    }

    async fn create_site(&self, p: &Principal, name: &str) -> StoreResult<Site> {
        let id = self.create_named(p, Named::Site, None, name).await?;
        Ok(Site {
            id,
            tenant_id: p.tenant_id,
            name: name.into(),
        })
    }

    async fn create_room(&self, p: &Principal, site_id: i64, name: &str) -> StoreResult<Room> {
        let id = self
            .create_named(p, Named::Room, Some(site_id), name)
            .await?;
        Ok(Room {
            id,
            tenant_id: p.tenant_id,
            site_id,
            name: name.into(),
        })
    }

    async fn create_device(&self, p: &Principal, room_id: i64, name: &str) -> StoreResult<Device> {
        let id = self
            .create_named(p, Named::Device, Some(room_id), name)
            .await?;
        Ok(Device {
            id,
            tenant_id: p.tenant_id,
            room_id,
            name: name.into(),
        })
    }

    async fn create_operator(&self, p: &Principal, name: &str) -> StoreResult<Operator> {
        let id = self.create_named(p, Named::Operator, None, name).await?;
        Ok(Operator {
            id,
            tenant_id: p.tenant_id,
            name: name.into(),
        })
    }

    async fn issue_token(
        &self,
        p: &Principal,
        subject: TokenSubject,
        scopes: &[Scope],
        ttl: Duration,
    ) -> StoreResult<IssuedToken> {
        p.require(Scope::Admin)?;
        if ttl.is_zero() {
            return Err(StoreError::Invalid {
                field: "token ttl",
                message: "is 0, expected a positive duration".into(),
            });
        }
        let (kind, subject_id, table, label) = match subject {
            TokenSubject::Device(id) => ("device", id, "devices", "device"),
            TokenSubject::Operator(id) => ("operator", id, "operators", "operator"),
        };
        let scopes: BTreeSet<Scope> = if scopes.is_empty() {
            match subject {
                TokenSubject::Device(_) => Scope::device_defaults(),
                TokenSubject::Operator(_) => Scope::operator_defaults(),
            }
            .into_iter()
            .collect()
        } else {
            scopes.iter().copied().collect()
        };
        let parts = generate_token()?;
        let now = now_ms();
        let expires_ms = now.saturating_add(ttl.as_millis().min(i64::MAX as u128) as i64);
        let mut tx = self.begin_write().await?;
        self.owned(&mut tx, table, label, subject_id, p.tenant_id)
            .await?;
        let token_id: i64 = sqlx::query(
            "INSERT INTO tokens (tenant_id, lookup, subject_kind, subject_id, salt, secret_hash, scopes, created_ms, expires_ms) \
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9) RETURNING id",
        )
        .bind(p.tenant_id)
        .bind(&parts.lookup)
        .bind(kind)
        .bind(subject_id)
        .bind(parts.salt.clone())
        .bind(parts.secret_hash.clone())
        .bind(scopes_to_column(&scopes))
        .bind(now)
        .bind(expires_ms)
        .fetch_one(&mut *tx)
        .await
        .during("issue token")?
        .try_get("id")
        .during("issue token")?;
        self.append_audit(
            &mut tx,
            p.tenant_id,
            NewAudit::new(p.actor(), "token.issue", format!("token:{token_id}")).with_detail(
                serde_json::json!({
                    "subject": format!("{kind}:{subject_id}"),
                    "scopes": scopes_to_column(&scopes),
                    "expires_ms": expires_ms,
                }),
            ),
        )
        .await?;
        tx.commit().await.during("commit token")?;
        Ok(IssuedToken {
            token_id,
            token: parts.token,
            expires_ms,
        })
    }

    async fn revoke_token(&self, p: &Principal, token_id: i64) -> StoreResult<()> {
        p.require(Scope::Admin)?;
        let mut tx = self.begin_write().await?;
        let done = sqlx::query(
            "UPDATE tokens SET revoked_ms = $1 WHERE id = $2 AND tenant_id = $3 AND revoked_ms IS NULL",
        )
        .bind(now_ms())
        .bind(token_id)
        .bind(p.tenant_id)
        .execute(&mut *tx)
        .await
        .during("revoke token")?;
        if done.rows_affected() == 0 {
            return Err(StoreError::NotFound {
                kind: "token",
                id: token_id.to_string(),
            });
        }
        self.append_audit(
            &mut tx,
            p.tenant_id,
            NewAudit::new(p.actor(), "token.revoke", format!("token:{token_id}")),
        )
        .await?;
        tx.commit().await.during("commit revocation")?;
        Ok(())
    }

    async fn authenticate(&self, token: &str) -> StoreResult<Principal> {
        let (lookup, secret) = split_token(token)?;
        let unknown = || StoreError::Unauthenticated("unknown token".into());
        let row = sqlx::query(
            "SELECT t.id, t.tenant_id, t.subject_kind, t.subject_id, t.salt, t.secret_hash, t.scopes, \
                    t.expires_ms, t.revoked_ms, d.room_id \
             FROM tokens t LEFT JOIN devices d ON t.subject_kind = 'device' AND d.id = t.subject_id \
             WHERE t.lookup = $1",
        )
        .bind(lookup)
        .fetch_optional(&self.pool)
        .await
        .during("look up token")?
        .ok_or_else(unknown)?;
        let d = "decode token";
        let salt: Vec<u8> = row.try_get("salt").during(d)?;
        let stored: Vec<u8> = row.try_get("secret_hash").during(d)?;
        if !constant_time_eq(&hash_secret(&salt, secret), &stored) {
            return Err(unknown());
        }
        let token_id: i64 = row.try_get("id").during(d)?;
        if row
            .try_get::<Option<i64>, _>("revoked_ms")
            .during(d)?
            .is_some()
        {
            return Err(StoreError::Unauthenticated(format!(
                "token {token_id} was revoked"
            )));
        }
        let expires_ms: i64 = row.try_get("expires_ms").during(d)?;
        if expires_ms <= now_ms() {
            return Err(StoreError::Unauthenticated(format!(
                "token {token_id} expired at {expires_ms} ms"
            )));
        }
        let subject_id: i64 = row.try_get("subject_id").during(d)?;
        let subject = match row.try_get::<String, _>("subject_kind").during(d)?.as_str() {
            "device" => Subject::Device {
                device_id: subject_id,
                room_id: row
                    .try_get::<Option<i64>, _>("room_id")
                    .during(d)?
                    .ok_or_else(unknown)?,
                token_id,
            },
            "operator" => Subject::Operator {
                operator_id: subject_id,
                token_id,
            },
            other => {
                return Err(StoreError::Corrupt {
                    table: "tokens",
                    message: format!("unknown subject kind {other:?}"),
                });
            }
        };
        Ok(Principal {
            tenant_id: row.try_get("tenant_id").during(d)?,
            subject,
            scopes: scopes_from_column(&row.try_get::<String, _>("scopes").during(d)?)?,
        })
    }
}
