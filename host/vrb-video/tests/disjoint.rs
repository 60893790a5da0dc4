//! The human-video world and the evaluation kitchen share no asset file (by
//! content) and no task-object body, in every split; every metaworld object
//! the catalogue names loads.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use vrb_video::scene::{Scene, draw_layout};
use vrb_video::{RunAssets, Split, assets_dir};

fn scenes(split: Split, n: u64) -> RunAssets {
    let root = assets_dir();
    let mut run = RunAssets::default();
    for seed in 0..n {
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        let layout = draw_layout(&mut r, &root, split).unwrap();
        let scene = Scene::compile(layout, &root).unwrap();
        run.scenes.insert(seed as usize, scene.assets.clone());
    }
    run
}

#[test]
fn the_video_world_shares_no_file_or_body_with_the_kitchen() {
    for split in [Split::Train, Split::HeldOut] {
        let run = scenes(split, 12);
        let report =
            vrb_video::disjoint::check(&run, &assets_dir(), &vrb_sim::assets::assets_dir())
                .unwrap();
        assert!(report.disjoint(), "{report}");
        // The check covered LIBERO cabinets too.
        assert!(
            run.scenes
                .values()
                .any(|s| s.objects.iter().any(|o| o.starts_with("libero:"))),
            "{split:?}: no LIBERO cabinet in 12 scenes"
        );
        assert!(
            report.files > 20 && report.kitchen_files > 50 && report.kitchen_bodies >= 5,
            "{report}"
        );
    }
}

#[test]
fn the_check_catches_a_kitchen_file_and_a_kitchen_body() {
    let mut run = scenes(Split::Train, 1);
    let s = run.scenes.get_mut(&0).unwrap();
    // metaworld ships the kitchen's own metal texture under the same name:
    // the scenes swap it; a scene that loaded it must be caught.
    s.files.push("metaworld/textures/metal1.png".into());
    s.bodies.push("microdoorroot".into());
    let report =
        vrb_video::disjoint::check(&run, &assets_dir(), &vrb_sim::assets::assets_dir()).unwrap();
    assert!(!report.disjoint());
    assert!(
        report
            .shared_files
            .contains_key("metaworld/textures/metal1.png"),
        "{report}"
    );
    assert!(report.shared_bodies.contains("microdoorroot"), "{report}");
}

#[test]
fn every_metaworld_object_loads_with_its_files() {
    let root = assets_dir().join("metaworld");
    for e in vrb_video::metaworld::ENTRIES {
        for f in e.files(&root).unwrap() {
            assert!(f.exists(), "{}: {} missing", e.kind, f.display());
        }
    }
    // Over a few dozen scenes every catalogue object is drawn and compiles.
    let run = scenes(Split::HeldOut, 40);
    let seen: std::collections::BTreeSet<&str> = run
        .scenes
        .values()
        .flat_map(|s| s.objects.iter())
        .filter_map(|o| o.strip_prefix("metaworld:"))
        .collect();
    for e in vrb_video::metaworld::ENTRIES {
        assert!(
            seen.contains(e.kind),
            "{} never drawn in 40 scenes: {seen:?}",
            e.kind
        );
    }
}

#[test]
fn the_training_split_never_shows_a_held_out_category() {
    let run = scenes(Split::Train, 20);
    for s in run.scenes.values() {
        for o in &s.objects {
            let kind = o.split_once(':').unwrap().1;
            assert!(
                !vrb_video::scene::HELD_OUT_KINDS.contains(&kind),
                "{o} in a training scene"
            );
        }
    }
}
