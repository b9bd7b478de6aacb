//! The evaluation suite's Kubernetes Indexed Job (`deploy/eval/`) runs `nirf eval` as the
//! binary parses it: its pods' shards, together, run the whole plan once, each field
//! trained by one pod, into the one volume they share.

use std::path::Path;

use serde_json::Value;

mod run_nirf;
use run_nirf::{nirf, text};

/// The objects of `deploy/eval/FILE`, as JSON values.
fn objects(file: &str) -> Vec<Value> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../deploy/eval")
        .join(file);
    let yaml = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_yaml_ng::Deserializer::from_str(&yaml)
        .map(|doc| {
            let v: serde_yaml_ng::Value =
                serde::Deserialize::deserialize(doc).unwrap_or_else(|e| panic!("{file}: {e}"));
            serde_json::to_value(v).expect("YAML as JSON")
        })
        .filter(|v| !v.is_null())
        .collect()
}

fn string(v: &Value) -> &str {
    v.as_str()
        .unwrap_or_else(|| panic!("expected a string, got {v}"))
}

/// The last line of a plan: `R rows, S scans (D distinct), M methods: ... X to run;
/// fields: F needed, B read back, T to train`, as (records to run, fields to train).
fn plan_totals(out: &str) -> (usize, usize) {
    let line = out
        .lines()
        .find(|l| l.contains(" rows, ") && l.contains("to train"))
        .unwrap_or_else(|| panic!("no totals in the plan:\n{out}"));
    let number_before = |word: &str| -> usize {
        let head = &line[..line
            .find(word)
            .unwrap_or_else(|| panic!("{word:?} in {line}"))];
        let n = head.trim_end().rsplit([' ', ',']).next().expect("a word");
        n.parse().unwrap_or_else(|e| panic!("{n:?} in {line}: {e}"))
    };
    (number_before(" to run"), number_before(" to train"))
}

#[test]
fn the_eval_job_s_shards_run_the_whole_plan_once_into_its_shared_volume() {
    let job = objects("eval-job.yaml").remove(0);
    assert_eq!(job["kind"], "Job");
    let spec = &job["spec"];
    assert_eq!(spec["completionMode"], "Indexed");
    let completions = spec["completions"].as_u64().expect("completions") as usize;
    assert!(completions >= 2);
    assert!(spec["parallelism"].as_u64().expect("parallelism") as usize <= completions);
    let pod = &spec["template"]["spec"];
    let container = &pod["containers"][0];
    assert_eq!(container["command"], serde_json::json!(["nirf"]));
    let args: Vec<&str> = container["args"]
        .as_array()
        .expect("args")
        .iter()
        .map(string)
        .collect();
    // The shard's index is the pod's completion index, expanded from its own variable.
    let shard = args
        .iter()
        .position(|a| *a == "--shard")
        .map(|i| args[i + 1])
        .expect("--shard");
    let (index, count) = shard.split_once('/').expect("K/N");
    assert_eq!(count.parse::<usize>().expect("N"), completions, "{shard}");
    let variable = index
        .strip_prefix("$(")
        .and_then(|v| v.strip_suffix(')'))
        .unwrap_or_else(|| panic!("{index}: not a variable"));
    let env = container["env"].as_array().expect("env");
    let source = env
        .iter()
        .find(|e| e["name"] == variable)
        .unwrap_or_else(|| panic!("{variable} is not set"));
    assert_eq!(
        source["valueFrom"]["fieldRef"]["fieldPath"],
        "metadata.annotations['batch.kubernetes.io/job-completion-index']"
    );
    // A retried pod resumes; every pod writes into the one ReadWriteMany claim.
    assert!(args.contains(&"--resume"), "{args:?}");
    let out_at = args.iter().position(|a| *a == "--out").expect("--out");
    let mount = container["volumeMounts"]
        .as_array()
        .expect("mounts")
        .iter()
        .find(|m| m["mountPath"] == args[out_at + 1])
        .expect("--out is a mounted volume");
    let volume = pod["volumes"]
        .as_array()
        .expect("volumes")
        .iter()
        .find(|v| v["name"] == mount["name"])
        .expect("the mounted volume");
    let claim = string(&volume["persistentVolumeClaim"]["claimName"]);
    let pvc = objects("results-pvc.yaml").remove(0);
    assert_eq!(pvc["kind"], "PersistentVolumeClaim");
    assert_eq!(string(&pvc["metadata"]["name"]), claim);
    assert_eq!(
        pvc["spec"]["accessModes"],
        serde_json::json!(["ReadWriteMany"])
    );

    // Each pod's plan, with the pod's index and a scratch --out: together the shards run
    // every record of the whole plan, and train each field once.
    let dir = tempfile::tempdir().expect("scratch");
    let out = dir.path().join("results");
    let run = |shard: Option<usize>| -> (usize, usize) {
        let mut argv: Vec<String> = args.iter().map(|a| a.to_string()).collect();
        argv[out_at + 1] = out.to_str().expect("utf-8").into();
        let at = argv.iter().position(|a| a == "--shard").expect("--shard");
        match shard {
            Some(k) => argv[at + 1] = format!("{k}/{completions}"),
            None => {
                argv.drain(at..at + 2);
            }
        }
        argv.push("--plan".into());
        let argv: Vec<&str> = argv.iter().map(String::as_str).collect();
        let o = nirf(&argv);
        assert!(o.status.success(), "{argv:?}: {}", text(&o));
        plan_totals(&String::from_utf8_lossy(&o.stdout))
    };
    let (records, fields) = run(None);
    // Both methods on every scan of the full suite, and each distinct scan's field.
    assert_eq!(records, 2 * 1060);
    assert_eq!(fields, 940);
    let shards: Vec<(usize, usize)> = (0..completions).map(|k| run(Some(k))).collect();
    assert_eq!(shards.iter().map(|s| s.0).sum::<usize>(), records);
    assert_eq!(shards.iter().map(|s| s.1).sum::<usize>(), fields);
    // Dealt out in turn, no pod trains more than one field above another.
    let most = shards.iter().map(|s| s.1).max().expect("shards");
    let least = shards.iter().map(|s| s.1).min().expect("shards");
    assert!(most - least <= 1, "{shards:?}");
    assert!(!out.exists(), "a plan writes nothing");
}
