//! The `nirf-ingest` binary reads its settings in layers: a TOML file, then `NIRF__*`
//! variables, then flags; bad ones are refused with where they came from.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn ingest() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_nirf-ingest"));
    c.env_remove("NIRF__STORE__DATABASE_URL")
        .env_remove("NIRF__OBJECTS__URL")
        .env("RUST_LOG", "info");
    c
}

#[test]
fn settings_come_from_the_file_the_environment_and_flags() {
    let dir = tempfile::tempdir().expect("tmp");
    let file = dir.path().join("nirf.toml");
    std::fs::write(
        &file,
        format!(
            "[ingest]\nlisten = \"127.0.0.1:1\"\nmetrics_listen = \"\"\n\
             [store]\ndatabase_url = \"sqlite://{}\"\n[objects]\nurl = \"{}\"\n",
            dir.path().join("nirf.db").display(),
            dir.path().join("objects").display()
        ),
    )
    .expect("write");
    // The flag overrides the file's port; the variable sets a limit.
    let mut child = ingest()
        .args(["--config"])
        .arg(&file)
        .args(["--listen", "127.0.0.1:0", "--log-json"])
        .env("NIRF__INGEST__MAX_FRAMES", "500")
        .stderr(Stdio::piped())
        .spawn()
        .expect("start");
    let stderr = child.stderr.take().expect("stderr");
    let started = Instant::now();
    let mut port = None;
    for line in BufReader::new(stderr).lines() {
        let line = line.expect("line");
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line)
            && v["fields"]["message"] == "serving"
        {
            port = v["fields"]["port"].as_u64();
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(30), "no start");
    }
    let port = port.expect("it logs its port");
    assert_ne!(port, 1, "the flag wins over the file");
    std::net::TcpStream::connect(("127.0.0.1", port as u16)).expect("it listens");
    child.kill().expect("kill");
    let _ = child.wait();
    assert!(
        dir.path().join("nirf.db").exists(),
        "the file's database was used"
    );

    // A typo in the file, and a variable of the wrong type, are named.
    std::fs::write(&file, "[ingest]\nlistn = \"127.0.0.1:0\"\n").expect("write");
    let out = ingest().arg("--config").arg(&file).output().expect("run");
    let text = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(text.contains("listn"), "{text}");
    let out = ingest()
        .env("NIRF__INGEST__MAX_FRAMES", "lots")
        .output()
        .expect("run");
    let text = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(text.contains("NIRF__INGEST__MAX_FRAMES"), "{text}");
}
