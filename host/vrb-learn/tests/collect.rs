//! A tiny collection in the kitchen: episodes run, land on disk with their
//! frames, and an interrupted collection resumes without losing or
//! duplicating episodes (the resumed one equals an uninterrupted one), and
//! shards merge into the collection one run makes.

use vrb_learn::collect::{CollectPlan, Target, collect, collect_shard};
use vrb_learn::episode::{EpisodeSpec, SimWorld, Source, run_episode, run_source};
use vrb_learn::prior::PriorKind;
use vrb_robot::act::{Choice, Replay};
use vrb_robot::primitive::PrimitiveConfig;
use vrb_sim::{SceneId, Task};

#[test]
fn a_collection_resumes_where_it_stopped() {
    let base_guard = tempfile::tempdir().unwrap();
    let base = base_guard.path().join("base");
    let mut world = SimWorld::new(None).unwrap();
    let plan = |n| CollectPlan {
        target: Target::new(Task::Light, PriorKind::Random, 11),
        episodes: n,
    };
    let (a, b) = (base.join("a"), base.join("b"));
    let whole = collect(&a, &mut world, &plan(2), &mut |_, _| {}).unwrap();
    assert_eq!(whole.len(), 2);
    // "Interrupted" after one, then resumed to two.
    let one = collect(&b, &mut world, &plan(1), &mut |_, _| {}).unwrap();
    assert_eq!(one.len(), 1);
    let mut seen = Vec::new();
    let resumed = collect(&b, &mut world, &plan(2), &mut |d, t| seen.push((d, t))).unwrap();
    assert_eq!(seen.first(), Some(&(1, 2)));
    assert_eq!(resumed.len(), 2);
    for (x, y) in whole.iter().zip(&resumed) {
        assert_eq!(
            (x.index, x.seed, x.crop, x.success),
            (y.index, y.seed, y.crop, y.success)
        );
        // Through JSON the last digit may differ.
        for (p, q) in x.contacts.iter().zip(&y.contacts) {
            assert!((p[0] - q[0]).abs() < 1e-9 && (p[1] - q[1]).abs() < 1e-9);
        }
        assert!(b.join(&y.first).is_file());
        if let Some(l) = &y.last {
            assert!(b.join(l).is_file());
        }
    }
    assert!(
        whole
            .iter()
            .all(|r| r.toward_goal.is_some_and(|c| (-1.0..=1.0).contains(&c))),
        "every episode scores its trajectory's direction"
    );
    let lines = std::fs::read_to_string(b.join("episodes.jsonl")).unwrap();
    assert_eq!(lines.lines().count(), 2);
    // Two shards of the same two episodes, merged by the next plain run:
    // the same episodes, and nothing run again.
    let c = base.join("c");
    for i in 0..2 {
        let s = vrb_extract::shard::Shard { index: i, count: 2 };
        let got = collect_shard(&c, &mut world, &plan(2), s, &mut |_, _| {}).unwrap();
        assert_eq!(
            got.iter().map(|r| r.index).collect::<Vec<_>>(),
            vec![i as u64]
        );
    }
    let mut ran = Vec::new();
    let merged = collect(&c, &mut world, &plan(2), &mut |d, t| ran.push((d, t))).unwrap();
    assert_eq!(ran, vec![(2, 2)], "the merge runs no episode");
    for (x, y) in whole.iter().zip(&merged) {
        assert_eq!(
            (x.index, x.seed, x.crop, x.success),
            (y.index, y.seed, y.crop, y.success)
        );
        assert!(c.join(&y.first).is_file());
    }
}

#[test]
fn the_light_goal_moves_its_lever_left_in_the_left_camera() {
    // The kitchen's switch turns about the vertical: on is its lever tip
    // moving toward the base's +y, leftwards in the rig's left camera.
    let mut world = SimWorld::new(None).unwrap();
    let spec = EpisodeSpec::trial(Task::Light, SceneId::Default, 3, 0.0);
    let (cfg, choice) = (PrimitiveConfig::default(), Choice::handles());
    let ep = run_episode(
        &mut world,
        PriorKind::Random,
        None,
        &spec,
        &cfg,
        &choice,
        false,
    )
    .unwrap();
    let [du, dv] = ep.goal_motion_px.expect("the lever is in view");
    assert!(du < -10.0 && dv.abs() < du.abs() / 2.0, "{du}, {dv}");
    assert!(ep.toward_goal().is_some());
}

#[test]
fn a_stored_action_runs_at_its_own_pixels_in_a_new_trial() {
    // A re-run is a new trial (another seed: its own noise, perturbations
    // and detector sub-crop), but the fixed rig camera's pixels the action
    // was stored in are executed as they are, lifted by the new depth.
    let mut world = SimWorld::new(None).unwrap();
    let (cfg, choice) = (PrimitiveConfig::default(), Choice::handles());
    let dry = |world: &mut SimWorld, source: &Source, choice: &Choice, seed| {
        let spec = EpisodeSpec::trial(Task::Kettle, SceneId::Default, seed, 0.0);
        run_source(world, source, &spec, &cfg, choice, false).unwrap()
    };
    let random = Source::Prior {
        kind: PriorKind::Random,
        engine: None,
        travel: None,
    };
    let stored = dry(&mut world, &random, &choice, 21);
    let fresh = dry(&mut world, &random, &choice, 22);
    assert_ne!(stored.crop, fresh.crop, "the trials' sub-crops differ");
    let fixed = Source::Fixed {
        crop: stored.crop,
        affordance: stored.affordance.clone(),
    };
    let a = stored.chosen.expect("the stored episode planned");
    let replay = Choice {
        only: Some(Replay {
            contact: a.contact,
            rotation: a.plan.rotation.label.clone(),
            plane: a.plane,
        }),
        ..Choice::handles()
    };
    let rerun = dry(&mut world, &fixed, &replay, 22);
    assert_eq!(rerun.crop, stored.crop);
    assert_eq!(rerun.affordance.contacts, stored.affordance.contacts);
    assert_eq!(rerun.affordance.waypoints, stored.affordance.waypoints);
    let b = rerun.chosen.expect("the re-run planned");
    assert_eq!(a.contact, b.contact);
    let moved = (a.lifted.contact - b.lifted.contact).norm();
    assert!(
        moved > 0.0 && moved < 0.02,
        "the same pixel lifted {moved} m apart"
    );
}
