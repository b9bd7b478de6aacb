//! The command line shared by `nirf-agent` and `nirf agent`: settings from the file, the
//! environment and flags; spooled scans first, then a new capture; a progress bar; a report.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use nirf_settings::{FlagValue, Layers};

use crate::agent::{Agent, ScanReport};
use crate::config::AgentConfig;
use crate::source::{CaptureLimits, Source, SourceSpec};

/// Capture a scan and upload it to ingest (spooled first, resumed after outages).
#[derive(Debug, Clone, clap::Args)]
pub struct AgentArgs {
    /// What to capture: sim:PRESET, bundle:DIR or nimbus:HOST[:PORT[:RPC_PORT]]. Without it the agent
    /// only uploads the scans its spool still holds.
    #[arg(long)]
    pub source: Option<String>,
    /// The ingest service, http://HOST:PORT or https://HOST:PORT (`agent.ingest_url`).
    #[arg(long)]
    pub ingest: Option<String>,
    /// The device token (`agent.token`; NIRF__AGENT__TOKEN keeps it out of the process list).
    #[arg(long)]
    pub token: Option<String>,
    /// The spool directory (`agent.spool_dir`).
    #[arg(long)]
    pub spool: Option<PathBuf>,
    /// PEM certificate of ingest's certificate authority (`agent.ca_cert_path`).
    #[arg(long)]
    pub ca_cert: Option<PathBuf>,
    /// Keep frame files after the commit (`agent.keep_spool`).
    #[arg(long)]
    pub keep_spool: bool,
    /// A TOML settings file with an `[agent]` section.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Frames to capture (default 120; a bundle gives at most its own).
    #[arg(long)]
    pub frames: Option<u32>,
    /// The simulator's seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The scan's idempotency key (default: `scan-<unix ms>-<pid>`); running again with the
    /// same key finds the same scan.
    #[arg(long)]
    pub scan_key: Option<String>,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// No progress bar.
    #[arg(long)]
    pub no_progress: bool,
}

/// What a run of the agent did.
#[derive(Debug, serde::Serialize)]
pub struct AgentRunReport {
    /// Scans uploaded, spooled ones first.
    pub scans: Vec<ScanReport>,
    /// Peak resident memory of the process, MiB.
    pub peak_rss_mib: Option<f64>,
}

/// Loads the settings: defaults, `--config`, `NIRF__AGENT__*`, then flags.
pub fn load_config(args: &AgentArgs) -> anyhow::Result<AgentConfig> {
    let mut flags = Vec::new();
    if let Some(v) = &args.ingest {
        flags.push(FlagValue::new("--ingest", "ingest_url", v.as_str()));
    }
    if let Some(v) = &args.token {
        flags.push(FlagValue::new("--token", "token", v.as_str()));
    }
    if let Some(v) = &args.spool {
        flags.push(FlagValue::new(
            "--spool",
            "spool_dir",
            v.display().to_string(),
        ));
    }
    if let Some(v) = &args.ca_cert {
        flags.push(FlagValue::new(
            "--ca-cert",
            "ca_cert_path",
            v.display().to_string(),
        ));
    }
    if args.keep_spool {
        flags.push(FlagValue::new("--keep-spool", "keep_spool", true));
    }
    let config: AgentConfig = Layers::new(&[("agent", "")])
        .load(args.config.as_deref(), std::env::vars(), &flags)
        .context("loading the agent's settings")?;
    config
        .validate()
        .map_err(|m| anyhow::anyhow!("invalid agent settings: {m}"))?;
    Ok(config)
}

fn bar(agent: &Agent, enabled: bool) -> Option<tokio::task::JoinHandle<()>> {
    if !enabled {
        return None;
    }
    let mut rx = agent.progress();
    Some(tokio::spawn(async move {
        let pb = indicatif::ProgressBar::new(0);
        pb.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} {msg} [{bar:30}] {pos}/{len} uploaded ({elapsed})",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        pb.enable_steady_tick(Duration::from_millis(200));
        while rx.changed().await.is_ok() {
            let p = rx.borrow().clone();
            pb.set_length(u64::from(p.planned));
            pb.set_position(u64::from(p.uploaded));
            pb.set_message(if p.failures > 0 {
                format!(
                    "{} (captured {}, retrying: {} failures)",
                    p.key, p.captured, p.failures
                )
            } else {
                format!("{} (captured {})", p.key, p.captured)
            });
            if p.committed {
                pb.println(format!("{}: committed", p.key));
            }
        }
        pb.finish_and_clear();
    }))
}

/// Runs the agent per `args`.
pub async fn run(args: AgentArgs) -> anyhow::Result<AgentRunReport> {
    let config = load_config(&args)?;
    let spec = args
        .source
        .as_deref()
        .map(SourceSpec::parse)
        .transpose()
        .context("--source")?;
    let agent = Agent::new(config)?;
    let progress = bar(&agent, !args.no_progress && !args.json);
    let mut scans = agent
        .upload_pending()
        .await
        .context("uploading the scans left in the spool")?;
    if let Some(spec) = spec {
        let key = match &args.scan_key {
            Some(k) => k.clone(),
            None => format!(
                "scan-{}-{}",
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.as_millis())
                    .unwrap_or(0),
                std::process::id()
            ),
        };
        let source = Source::open(
            &spec,
            CaptureLimits {
                frames: args.frames,
                seed: args.seed,
            },
        )
        .await
        .with_context(|| format!("opening {}", spec.describe()))?;
        let report = agent
            .capture_and_upload(source, &spec.describe(), &key)
            .await
            .with_context(|| format!("scan {key} from {}", spec.describe()))?;
        scans.push(report);
    }
    drop(agent);
    if let Some(p) = progress {
        let _ = p.await;
    }
    let report = AgentRunReport {
        scans,
        peak_rss_mib: crate::memory::peak_rss_bytes().map(|b| b as f64 / f64::from(1u32 << 20)),
    };
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).context("writing the report")?
        );
    } else {
        for s in &report.scans {
            println!(
                "scan {} (id {}): {} frames, {:.1} MB compressed ({:.2}x smaller than raw), job {}, {} retries, {} already held, {:.1} s{}",
                s.idempotency_key,
                s.scan_id,
                s.frames,
                s.payload_bytes as f64 / 1e6,
                s.raw_bytes as f64 / s.payload_bytes.max(1) as f64,
                s.job_id,
                s.retries,
                s.duplicates,
                s.seconds,
                if s.capture_cut {
                    " (capture was cut short)"
                } else {
                    ""
                }
            );
        }
        if report.scans.is_empty() {
            println!("nothing to upload");
        }
        if let Some(m) = report.peak_rss_mib {
            println!("peak resident memory: {m:.1} MiB");
        }
    }
    Ok(report)
}
