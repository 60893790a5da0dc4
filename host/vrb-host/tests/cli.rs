//! The binary as a user runs it.

use std::process::Command;

fn vrb_host() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vrb-host"))
}

#[test]
fn bench_infer_json_has_the_documented_keys() {
    let out = vrb_host()
        .args([
            "bench", "infer", "--config", "tiny", "--runs", "2", "--json",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("stdout is one JSON object");
    for key in [
        "int8_ms",
        "f32_ms",
        "speedup",
        "macs",
        "weight_bytes",
        "arena_bytes",
        "heap_bytes",
    ] {
        assert!(v.get(key).is_some(), "missing {key} in {v}");
    }
    assert_eq!(v["heap_bytes"], 0, "the core allocated during inference");
    assert!(v["weight_bytes"].as_u64().unwrap() <= 1 << 20);
    assert!(v["arena_bytes"].as_u64().unwrap() <= 256 << 10);
}

#[test]
fn bad_arguments_are_named() {
    let out = vrb_host()
        .args(["bench", "infer", "--config", "huge"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("huge"));
    let out = vrb_host()
        .args(["bench", "infer", "--isa", "neon"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("neon"));
}

#[test]
fn demo_blob_writes_a_loadable_model() {
    let dir = std::env::temp_dir().join(format!("vrb-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("tiny.vrbq");
    let out = vrb_host()
        .args(["demo-blob", "--config", "tiny", "--out"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let blob = std::fs::read(&path).unwrap();
    let model = vrb_core::model::Model::load(&blob).unwrap();
    assert_eq!(model.input_size(), (96, 96));
    std::fs::remove_dir_all(&dir).unwrap();
}
