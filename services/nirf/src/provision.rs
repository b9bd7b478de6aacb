//! `nirf provision-device`: registers a device (creating its tenant, site and room where they
//! do not exist yet) and issues it a token, printed once. Every change is audited as the
//! command's actor.

use anyhow::Context;
use clap::Args;
use nirf_store::sql::redact_url;
use nirf_store::{Principal, SqlStore, StoreConfig, StoreError, TenancyRepository, TokenSubject};

/// Arguments of `nirf provision-device`.
#[derive(Debug, Args)]
pub struct ProvisionArgs {
    /// `postgres://user@host:port/db` or `sqlite://path/to/nirf.db`.
    #[arg(long, env = "NIRF__STORE__DATABASE_URL")]
    database_url: String,
    /// The tenant (created when missing).
    #[arg(long)]
    tenant: String,
    /// The site (created when missing).
    #[arg(long, default_value = "main")]
    site: String,
    /// The room the sensor is in (created when missing).
    #[arg(long)]
    room: String,
    /// The device's name, unique in the tenant (created when missing).
    #[arg(long)]
    device: String,
    /// How long the token is valid, days.
    #[arg(long, default_value_t = 90)]
    ttl_days: u64,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Registers the device and prints its new token.
pub fn run(args: ProvisionArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        (1..=3650).contains(&args.ttl_days),
        "--ttl-days {}: expected 1 to 3650",
        args.ttl_days
    );
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?
        .block_on(async {
            let shown = redact_url(&args.database_url);
            let store = SqlStore::connect(&StoreConfig {
                max_connections: 1,
                ..StoreConfig::for_url(args.database_url.clone())
            })
            .await
            .with_context(|| format!("opening {shown}"))?;
            let actor = "service:nirf-provision";
            let tenant = match store.tenant_by_name(&args.tenant).await {
                Ok(t) => t,
                Err(StoreError::NotFound { .. }) => store
                    .create_tenant(actor, &args.tenant)
                    .await
                    .with_context(|| format!("creating tenant {}", args.tenant))?,
                Err(e) => return Err(e).context("finding the tenant"),
            };
            let admin = Principal::service(tenant.id, "nirf-provision");
            let site = match store.find_site(&admin, &args.site).await? {
                Some(id) => id,
                None => store.create_site(&admin, &args.site).await?.id,
            };
            let room = match store.find_room(&admin, site, &args.room).await? {
                Some(id) => id,
                None => store.create_room(&admin, site, &args.room).await?.id,
            };
            let device = match store.find_device(&admin, &args.device).await? {
                Some(id) => id,
                None => store.create_device(&admin, room, &args.device).await?.id,
            };
            let issued = store
                .issue_token(
                    &admin,
                    TokenSubject::Device(device),
                    &[],
                    std::time::Duration::from_secs(args.ttl_days * 86_400),
                )
                .await
                .context("issuing the token")?;
            store.close().await;
            if args.json {
                println!(
                    "{}",
                    serde_json::json!({
                        "tenant_id": tenant.id, "site_id": site, "room_id": room,
                        "device_id": device, "token_id": issued.token_id,
                        "expires_ms": issued.expires_ms, "token": issued.token,
                    })
                );
            } else {
                eprintln!(
                    "device {} (id {device}) in {}/{}/{} on {shown}; its token (shown once, valid {} days):",
                    args.device, args.tenant, args.site, args.room, args.ttl_days
                );
                println!("{}", issued.token);
            }
            Ok(())
        })
}
