//! The extraction end to end on the committed synthetic sample
//! (`fixtures/human-videos`: 2 clips, 8 fps), and on damaged copies of it.

use std::path::{Path, PathBuf};

use vrb_extract::pipeline::{Config, merge, run};
use vrb_extract::{Labels, Shard};

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/human-videos")
}

/// A fresh folder `name` (not yet created) inside a temporary directory
/// that is removed when the guard drops.
fn tmp(name: &str) -> (tempfile::TempDir, PathBuf) {
    let guard = tempfile::tempdir().unwrap();
    let d = guard.path().join(name);
    (guard, d)
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), dst).unwrap();
        }
    }
}

fn config(root: &Path, out: &Path) -> Config {
    let mut c = Config::new(
        root.join("EPIC-KITCHENS"),
        root.join("hand-objects"),
        root.join("annotations/EPIC_100_train.csv"),
        out.to_path_buf(),
    );
    c.workers = 2;
    c
}

#[test]
fn extracts_the_committed_sample_and_resumes() {
    let (_out_guard, out) = tmp("sample");
    let s = run(&config(&sample(), &out), &|_| {}).unwrap();
    assert_eq!((s.videos, s.segments, s.videos_failed), (2, 2, 0));
    assert!(s.kept >= 1, "{s:?}");
    let labels = Labels::read(&out).unwrap();
    assert_eq!(labels.samples.len() as u64, s.kept);
    for x in &labels.samples {
        assert!(x.frame < x.contact_frame);
        assert!(!x.crops.is_empty());
        for c in &x.crops {
            let img = image::open(labels.crop_path(c)).unwrap();
            assert_eq!((img.width(), img.height()), (150, 150));
            assert!(
                c.contacts
                    .iter()
                    .all(|p| p[0] >= 0.0 && p[1] >= 0.0 && p[0] < 150.0 && p[1] < 150.0)
            );
        }
        assert!(
            sample().join("EPIC-KITCHENS").join(&x.image).is_file(),
            "{}",
            x.image
        );
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["kept"], s.kept);
    // A rerun finds both videos finished: it decodes nothing.
    let again = run(&config(&sample(), &out), &|_| {}).unwrap();
    assert_eq!(again.kept, s.kept);
    assert_eq!(Labels::read(&out).unwrap().samples, labels.samples);
}

#[test]
fn shards_merge_into_the_whole() {
    let (_whole_guard, whole) = tmp("whole");
    run(&config(&sample(), &whole), &|_| {}).unwrap();
    let (_out_guard, out) = tmp("shards");
    for i in 0..2 {
        let mut c = config(&sample(), &out);
        c.shard = Shard { index: i, count: 2 };
        run(&c, &|_| {}).unwrap();
        assert!(
            out.join(format!("summary.shard-{i:02}-of-02.json"))
                .is_file()
        );
    }
    let m = merge(&out).unwrap();
    assert_eq!(m.videos, 2);
    let mut a = Labels::read(&whole).unwrap().samples;
    let mut b = Labels::read(&out).unwrap().samples;
    a.sort_by(|x, y| x.segment_id.cmp(&y.segment_id));
    b.sort_by(|x, y| x.segment_id.cmp(&y.segment_id));
    assert_eq!(a, b);
}

#[test]
fn bad_inputs_are_reported_with_their_file_and_the_rest_goes_on() {
    let (_root_guard, root) = tmp("bad-in");
    copy_dir(&sample(), &root);
    let (_out_guard, out) = tmp("bad-out");
    // A good first run, then damage: its output must survive.
    run(&config(&root, &out), &|_| {}).unwrap();
    let before = std::fs::read_to_string(out.join("videos/P01_01.jsonl")).unwrap();

    // P01_02: truncated pickle. P01_01 untouched but a new segment past its end.
    let pkl = root.join("hand-objects/P01/P01_02.pkl");
    let bytes = std::fs::read(&pkl).unwrap();
    std::fs::write(&pkl, &bytes[..bytes.len() / 2]).unwrap();
    let csv = root.join("annotations/EPIC_100_train.csv");
    let text = std::fs::read_to_string(&csv).unwrap();
    let first = text.lines().nth(1).unwrap().to_string();
    let fields: Vec<&str> = first.split(',').collect();
    let past = format!(
        "P01_01_9,P01,P01_01,{},{},{},{},{},{}",
        fields[3],
        fields[4],
        fields[5],
        fields[6],
        9999,
        fields[8..].join(",")
    );
    std::fs::write(&csv, format!("{text}{past}\n")).unwrap();
    let (_out2_guard, out2) = tmp("bad-out2");
    let s = run(&config(&root, &out2), &|_| {}).unwrap();
    let f2 = s
        .failures
        .iter()
        .find(|f| f.video_id == "P01_02")
        .expect("the truncated pickle is reported");
    assert!(
        f2.file.ends_with("P01_02.pkl") && f2.reason.contains("detections"),
        "{f2:?}"
    );
    let f1 = s
        .failures
        .iter()
        .find(|f| f.segment_id.as_deref() == Some("P01_01_9"))
        .expect("the row past the end is reported");
    assert_eq!(f1.reason, "past_video_end");
    assert!(f1.file.ends_with("EPIC_100_train.csv"));
    // The good segment of P01_01 still gives its sample.
    assert_eq!(
        std::fs::read_to_string(out2.join("videos/P01_01.jsonl")).unwrap(),
        before
    );
    // Fixing the pickle and rerunning retries that video (finished good ones are skipped).
    std::fs::write(&pkl, &bytes).unwrap();
    let s = run(&config(&root, &out2), &|_| {}).unwrap();
    assert!(
        s.failures.iter().all(|f| f.video_id != "P01_02"),
        "{:?}",
        s.failures
    );

    // A missing frame: the frame count disagrees with the detections.
    std::fs::remove_file(root.join("EPIC-KITCHENS/P01/rgb_frames/P01_01/frame_0000000003.jpg"))
        .unwrap();
    let (_out3_guard, out3) = tmp("bad-out3");
    let s = run(&config(&root, &out3), &|_| {}).unwrap();
    let f = s.failures.iter().find(|f| f.video_id == "P01_01").unwrap();
    assert!(f.reason.contains("frames but"), "{f:?}");
    // The first run's output was not touched by any of this.
    assert_eq!(
        std::fs::read_to_string(out.join("videos/P01_01.jsonl")).unwrap(),
        before
    );
}

#[test]
fn nan_and_inverted_boxes_drop_segments_without_panicking() {
    use vrb_epic::detections::{read_pickle, write_pickle};
    let (_root_guard, root) = tmp("nan-in");
    copy_dir(&sample(), &root);
    let pkl = root.join("hand-objects/P01/P01_01.pkl");
    let mut dets = read_pickle(&pkl).unwrap();
    for (i, d) in dets.iter_mut().enumerate() {
        for h in &mut d.hands {
            if let Some(b) = h.bbox.as_mut() {
                if i % 2 == 0 {
                    b.left = f32::NAN;
                } else {
                    std::mem::swap(&mut b.left, &mut b.right);
                }
            }
        }
    }
    write_pickle(&pkl, &dets).unwrap();
    let (_out_guard, out) = tmp("nan-out");
    let s = run(&config(&root, &out), &|_| {}).unwrap();
    assert_eq!(s.videos_failed, 0);
    assert!(
        s.dropped.get("no_contact").copied().unwrap_or(0) >= 1,
        "{s:?}"
    );
}

#[test]
fn a_predictor_scores_where_its_contacts_fall_against_the_true_region() {
    let (_out_guard, out) = tmp("scored");
    run(&config(&sample(), &out), &|_| {}).unwrap();
    let labels = Labels::read(&out).unwrap();
    let truth = sample().join("ground_truth.jsonl");
    let own: std::collections::HashMap<PathBuf, Vec<[f64; 2]>> = labels
        .samples
        .iter()
        .flat_map(|s| &s.crops)
        .map(|c| (labels.crop_path(c), c.contacts.clone()))
        .collect();
    // The labels' own contacts, given back as predictions, score as the labels do.
    let labelled = vrb_extract::score::score(&out, &truth).unwrap();
    let s =
        vrb_extract::score::score_predictions(&out, &truth, &mut |p| Ok(own[p].clone())).unwrap();
    assert_eq!(s.crops, own.len());
    assert_eq!(s.contacts, 5 * s.crops);
    assert!(
        (s.contact_px_median - labelled.contact_px_median).abs() < 1.0,
        "{s:?} {labelled:?}"
    );
    assert!(s.hit_rate > 0.5, "{s:?}");
    // Contacts far outside every crop's object hit nothing.
    let far =
        vrb_extract::score::score_predictions(&out, &truth, &mut |_| Ok(vec![[-400.0, -400.0]; 5]))
            .unwrap();
    assert_eq!(far.hits, 0);
    assert!(far.contact_px_median > 100.0);
}

#[test]
fn samples_from_a_segment_without_contact_score_as_false_contacts() {
    let (_out_guard, out) = tmp("false-contacts");
    run(&config(&sample(), &out), &|_| {}).unwrap();
    let labels = Labels::read(&out).unwrap();
    let first = labels.samples[0].segment_id.clone();
    let from_first = labels
        .samples
        .iter()
        .filter(|s| s.segment_id == first)
        .count();
    // The truth says the hand in that segment never touched the part.
    let mut truth = vrb_epic::truth::read_jsonl(&sample().join("ground_truth.jsonl")).unwrap();
    for t in truth.iter_mut().filter(|t| t.narration_id == first) {
        t.outcome = vrb_epic::truth::Outcome::Missed;
        t.contact_frame = None;
    }
    let path = out.join("relabelled_truth.jsonl");
    vrb_epic::truth::write_jsonl(&path, &truth).unwrap();
    let s = vrb_extract::score::score(&out, &path).unwrap();
    assert_eq!((s.segments, s.no_contact_segments), (1, 1));
    assert_eq!(s.no_contact_kept, from_first);
    assert_eq!(s.samples, labels.samples.len() - from_first);
}
