//! The synthetic human videos: EPIC layout, detections readable by Python's
//! own pickle and protobuf, ground truth consistent with the frames, resume.

use std::path::{Path, PathBuf};
use std::process::Command;

use vrb_epic::detections::{Detections, HandState, read_pickle};
use vrb_epic::layout::VideoId;
use vrb_epic::truth::Outcome;
use vrb_video::{HumanVideoConfig, RunPaths, generate};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Whether a frame's detections put some hand in contact with something.
fn reports_contact(d: &Detections) -> bool {
    d.hands
        .iter()
        .any(|h| h.hand_state() != Some(HandState::NoContact))
}

#[test]
fn a_generated_run_is_epic_shaped_and_reads_back_in_python() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_path_buf();
    // Two clips at a low frame rate keep the test short; the layout is the
    // same. Both touch their part (clips without contact: the next test).
    let cfg = HumanVideoConfig {
        clips: 2,
        seed: 5,
        fps: 12.0,
        no_contact: 0.0,
        ..Default::default()
    };
    let mut seen = 0;
    let s = generate(&out, &cfg, &mut |p| seen = p.done).unwrap();
    assert_eq!((s.generated, seen), (2, 2));
    let paths = RunPaths { root: out.clone() };

    let rows = vrb_epic::annotations::read_csv(&paths.annotations()).unwrap();
    let truth = vrb_epic::truth::read_jsonl(&paths.truth()).unwrap();
    assert_eq!((rows.len(), truth.len()), (2, 2));
    for (row, t) in rows.iter().zip(&truth) {
        let v: VideoId = row.video_id.parse().unwrap();
        let n = t.camera_poses.len() as u32;
        assert_eq!(row.stop_frame, n);
        // Every frame exists, 1-indexed, 456 x 256 JPEG; nothing past the end.
        for f in [1, n] {
            let img = image::open(v.frame_path(&paths.frames_root(), f)).unwrap();
            assert_eq!((img.width(), img.height()), (456, 256));
        }
        assert!(!v.frame_path(&paths.frames_root(), n + 1).exists());
        let dets = read_pickle(&v.detections_path(&paths.detections_root())).unwrap();
        assert_eq!(dets.len() as u32, n);
        // After contact the (noisy) detector mostly reports a hand in contact.
        assert_eq!(t.outcome, Outcome::Contact);
        let contact_frame = t.contact_frame.unwrap();
        let after = &dets[contact_frame as usize - 1..];
        let in_contact = after.iter().filter(|d| reports_contact(d)).count();
        assert!(
            in_contact * 10 >= after.len() * 7,
            "{in_contact} of {} frames",
            after.len()
        );
        // Before a human-free frame there is one with no real hand in view.
        if let Some(hf) = t.human_free_frame {
            assert!(hf < contact_frame);
            assert_eq!(t.reference_frame, hf);
        }
        assert_eq!(t.contact_points.len(), 5);
        assert!(
            !t.contact_region.is_empty(),
            "{}: no hand pixels in the object box",
            t.narration_id
        );
        assert!(
            t.hand_trajectory.iter().filter(|p| p.is_some()).count() * 2 >= t.hand_trajectory.len()
        );
        assert!(t.contact_points.iter().flatten().all(|x| x.is_finite()));
        assert_eq!(t.homographies_to_reference.len() as u32, n);
        let h = t.homographies_to_reference[t.reference_frame as usize - 1];
        for (i, x) in h.iter().enumerate() {
            let id = if i % 4 == 0 { 1.0 } else { 0.0 };
            assert!(
                (x - id).abs() < 1e-9,
                "the reference frame's homography is not the identity: {h:?}"
            );
        }
    }

    // Python's pickle and protobuf read exactly what Rust wrote.
    let py = Command::new("python3")
        .arg(repo().join("scripts/check_epic.py"))
        .arg(paths.detections_root())
        .output()
        .expect("python3 (installed by make setup)");
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let parsed: serde_json::Value = serde_json::from_slice(&py.stdout).unwrap();
    for row in &rows {
        let v: VideoId = row.video_id.parse().unwrap();
        let dets = read_pickle(&v.detections_path(&paths.detections_root())).unwrap();
        let frames = parsed[row.video_id.as_str()].as_array().unwrap();
        assert_eq!(frames.len(), dets.len());
        for (d, p) in dets.iter().zip(frames) {
            assert_eq!(p["video_id"], d.video_id.as_str());
            assert_eq!(p["frame_number"], d.frame_number);
            let hands = p["hands"].as_array().unwrap();
            assert_eq!(hands.len(), d.hands.len());
            for (h, ph) in d.hands.iter().zip(hands) {
                let b = h.bbox.unwrap();
                let pb: Vec<f64> = ph["bbox"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect();
                for (a, c) in [b.left, b.top, b.right, b.bottom].iter().zip(&pb) {
                    // Both are the stored f32 (JSON parsing may be 1 ulp off in f64).
                    assert_eq!(*a, *c as f32);
                }
                assert_eq!(ph["state"], h.state);
                assert_eq!(ph["side"], h.side);
                assert_eq!(ph["score"].as_f64().unwrap() as f32, h.score);
            }
            assert_eq!(p["objects"].as_array().unwrap().len(), d.objects.len());
        }
    }

    // A rerun finds both videos finished and generates nothing.
    let again = generate(&out, &cfg, &mut |_| {}).unwrap();
    assert_eq!(again.generated, 0);
    assert_eq!(vrb_epic::truth::read_jsonl(&paths.truth()).unwrap(), truth);
}

#[test]
fn clips_without_contact_say_so_in_truth_and_detections_and_extraction_drops_them() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("videos");
    let cfg = HumanVideoConfig {
        clips: 4,
        seed: 11,
        fps: 6.0,
        no_contact: 1.0,
        ..Default::default()
    };
    let s = generate(&out, &cfg, &mut |_| {}).unwrap();
    let paths = RunPaths { root: out.clone() };
    let truth = vrb_epic::truth::read_jsonl(&paths.truth()).unwrap();
    assert_eq!(truth.len(), 4);
    assert_eq!(s.outcomes.get("contact"), None, "{:?}", s.outcomes);
    let (mut frames, mut contact_reports) = (0, 0);
    for t in &truth {
        assert!(matches!(t.outcome, Outcome::Idle | Outcome::Missed));
        assert_eq!(t.contact_frame, None);
        assert!(t.contact_points.is_empty() && t.contact_region.is_empty());
        assert!(t.contact_points_world.is_empty() && t.hand_trajectory.is_empty());
        let v: VideoId = t.video_id.parse().unwrap();
        let dets = read_pickle(&v.detections_path(&paths.detections_root())).unwrap();
        frames += dets.len();
        contact_reports += dets.iter().filter(|d| reports_contact(d)).count();
    }
    // The detector's false contacts are noise: a small share of the frames.
    assert!(
        contact_reports * 5 < frames,
        "{contact_reports} of {frames} frames report a contact"
    );
    let labels = dir.path().join("labels");
    let mut ecfg = vrb_extract::pipeline::Config::new(
        paths.frames_root(),
        paths.detections_root(),
        paths.annotations(),
        labels.clone(),
    );
    ecfg.workers = 2;
    let e = vrb_extract::pipeline::run(&ecfg, &|_| {}).unwrap();
    assert_eq!((e.segments, e.videos_failed), (4, 0));
    let score = vrb_extract::score::score(&labels, &paths.truth()).unwrap();
    assert_eq!((score.segments, score.no_contact_segments), (0, 4));
    assert_eq!(score.no_contact_kept as u64, e.kept);
    // Most segments without contact give no sample (each one kept is a wrong label).
    assert!(e.kept <= 1, "{e:?}");
}

#[test]
fn the_same_seed_gives_the_same_video() {
    let (da, db) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (a, b) = (da.path(), db.path());
    let cfg = HumanVideoConfig {
        clips: 1,
        seed: 9,
        fps: 5.0,
        ..Default::default()
    };
    generate(a, &cfg, &mut |_| {}).unwrap();
    generate(b, &cfg, &mut |_| {}).unwrap();
    let v = VideoId::new(1, 1);
    let fa = std::fs::read(v.frame_path(&a.join("EPIC-KITCHENS"), 3)).unwrap();
    let fb = std::fs::read(v.frame_path(&b.join("EPIC-KITCHENS"), 3)).unwrap();
    assert_eq!(fa, fb);
    assert_eq!(
        std::fs::read(v.detections_path(&a.join("hand-objects"))).unwrap(),
        std::fs::read(v.detections_path(&b.join("hand-objects"))).unwrap()
    );
}

/// The hand's image motion after contact, first to last sighting.
fn hand_motion(t: &vrb_epic::truth::SegmentTruth) -> [f64; 2] {
    let seen: Vec<[f64; 2]> = t.hand_trajectory.iter().flatten().copied().collect();
    let (a, b) = (seen[0], seen[seen.len() - 1]);
    [b[0] - a[0], b[1] - a[1]]
}

#[test]
fn a_reversed_clip_runs_the_same_motion_backwards_under_the_reverse_verb() {
    let run = |reverse: f64| {
        let dir = tempfile::tempdir().unwrap();
        let cfg = HumanVideoConfig {
            clips: 1,
            seed: 9,
            fps: 6.0,
            no_contact: 0.0,
            reverse,
            ..Default::default()
        };
        let s = generate(dir.path(), &cfg, &mut |_| {}).unwrap();
        let paths = RunPaths {
            root: dir.path().to_path_buf(),
        };
        let row = vrb_epic::annotations::read_csv(&paths.annotations()).unwrap()[0].clone();
        let truth = vrb_epic::truth::read_jsonl(&paths.truth()).unwrap()[0].clone();
        (s.assets.clips[0].clone(), row, truth)
    };
    let (fwd, rev) = (run(0.0), run(1.0));
    // The same clip and target; only the direction differs.
    assert_eq!(fwd.0.target, rev.0.target);
    assert!(!fwd.0.reversed && rev.0.reversed, "{:?}", rev.0);
    assert_eq!(
        (fwd.1.verb.as_str(), rev.1.verb.as_str()),
        ("open", "close")
    );
    assert_eq!(fwd.1.noun, rev.1.noun);
    let (a, b) = (hand_motion(&fwd.2), hand_motion(&rev.2));
    let cos = (a[0] * b[0] + a[1] * b[1]) / (a[0].hypot(a[1]) * b[0].hypot(b[1]));
    assert!(cos < -0.5, "forward {a:?}, reversed {b:?}");
}
