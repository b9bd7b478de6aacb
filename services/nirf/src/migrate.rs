//! `nirf migrate`: brings a database's schema up to date.

use anyhow::Context;
use clap::Args;
use nirf_store::sql::{migrate, redact_url};
use nirf_store::{SqlStore, StoreConfig};

/// Arguments of `nirf migrate`.
#[derive(Debug, Args)]
pub struct MigrateArgs {
    /// `postgres://user@host:port/db` or `sqlite://path/to/nirf.db`.
    #[arg(long, env = "NIRF__STORE__DATABASE_URL")]
    database_url: String,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Runs the migrations.
pub fn run(args: MigrateArgs) -> anyhow::Result<()> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?
        .block_on(async {
            let config = StoreConfig {
                max_connections: 1,
                ..StoreConfig::for_url(args.database_url.clone())
            };
            // Connecting applies the pending migrations; a second run reports what is there.
            let store = SqlStore::connect(&config)
                .await
                .with_context(|| format!("migrating {}", redact_url(&args.database_url)))?;
            let report = migrate::run(store.pool(), store.dialect())
                .await
                .context("checking the migrations")?;
            store.close().await;
            let known = migrate::migrations(store.dialect());
            if args.json {
                println!(
                    "{}",
                    serde_json::json!({
                        "database": redact_url(&args.database_url),
                        "version": report.version,
                        "migrations": known.iter().map(|m| serde_json::json!({"version": m.version, "name": m.name})).collect::<Vec<_>>(),
                    })
                );
            } else {
                println!(
                    "{}: schema at version {} ({} migrations known)",
                    redact_url(&args.database_url),
                    report.version,
                    known.len()
                );
            }
            Ok(())
        })
}
