//! The binary as a user runs it.

use std::path::PathBuf;
use std::process::Command;

/// Asserts the command succeeded, showing its stderr otherwise.
fn ok(o: std::process::Output) -> std::process::Output {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    o
}

/// Asserts the command failed with an error naming every one of `names`
/// (the file, field or value at fault); returns its stderr.
fn refused(o: &std::process::Output, names: &[&str]) -> String {
    let e = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success(), "succeeded; stderr: {e}");
    for n in names {
        assert!(e.contains(n), "the error does not name {n:?}: {e}");
    }
    e
}

fn vrb_host() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vrb-host"))
}

#[test]
fn bench_infer_json_has_the_documented_keys() {
    let out = ok(vrb_host()
        .args([
            "bench", "infer", "--config", "tiny", "--runs", "2", "--json",
        ])
        .output()
        .unwrap());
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
        "threads",
        "peak_fraction",
        "isa_macs_per_cycle",
        "ceilings",
        "issued_macs",
        "ceiling_ms",
    ] {
        assert!(v.get(key).is_some(), "missing {key} in {v}");
    }
    assert_eq!(v["heap_bytes"], 0, "the core allocated during inference");
    // Every operator timed, in graph order, their MACs adding up to the network's.
    let layers = v["int8_layers"].as_array().unwrap();
    assert!(layers.iter().enumerate().all(|(i, l)| l["index"] == i));
    let macs: u64 = layers.iter().map(|l| l["macs"].as_u64().unwrap()).sum();
    assert_eq!(Some(macs), v["macs"].as_u64(), "{v}");
    assert!(v["weight_bytes"].as_u64().unwrap() <= 1 << 20);
    assert!(v["arena_bytes"].as_u64().unwrap() <= 256 << 10);
    assert!(
        v["thread_speedup"].is_null(),
        "one thread has nothing to compare"
    );
    // On two threads the same blob on one is timed in the same rounds.
    let out = ok(vrb_host()
        .args([
            "bench",
            "infer",
            "--config",
            "tiny",
            "--runs",
            "2",
            "--threads",
            "2",
            "--json",
        ])
        .output()
        .unwrap());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["threads"], 2);
    assert!(v["one_thread_ms"].as_f64().is_some_and(|t| t > 0.0), "{v}");
    assert!(v["thread_speedup"].as_f64().is_some_and(|x| x > 0.0), "{v}");
}

#[test]
fn bad_arguments_are_named() {
    let out = vrb_host()
        .args(["bench", "infer", "--config", "huge"])
        .output()
        .unwrap();
    refused(&out, &["huge", "--config"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("huge"));
    let out = vrb_host()
        .args(["bench", "infer", "--isa", "neon"])
        .output()
        .unwrap();
    refused(&out, &["neon", "--isa"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("neon"));
}

#[test]
fn demo_blob_writes_a_loadable_model() {
    let dir_guard = tempfile::tempdir().unwrap();
    let dir = dir_guard.path().to_path_buf();
    let path = dir.join("tiny.vrbq");
    ok(vrb_host()
        .args(["demo-blob", "--config", "tiny", "--out"])
        .arg(&path)
        .output()
        .unwrap());
    let blob = std::fs::read(&path).unwrap();
    let model = vrb_core::model::Model::load(&blob).unwrap();
    assert_eq!(model.input_size(), (96, 96));
}

fn panda_urdf() -> String {
    format!(
        "{}/../../fixtures/robots/panda.urdf",
        env!("CARGO_MANIFEST_DIR")
    )
}

#[test]
fn robot_fk_json_gives_pose_and_jacobian() {
    let out = ok(vrb_host()
        .args([
            "robot",
            "fk",
            "--urdf",
            &panda_urdf(),
            "--q",
            "0,-0.785,0,-2.356,0,1.571,0.785",
            "--json",
        ])
        .output()
        .unwrap());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let p: Vec<f64> = v["position"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    // Franka's ready pose: flange at about (0.307, 0, 0.590).
    assert!(
        (p[0] - 0.307).abs() < 1e-3 && p[1].abs() < 1e-3 && (p[2] - 0.590).abs() < 1e-3,
        "{p:?}"
    );
    assert_eq!(v["quaternion_wxyz"].as_array().unwrap().len(), 4);
    let j = v["jacobian"].as_array().unwrap();
    assert_eq!(j.len(), 6);
    assert!(j.iter().all(|r| r.as_array().unwrap().len() == 7));

    // A list that starts with a negative number is a value, not a flag.
    let neg = ok(vrb_host()
        .args(["robot", "fk", "--urdf", &panda_urdf(), "--json", "--q"])
        .arg("-1.0,0.3,0,-1.5,0,1.8,0.7")
        .output()
        .unwrap());
    let w: serde_json::Value = serde_json::from_slice(&neg.stdout).unwrap();
    assert_ne!(w["position"], v["position"]);
}

#[test]
fn robot_fk_names_bad_input() {
    let out = vrb_host()
        .args(["robot", "fk", "--urdf", &panda_urdf(), "--q", "0,0,0"])
        .output()
        .unwrap();
    refused(&out, &["--q", "3 values"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("3 values; the chain has 7"));
    let out = vrb_host()
        .args(["robot", "fk", "--urdf", "/nonexistent.urdf", "--q", "0"])
        .output()
        .unwrap();
    refused(&out, &["/nonexistent.urdf"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent.urdf"));
}

#[test]
fn bench_control_json_has_host_us_per_cycle() {
    let out = ok(vrb_host()
        .args(["bench", "control", "--cycles", "2000", "--json"])
        .output()
        .unwrap());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["host_us_per_cycle"].as_f64().unwrap() > 0.0);
    assert_eq!(v["dof"], 7);
}

#[test]
fn sim_render_writes_the_images_and_reports_the_task() {
    let dir_guard = tempfile::tempdir().unwrap();
    let dir = dir_guard.path().to_path_buf();
    let (rgb, depth, mask) = (
        dir.join("rgb.png"),
        dir.join("depth.png"),
        dir.join("mask.png"),
    );
    let out = ok(vrb_host()
        .args([
            "sim",
            "render",
            "--task",
            "microwave",
            "--goal",
            "--seed",
            "3",
            "--width",
            "160",
            "--height",
            "120",
        ])
        .arg("--out")
        .arg(&rgb)
        .arg("--depth")
        .arg(&depth)
        .arg("--mask")
        .arg(&mask)
        .arg("--json")
        .output()
        .unwrap());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(v["task"], "microwave");
    assert_eq!(v["task_success"], true, "{v}");
    assert!(v["robot_pixels"].as_u64().unwrap() > 0);
    assert!(v["intrinsics"]["fx"].as_f64().unwrap() > 0.0);
    for p in [&rgb, &depth, &mask] {
        assert!(std::fs::metadata(p).unwrap().len() > 100, "{}", p.display());
    }
    // A bad task names itself and the choices.
    let bad = vrb_host()
        .args(["sim", "render", "--task", "oven", "--out"])
        .arg(&rgb)
        .output()
        .unwrap();
    refused(&bad, &["oven", "microwave"]);
}

#[test]
fn bench_sim_speed_json_has_the_documented_keys() {
    let out = ok(vrb_host()
        .args(["bench", "sim-speed", "--scale", "0.05", "--json"])
        .output()
        .unwrap());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    for key in ["physics_steps_per_s", "env_steps_per_s", "generator_fps"] {
        assert!(v[key].as_f64().unwrap() > 0.0, "missing {key} in {v}");
    }
}

fn sample_args() -> Vec<String> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/human-videos");
    vec![
        "--frames".into(),
        root.join("EPIC-KITCHENS").display().to_string(),
        "--detections".into(),
        root.join("hand-objects").display().to_string(),
        "--annotations".into(),
        root.join("annotations/EPIC_100_train.csv")
            .display()
            .to_string(),
    ]
}

/// The sample videos' labels, extracted into `dir/labels`.
fn extract_sample_labels(dir: &std::path::Path) -> PathBuf {
    let labels = dir.join("labels");
    ok(vrb_host()
        .arg("extract")
        .args(sample_args())
        .arg("--out")
        .arg(&labels)
        .output()
        .unwrap());
    labels
}

#[test]
fn extract_then_score_and_bench_print_the_documented_keys() {
    let out_guard = tempfile::tempdir().unwrap();
    let out = out_guard.path().join("out");
    let run = ok(vrb_host()
        .arg("extract")
        .args(sample_args())
        .arg("--out")
        .arg(&out)
        .arg("--json")
        .output()
        .unwrap());
    let s: serde_json::Value = serde_json::from_slice(&run.stdout).expect("one JSON object");
    assert_eq!(s["segments"], 2);
    let truth = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fixtures/human-videos/ground_truth.jsonl");
    let score = ok(vrb_host()
        .args(["extract", "score", "--labels"])
        .arg(&out)
        .arg("--truth")
        .arg(&truth)
        .arg("--json")
        .output()
        .unwrap());
    let v: serde_json::Value = serde_json::from_slice(&score.stdout).unwrap();
    for key in [
        "contact_px_median",
        "waypoint_px_median",
        "homography_px_median",
        "kept_fraction",
        "no_contact_segments",
        "no_contact_kept",
    ] {
        assert!(v.get(key).is_some(), "missing {key} in {v}");
    }
    assert_eq!(
        (
            v["no_contact_segments"].as_u64(),
            v["no_contact_kept"].as_u64()
        ),
        (Some(0), Some(0))
    );
    // A share of clips without contact outside 0-1 is refused, naming the value.
    let bad = vrb_host()
        .args([
            "fixtures",
            "human-videos",
            "--no-contact",
            "1.5",
            "--clips",
            "1",
            "--out",
        ])
        .arg(out.with_extension("videos"))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("--no-contact 1.5"), "{err}");
    let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fixtures/models/tiny/model.vrbq");
    let scored = ok(vrb_host()
        .args(["extract", "score", "--labels"])
        .arg(&out)
        .arg("--truth")
        .arg(&truth)
        .arg("--model")
        .arg(&model)
        .arg("--json")
        .output()
        .unwrap());
    let m: serde_json::Value = serde_json::from_slice(&scored.stdout).unwrap();
    let crops = m["model"]["crops"].as_u64().unwrap();
    assert!(crops > 0, "{m}");
    assert_eq!(m["model"]["contacts"].as_u64(), Some(5 * crops));
    let bench = ok(vrb_host()
        .args(["bench", "extract"])
        .args(sample_args())
        .arg("--json")
        .output()
        .unwrap());
    let b: serde_json::Value = serde_json::from_slice(&bench.stdout).unwrap();
    assert!(b["frames_per_s"].as_f64().unwrap() > 0.0);
    assert!(b["homography_pairs_per_s_per_core"].as_f64().unwrap() > 0.0);
    // A bad shard names the value.
    let bad = vrb_host()
        .arg("extract")
        .args(sample_args())
        .args(["--out", "/tmp/x", "--shard", "4/4"])
        .output()
        .unwrap();
    refused(&bad, &["4/4"]);
}

#[test]
fn train_then_quantize_a_tiny_model_on_the_sample_labels() {
    let base_guard = tempfile::tempdir().unwrap();
    let base = base_guard.path().join("base");
    let labels = extract_sample_labels(&base);
    let run = base.join("run");
    let t = ok(vrb_host()
        .args([
            "train", "--config", "tiny", "--epochs", "1", "--batch", "2", "--json", "--data",
        ])
        .arg(&labels)
        .arg("--out")
        .arg(&run)
        .output()
        .unwrap());
    let m: serde_json::Value = serde_json::from_slice(&t.stdout).unwrap();
    assert_eq!(m["epoch"], 1);
    assert!(m["samples_per_s"].as_f64().unwrap() > 0.0);
    let blob = base.join("model.vrbq");
    let q = ok(vrb_host()
        .args(["quantize", "--json", "--run"])
        .arg(&run)
        .arg("--calib")
        .arg(&labels)
        .arg("--out")
        .arg(&blob)
        .output()
        .unwrap());
    let p: serde_json::Value = serde_json::from_slice(&q.stdout).unwrap();
    for key in [
        "contact_px_int8_vs_f32",
        "waypoint_px_int8_vs_f32",
        "contact_px_heldout_f32",
        "contact_px_heldout_int8",
    ] {
        assert!(p[key].as_f64().is_some(), "missing {key} in {p}");
    }
    assert!(std::fs::metadata(&blob).unwrap().len() > 100_000);
    assert!(run.join("loss.png").is_file());
    // Export, then run both the f32 file and the int8 blob on a frame.
    let st = base.join("model.safetensors");
    ok(vrb_host()
        .args(["export", "--run"])
        .arg(&run)
        .arg("--out")
        .arg(&st)
        .output()
        .unwrap());
    let frame = fixture_frame();
    let mut preds = Vec::new();
    for model in [&st, &blob] {
        let overlay = base.join("overlay.png");
        let o = ok(vrb_host()
            .args(["infer", "--json", "--box", "100,20,150,150", "--model"])
            .arg(model)
            .arg("--image")
            .arg(&frame)
            .arg("--overlay")
            .arg(&overlay)
            .output()
            .unwrap());
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["image_size"], serde_json::json!([456, 256]), "{v}");
        for key in ["contacts", "waypoints"] {
            let pts = v[key].as_array().unwrap();
            assert_eq!(pts.len(), 5, "{v}");
            assert!(pts.iter().all(|p| p.as_array().unwrap().len() == 2));
        }
        let img = image::open(&overlay).unwrap();
        assert_eq!((img.width(), img.height()), (456, 256));
        preds.push(v);
    }
    // int8 and f32 agree within a few pixels.
    let (a, b) = (&preds[0]["contacts"], &preds[1]["contacts"]);
    for k in 0..5 {
        for c in 0..2 {
            let d = a[k][c].as_f64().unwrap() - b[k][c].as_f64().unwrap();
            assert!(d.abs() < 4.0, "f32 {a} vs int8 {b}");
        }
    }
    // Resuming a finished run with another configuration names both.
    let bad = vrb_host()
        .args(["train", "--config", "paper", "--resume", "--data"])
        .arg(&labels)
        .arg("--out")
        .arg(&run)
        .output()
        .unwrap();
    refused(&bad, &["tiny", "paper"]);
}

#[test]
fn the_committed_trained_model_loads_in_the_core() {
    let blob = std::fs::read(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../fixtures/models/tiny/model.vrbq"),
    )
    .unwrap();
    vrb_core::model::Model::load(&blob).expect("the committed model loads");
}

fn fixture_frame() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(
        "../../fixtures/human-videos/EPIC-KITCHENS/P01/rgb_frames/P01_01/frame_0000000001.jpg",
    )
}

#[test]
fn infer_names_bad_input() {
    let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fixtures/models/tiny/model.vrbq");
    let frame = fixture_frame();
    let not_image = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml");
    let cases: Vec<(Vec<std::ffi::OsString>, &str)> = vec![
        (
            vec!["--image".into(), not_image.clone().into()],
            "Cargo.toml",
        ),
        (
            vec!["--image".into(), "/nonexistent.png".into()],
            "/nonexistent.png",
        ),
        (
            vec![
                "--image".into(),
                frame.clone().into(),
                "--box".into(),
                "400,0,100,100".into(),
            ],
            "leaves the 456x256 image",
        ),
        (
            vec![
                "--image".into(),
                frame.clone().into(),
                "--box".into(),
                "1,2,3".into(),
            ],
            "--box `1,2,3`",
        ),
    ];
    for (args, want) in cases {
        let o = vrb_host()
            .arg("infer")
            .arg("--model")
            .arg(&model)
            .args(&args)
            .output()
            .unwrap();
        refused(&o, &[want]);
    }
    let o = vrb_host()
        .args(["infer", "--model"])
        .arg(&not_image)
        .arg("--image")
        .arg(&frame)
        .output()
        .unwrap();
    refused(&o, &["expected a .vrbq, .safetensors or .pth(.tar)"]);
}

#[test]
fn infer_runs_the_released_network_from_its_pytorch_checkpoint() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/official");
    let tmp = tempfile::tempdir().unwrap();
    let overlay = tmp.path().join("o.png");
    let o = ok(vrb_host()
        .args(["infer", "--json", "--model"])
        .arg(dir.join("model.pth.tar"))
        .arg("--image")
        .arg(fixture_frame())
        .arg("--overlay")
        .arg(&overlay)
        .output()
        .unwrap());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["contacts"].as_array().unwrap().len(), 5, "{v}");
    assert_eq!(v["waypoints"].as_array().unwrap().len(), 5, "{v}");
    assert_eq!(v["image_size"], serde_json::json!([456, 256]));
    assert_eq!(v["engine"], "f32-official");
    assert!(image::open(&overlay).is_ok());

    // Exported to SafeTensors, it gives the same answer.
    let st = tmp.path().join("official.safetensors");
    ok(vrb_host()
        .args(["export", "--checkpoint"])
        .arg(dir.join("model.pth.tar"))
        .arg("--out")
        .arg(&st)
        .output()
        .unwrap());
    let o = ok(vrb_host()
        .args(["infer", "--json", "--model"])
        .arg(&st)
        .arg("--image")
        .arg(fixture_frame())
        .output()
        .unwrap());
    let w: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(w["contacts"], v["contacts"]);

    // Quantized on its images, the blob runs in the core.
    let blob = tmp.path().join("official.vrbq");
    let o = ok(vrb_host()
        .args(["quantize", "--json", "--checkpoint"])
        .arg(dir.join("model.pth.tar"))
        .arg("--calib")
        .arg(dir.join("images"))
        .arg("--out")
        .arg(&blob)
        .output()
        .unwrap());
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(r["images"], 3, "{r}");
    assert!(r["contact_px_int8_vs_f32"].as_f64().unwrap() >= 0.0, "{r}");
    let o = ok(vrb_host()
        .args(["infer", "--json", "--model"])
        .arg(&blob)
        .arg("--image")
        .arg(dir.join("images/0.png"))
        .output()
        .unwrap());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["engine"], "int8");
    assert_eq!(v["contacts"].as_array().unwrap().len(), 5, "{v}");
}

#[test]
fn infer_on_two_threads_gives_the_same_answer_and_f32_refuses_threads() {
    let run = |model: &std::path::Path, threads: &str| {
        vrb_host()
            .args(["infer", "--json", "--threads", threads, "--model"])
            .arg(model)
            .arg("--image")
            .arg(fixture_frame())
            .output()
            .unwrap()
    };
    let one = ok(run(&tiny_model(), "1")).stdout;
    let two = ok(run(&tiny_model(), "2")).stdout;
    assert_eq!(String::from_utf8_lossy(&one), String::from_utf8_lossy(&two));
    let zero = run(&tiny_model(), "0");
    assert!(String::from_utf8_lossy(&zero.stderr).contains("--threads `0`"));
    let f32 = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fixtures/official/model.pth.tar");
    let o = run(&f32, "2");
    refused(&o, &["only the int8 engine"]);
}

fn tiny_model() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/models/tiny/model.vrbq")
}

#[test]
fn run_in_the_simulator_plans_executes_and_reports() {
    let o = ok(vrb_host()
        .args(["run", "--task", "kettle", "--json", "--model"])
        .arg(tiny_model())
        .output()
        .unwrap());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["link"], "sim");
    let a = &v["attempts"][0];
    // It planned and ran: an error may only come from the execution (a
    // safe stop names its faults), never from planning.
    if let Some(e) = a.get("error").and_then(|e| e.as_str()) {
        assert!(e.starts_with("execution: ") && e.contains("faults"), "{a}");
    }
    let steps = a["plan"]["steps"].as_array().unwrap();
    assert_eq!(steps[0]["kind"], "PreGrasp");
    assert!(a["task_distance_after"].as_f64().is_some(), "{a}");
    assert!(a["success"].is_boolean());
    assert_eq!(a["contacts"].as_array().unwrap().len(), 5);
}

/// What `run` sees in the simulator, saved in `dir`: the light through the
/// left rig camera, the arm at its observation posture (drawn, out of
/// view); the rgb, depth and calibration files and the object's box.
fn render_light(dir: &std::path::Path) -> ((PathBuf, PathBuf, PathBuf), [u32; 4]) {
    let (rgb, depth, calib) = (
        dir.join("rgb.png"),
        dir.join("depth.png"),
        dir.join("calib.json"),
    );
    let o = ok(vrb_host()
        .args([
            "sim", "render", "--task", "light", "--camera", "left", "--json", "--out",
        ])
        .arg(&rgb)
        .arg("--depth")
        .arg(&depth)
        .arg("--calib")
        .arg(&calib)
        .output()
        .unwrap());
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let b = &r["object_box"];
    let side = |i: usize| b[i].as_u64().unwrap() as u32;
    ((rgb, depth, calib), [side(0), side(1), side(2), side(3)])
}

/// The nearest-rank quantile `q` (0.5: the upper median) of every crop's
/// first-to-last waypoint over its side.
fn label_travel(labels: &std::path::Path, q: f64) -> f64 {
    let text = std::fs::read_to_string(labels.join("labels.jsonl")).unwrap();
    let mut t = Vec::new();
    for line in text.lines() {
        let s: serde_json::Value = serde_json::from_str(line).unwrap();
        for c in s["crops"].as_array().unwrap() {
            let w = c["waypoints"].as_array().unwrap();
            let p = |i: usize, k: usize| w[i][k].as_f64().unwrap();
            let d = (p(4, 0) - p(0, 0)).hypot(p(4, 1) - p(0, 1));
            t.push(d / c["size"].as_f64().unwrap());
        }
    }
    t.sort_by(f64::total_cmp);
    t[((t.len() - 1) as f64 * q + 0.5) as usize]
}

#[test]
fn run_sets_the_trajectory_to_the_labels_travel_in_metres_at_the_objects_depth() {
    let base = tempfile::tempdir().unwrap();
    let labels = extract_sample_labels(base.path());
    let travel = label_travel(&labels, 0.5);
    // The committed model's labels, whose travels spread (the sample's do not).
    let shipped =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/models/tiny");
    let upper = label_travel(&shipped, 0.75);
    let ((rgb, depth, calib), b) = render_light(base.path());
    // The object's depth: the upper median of valid depth over the box's central half.
    let c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&calib).unwrap()).unwrap();
    let unit = c["depth_unit_m"].as_f64().unwrap();
    let fx = c["intrinsics"]["fx"].as_f64().unwrap();
    let d = image::open(&depth).unwrap().into_luma16();
    let (x0, y0) = (b[0] + b[2] / 4, b[1] + b[3] / 4);
    let mut z: Vec<f64> = (y0..y0 + b[3] / 2)
        .flat_map(|y| (x0..x0 + b[2] / 2).map(move |x| (x, y)))
        .map(|(x, y)| d.get_pixel(x, y).0[0] as f64 * unit)
        .filter(|z| *z > 0.0)
        .collect();
    z.sort_by(f64::total_cmp);
    let want = travel * 0.575 * fx / z[z.len() / 2];
    let task_box = b.map(|v| v.to_string()).join(",");
    let files = (rgb.as_path(), depth.as_path(), calib.as_path());
    let waypoints_px = |extra: &[&str]| {
        let mut args = vec!["--dry-run", "--json", "--box", task_box.as_str()];
        args.extend(extra);
        let o = ok(run_on_files(files, &args));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let w = v["waypoints"].as_array().unwrap().clone();
        let p = |i: usize, k: usize| w[i][k].as_f64().unwrap();
        (p(4, 0) - p(0, 0)).hypot(p(4, 1) - p(0, 1))
    };
    let labels_arg = labels.to_str().unwrap();
    let set = waypoints_px(&["--travel-from", labels_arg]);
    assert!((set - want).abs() < 1e-2, "{set} px vs {want} px");
    let shipped_arg = shipped.to_str().unwrap();
    let longer = waypoints_px(&["--travel-from", shipped_arg, "--travel-quantile", "0.75"]);
    let want_longer = want * upper / travel;
    assert!(want_longer > want * 1.1, "{want_longer} vs {want}");
    assert!(
        (longer - want_longer).abs() < 1e-2,
        "{longer} px vs {want_longer} px"
    );
    let predicted = waypoints_px(&[]);
    assert!((predicted - want).abs() > 0.1, "{predicted} {want}");
    let o = run_on_files(files, &["--dry-run", "--travel-from", "/nowhere"]);
    refused(&o, &["--travel-from", "/nowhere/labels.jsonl"]);
    let bad = [
        "--dry-run",
        "--travel-from",
        labels_arg,
        "--travel-quantile",
        "1.5",
    ];
    refused(
        &run_on_files(files, &bad),
        &["travel quantile 1.5", "(0, 1]"],
    );
}

/// `vrb-host run` on a saved image, depth and calibration, then `extra`.
fn run_on_files(
    files: (&std::path::Path, &std::path::Path, &std::path::Path),
    extra: &[&str],
) -> std::process::Output {
    let (rgb, depth, calib) = files;
    vrb_host()
        .arg("run")
        .args(extra)
        .arg("--model")
        .arg(tiny_model())
        .arg("--image")
        .arg(rgb)
        .arg("--depth")
        .arg(depth)
        .arg("--camera")
        .arg(calib)
        .output()
        .unwrap()
}

#[test]
fn run_plans_from_a_saved_image_depth_and_calibration() {
    let dir_guard = tempfile::tempdir().unwrap();
    let ((rgb, depth, calib), b) = render_light(dir_guard.path());
    let task_box = b.map(|v| v.to_string()).join(",");
    let c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&calib).unwrap()).unwrap();
    assert_eq!(c["version"], 1);
    assert_eq!(c["depth_unit_m"], 0.001);
    // `lift`: the same affordance in 3D, camera frame then base frame.
    let lifted = |frame: &str| -> serde_json::Value {
        let o = ok(vrb_host()
            .args([
                "lift", "--json", "--frame", frame, "--box", &task_box, "--model",
            ])
            .arg(tiny_model())
            .arg("--image")
            .arg(&rgb)
            .arg("--depth")
            .arg(&depth)
            .arg("--camera")
            .arg(&calib)
            .output()
            .unwrap());
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let cam = lifted("camera");
    let base = lifted("base");
    assert_eq!(
        cam["lifted"]["waypoints_m"].as_array().unwrap().len(),
        5,
        "{cam}"
    );
    let mut seen = 0;
    for (c, b) in cam["lifted"]["contacts"]
        .as_array()
        .unwrap()
        .iter()
        .zip(base["lifted"]["contacts"].as_array().unwrap())
    {
        let (Some(pc), Some(pb)) = (c["position_m"].as_array(), b["position_m"].as_array()) else {
            continue;
        };
        // In the camera frame z is the depth read; the base frame moves the point.
        assert!(
            (pc[2].as_f64().unwrap() - c["depth_m"].as_f64().unwrap()).abs() < 1e-6,
            "{c}"
        );
        assert_ne!(pc, pb);
        seen += 1;
    }
    assert!(seen > 0, "no contact had depth: {cam}");
    let files = (rgb.as_path(), depth.as_path(), calib.as_path());
    for robot in ["panda", "stretch"] {
        let o = run_on_files(
            files,
            &["--dry-run", "--json", "--robot", robot, "--box", &task_box],
        );
        // A plan, or a refusal that names the step: both are answers; a crash is not.
        let err = String::from_utf8_lossy(&o.stderr);
        if o.status.success() {
            let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
            assert!(!v["plan"]["steps"].as_array().unwrap().is_empty(), "{v}");
        } else {
            assert!(
                err.contains("step") || err.contains("no contact"),
                "{robot}: {err}"
            );
        }
    }
    // Executed over the serial link on the firmware under QEMU (its built-in
    // simulated Panda): the same image, planned from the arm's pose, run.
    let elf = vrb_robot::firmware::firmware_bin("vrb-firmware");
    assert!(elf.is_file(), "{} missing: run `make test`", elf.display());
    let qemu = vrb_robot::firmware::QemuServer::spawn(&elf).unwrap();
    let link = format!("serial:tcp:{}", qemu.addr);
    let o = ok(run_on_files(
        files,
        &["--json", "--link", &link, "--box", &task_box],
    ));
    drop(qemu);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        v["link"].as_str().unwrap().starts_with("serial:tcp:"),
        "{v}"
    );
    let x = &v["execution"];
    assert!(x["error"].is_null(), "{v}");
    let steps = v["plan"]["steps"].as_array().unwrap().len();
    assert_eq!(x["steps_done"].as_u64().unwrap() as usize, steps, "{v}");
    for e in x["tracking_error_m"].as_array().unwrap() {
        assert!(e.as_f64().unwrap() < 0.05, "{v}");
    }
    // A serial device that is not there is named.
    let o = run_on_files(files, &["--link", "serial:/dev/vrb-no-such-port"]);
    refused(&o, &["/dev/vrb-no-such-port"]);
    // A CAN interface that is not there is named (this machine has no CAN sockets).
    let o = run_on_files(files, &["--link", "can:vrbcan9"]);
    refused(&o, &["vrbcan9"]);
    // A calibration with a bad field is named.
    let text = std::fs::read_to_string(&calib)
        .unwrap()
        .replace("\"fx\": ", "\"fx\": -");
    std::fs::write(&calib, text).unwrap();
    let o = run_on_files(files, &["--dry-run"]);
    refused(&o, &["intrinsics.fx", "calib.json"]);
}

#[test]
fn bench_link_json_has_the_documented_keys() {
    let elf = vrb_robot::firmware::firmware_bin("vrb-firmware");
    assert!(elf.is_file(), "{} missing: run `make test`", elf.display());
    let o = ok(vrb_host()
        .args([
            "bench",
            "link",
            "--json",
            "--requests",
            "20",
            "--seconds",
            "0.5",
            "--elf",
        ])
        .arg(&elf)
        .output()
        .unwrap());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for k in [
        "uart_roundtrip_ms",
        "state_rate_hz",
        "can_frames_per_s",
        "plan_ms",
    ] {
        let x = v[k].as_f64().unwrap_or(f64::NAN);
        assert!(x.is_finite() && x > 0.0, "{k}: {v}");
    }
}

#[test]
fn bench_sim_prints_the_table_with_counts_and_intervals() {
    let dir_guard = tempfile::tempdir().unwrap();
    let dir = dir_guard.path().join("dir");
    let o = ok(vrb_host()
        .args([
            "bench",
            "sim",
            "--tasks",
            "light",
            "--priors",
            "vrb,random",
            "--episodes",
            "2",
            "--k",
            "1",
            "--scene",
            "default",
            "--json",
            "--model",
        ])
        .arg(tiny_model())
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["episodes"], 2);
    for p in ["vrb", "random"] {
        let r = v["table"][p]["light"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&r), "{v}");
        let c = &v["cells"][p]["light"]["rate"];
        assert!(
            c["low"].as_f64().unwrap() <= r && r <= c["high"].as_f64().unwrap(),
            "{v}"
        );
        assert_eq!(c["n"], 1);
        // The headline: single shot over the collected episodes, with how they ended.
        let cell = &v["cells"][p]["light"];
        assert_eq!(cell["single_shot"]["n"], 2, "{v}");
        let m = &cell["failure_modes"];
        let total: u64 = ["fail", "partial", "success"]
            .iter()
            .map(|k| m[k]["successes"].as_u64().unwrap())
            .sum();
        assert_eq!(total, 2, "{v}");
        assert_eq!(m["success"]["successes"], cell["single_shot"]["successes"]);
        // Each proposed trajectory is scored against the way the goal moves the handle.
        assert_eq!(cell["toward_goal"]["n"], 2, "{v}");
        // The re-run beside its collected episode: what ranking and repeating each gave.
        let re = &cell["reruns"];
        assert_eq!(re["ranked_successes"]["n"], 1, "{v}");
        let e = &re["episodes"][0];
        assert_eq!(e["success"].as_bool().unwrap(), c["successes"] == 1, "{v}");
        let collected = e["collected"].as_bool().unwrap();
        assert_eq!(
            re["ranked_successes"]["successes"],
            u64::from(collected),
            "{v}"
        );
        assert_eq!(re["of_successes"]["n"], u64::from(collected), "{v}");
    }
    assert_eq!(v["grasps"], "all");
    // k-NN ranks what each episode changed where the goal asks for change
    // unless told otherwise.
    assert!(
        v["features"]
            .as_str()
            .unwrap()
            .starts_with("each episode's change where the goal differs"),
        "{v}"
    );
    assert_eq!(v["crop"], "box");
    // The collected episodes' distances to the goal, drawn per task.
    assert!(dir.join("distance-knn-all-box-light.png").is_file(), "{v}");
    // And the goal image they were ranked against, as the rig camera saw it.
    let goal = dir.join("goal-default-light.png");
    assert_eq!(v["goals"][0].as_str(), goal.to_str(), "{v}");
    assert_eq!(image::open(&goal).unwrap().width(), 640);
    // The collections stay and are reused: a second run collects nothing new.
    let lines =
        std::fs::read_to_string(dir.join("collect-all-box-vrb-light/episodes.jsonl")).unwrap();
    assert_eq!(lines.lines().count(), 2);
    // Bad input is named.
    let o = vrb_host()
        .args(["bench", "sim", "--priors", "hap"])
        .output()
        .unwrap();
    refused(&o, &["hap"]);
    let o = vrb_host()
        .args(["bench", "sim", "--features", "vrb", "--model"])
        .arg(tiny_model())
        .output()
        .unwrap();
    refused(&o, &["safetensors"]);
    let o = vrb_host()
        .args(["bench", "sim", "--paradigm", "ppo"])
        .output()
        .unwrap();
    refused(&o, &["ppo"]);
    let o = vrb_host()
        .args(["bench", "sim", "--grasps", "some"])
        .output()
        .unwrap();
    refused(&o, &["some", "paper, facing, all"]);
}

#[test]
fn learn_explore_and_dqn_run_report_and_draw_their_curves() {
    let dir_guard = tempfile::tempdir().unwrap();
    let dir = dir_guard.path().join("dir");
    let common = |cmd: &str, out: &std::path::Path| {
        let mut c = vrb_host();
        c.args([
            "learn", cmd, "--task", "light", "--scene", "default", "--json",
        ])
        .arg("--model")
        .arg(tiny_model())
        .arg("--out")
        .arg(out);
        c
    };
    let o = ok(common("explore", &dir.join("b"))
        .args(["--n0", "2", "--ns", "1", "--iterations", "1", "--k", "1"])
        .output()
        .unwrap());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["episodes"], 3, "{v}");
    assert_eq!(v["iterations"].as_array().unwrap().len(), 2, "{v}");
    assert!(dir.join("b/curve.png").is_file());
    let o = ok(common("dqn", &dir.join("d"))
        .args(["--queries", "30", "--episodes", "2"])
        .output()
        .unwrap());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (v["episodes"].clone(), v["actions"].clone()),
        (2.into(), 16.into()),
        "{v}"
    );
    assert_eq!(v["q_values"].as_array().unwrap().len(), 16);
    assert!(dir.join("d/curve.png").is_file() && dir.join("d/space.json").is_file());
    // Bad settings are named.
    let o = common("explore", &dir.join("x"))
        .args(["--p", "2"])
        .output()
        .unwrap();
    refused(&o, &["--p 2"]);
}

#[test]
fn bench_affordance_scores_each_prior_on_the_scene_and_crop_asked_for() {
    for crop in ["box", "metric"] {
        let o = ok(vrb_host()
            .args([
                "bench",
                "affordance",
                "--tasks",
                "light",
                "--priors",
                "vrb,random",
            ])
            .args([
                "--trials", "2", "--scene", "default", "--crop", crop, "--json", "--model",
            ])
            .arg(tiny_model())
            .output()
            .unwrap());
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let reports = v["reports"].as_array().unwrap();
        assert_eq!(reports.len(), 2, "{v}");
        for r in reports {
            assert_eq!(
                (r["scene"].as_str(), r["crop"].as_str()),
                (Some("default"), Some(crop))
            );
            let t = &r["tasks"][0];
            assert_eq!(t["contacts"], 5 * t["in_view"].as_u64().unwrap(), "{t}");
            assert!(t["hits"].as_u64() <= t["contacts"].as_u64(), "{t}");
        }
    }
    let bad = vrb_host()
        .args([
            "bench",
            "affordance",
            "--priors",
            "random",
            "--crop",
            "tight",
        ])
        .output()
        .unwrap();
    refused(&bad, &["tight", "box", "metric"]);
}
