//! The committed sample (`fixtures/human-videos`, made by `vrb-host fixtures
//! human-videos --clips 2 --seed 6 --fps 8 --quality 60 --no-contact 0`)
//! reads back whole.

use std::path::{Path, PathBuf};

use vrb_epic::detections::read_pickle;
use vrb_epic::layout::VideoId;

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/human-videos")
}

#[test]
fn the_committed_sample_is_consistent() {
    let root = sample();
    let rows =
        vrb_epic::annotations::read_csv(&root.join("annotations/EPIC_100_train.csv")).unwrap();
    let truth = vrb_epic::truth::read_jsonl(&root.join("ground_truth.jsonl")).unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(truth.len(), rows.len());
    // One clip has a hand-free frame before contact, one starts with the hand in view.
    assert!(truth.iter().any(|t| t.human_free_frame.is_some()));
    assert!(truth.iter().any(|t| t.human_free_frame.is_none()));
    for (row, t) in rows.iter().zip(&truth) {
        assert_eq!(row.narration_id, t.narration_id);
        let v: VideoId = row.video_id.parse().unwrap();
        let dets = read_pickle(&v.detections_path(&root.join("hand-objects"))).unwrap();
        assert_eq!(dets.len() as u32, row.stop_frame);
        for f in 1..=row.stop_frame {
            assert!(
                v.frame_path(&root.join("EPIC-KITCHENS"), f).is_file(),
                "frame {f} of {v}"
            );
        }
        let c = t.contact_frame.expect("both sample clips touch their part");
        assert!(c > row.start_frame && c <= row.stop_frame);
        assert!(dets.iter().all(|d| d.video_id == row.video_id));
    }
}
