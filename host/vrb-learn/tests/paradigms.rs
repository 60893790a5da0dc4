//! Paradigms B, C and D end to end in the kitchen on a tiny budget, with the
//! committed tiny model: the loops run, sample their fits, land on disk, and
//! an interrupted loop resumes to the same episodes.

use std::path::PathBuf;

use vrb_learn::collect::Target;
use vrb_learn::dqn::DqnConfig;
use vrb_learn::episode::SimWorld;
use vrb_learn::explore::{LoopPlan, Ranking, run_loop};
use vrb_learn::knn::{Features, pixel_features};
use vrb_learn::prior::PriorKind;
use vrb_learn::rl::{RlPlan, run_rl};
use vrb_model::predict::Engine;
use vrb_sim::{SceneId, Task};

fn model() -> Engine {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/models/tiny/model.vrbq");
    Engine::open(&p).unwrap()
}

/// VRB with the tiny model on the light switch, default scene.
fn target(engine: &Engine, seed: u64) -> Target<'_> {
    Target {
        engine: Some(engine),
        ..Target::new(Task::Light, PriorKind::Vrb, seed)
    }
}

/// The goal image's pixel features.
fn goal(world: &mut SimWorld) -> Vec<f32> {
    pixel_features(&world.goal_image(Task::Light, SceneId::Default).unwrap())
}

fn plan<'a>(engine: &'a Engine, ranking: Ranking, iterations: u32) -> LoopPlan<'a> {
    LoopPlan {
        target: target(engine, 5),
        n0: 2,
        ns: 2,
        iterations,
        k: 2,
        // Always the fit after the first collection, so the test sees it used.
        p_prior: 0.0,
        ranking,
    }
}

#[test]
fn exploration_and_goal_reaching_fit_their_elites_and_resume() {
    let base_guard = tempfile::tempdir().unwrap();
    let base = base_guard.path().join("base");
    let engine = model();
    let mut world = SimWorld::new(None).unwrap();
    let goal = goal(&mut world);

    // B in one go.
    let dir = base.join("explore");
    let b = run_loop(
        &dir,
        &mut world,
        &plan(&engine, Ranking::Change, 1),
        None,
        &mut |_, _| {},
    )
    .unwrap();
    assert_eq!(b.records.len(), 4);
    assert_eq!(b.iterations.len(), 2);
    assert!(
        b.records[..2]
            .iter()
            .all(|r| !r.from_fit && r.iteration == 0)
    );
    assert!(
        b.records[2..]
            .iter()
            .all(|r| r.from_fit && r.iteration == 1)
    );
    for r in &b.records {
        // Every episode that ran its plan measured the change.
        assert!(r.failure.is_some() || r.change.is_some(), "{r:?}");
        // A sample from the fit has one contact, with an elite's crop.
        // (in this trial's own crop: the stored action moves with the detection).
        if r.from_fit {
            assert_eq!(r.contacts.len(), 1);
            let [x, y, w, h] = r.crop.map(f64::from);
            let c = r.contacts[0];
            let m = 0.25 * w;
            assert!(
                c[0] >= x - m && c[0] <= x + w + m && c[1] >= y - m && c[1] <= y + h + m,
                "{r:?}"
            );
        }
    }
    // The same loop interrupted after its first collection (the file cut to
    // two lines), then resumed: the same episodes.
    let cut = base.join("explore-cut");
    std::fs::create_dir_all(cut.join("frames")).unwrap();
    std::fs::copy(dir.join("collection.json"), cut.join("collection.json")).unwrap();
    let lines: Vec<String> = std::fs::read_to_string(dir.join("episodes.jsonl"))
        .unwrap()
        .lines()
        .take(2)
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(cut.join("episodes.jsonl"), lines.concat()).unwrap();
    let resumed = run_loop(
        &cut,
        &mut world,
        &plan(&engine, Ranking::Change, 1),
        None,
        &mut |_, _| {},
    )
    .unwrap();
    for (x, y) in b.records.iter().zip(&resumed.records) {
        assert_eq!(
            (x.index, x.seed, x.from_fit, x.crop, &x.rotation, x.success),
            (y.index, y.seed, y.from_fit, y.crop, &y.rotation, y.success)
        );
    }
    // Other settings in the same folder are refused by field.
    let e = run_loop(
        &dir,
        &mut world,
        &plan(&engine, Ranking::Change, 2),
        None,
        &mut |_, _| {},
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("paradigm") && e.contains("j=1"), "{e}");

    // C, with the goal image.
    let dir = base.join("goal");
    let c = run_loop(
        &dir,
        &mut world,
        &plan(&engine, Ranking::Goal, 1),
        Some(&goal),
        &mut |_, _| {},
    )
    .unwrap();
    assert!(
        c.records
            .iter()
            .all(|r| r.failure.is_some() || r.goal_distance.is_some())
    );
    // Resuming a finished loop runs nothing and returns the same records.
    let again = run_loop(
        &dir,
        &mut world,
        &plan(&engine, Ranking::Goal, 1),
        Some(&goal),
        &mut |_, _| {},
    )
    .unwrap();
    assert_eq!(again.records.len(), 4);
    for (x, y) in c.records.iter().zip(&again.records) {
        assert_eq!((x.index, x.seed, x.from_fit), (y.index, y.seed, y.from_fit));
    }
    // Without a goal image, goal reaching is refused.
    assert!(
        run_loop(
            &base.join("nogoal"),
            &mut world,
            &plan(&engine, Ranking::Goal, 1),
            None,
            &mut |_, _| {}
        )
        .is_err()
    );
}

#[test]
fn the_action_space_loop_runs_dqn_and_resumes() {
    let base_guard = tempfile::tempdir().unwrap();
    let base = base_guard.path().join("base");
    let engine = model();
    let mut world = SimWorld::new(None).unwrap();
    let goal = goal(&mut world);
    let plan = |episodes| RlPlan {
        target: target(&engine, 2),
        queries: 40,
        centres: 4,
        episodes,
        dqn: DqnConfig::default(),
    };
    let dir = base.join("dqn");
    let one = run_rl(&dir, &mut world, &plan(1), &goal, &mut |_, _| {}).unwrap();
    assert_eq!(one.space.len(), 16);
    assert!(dir.join("space.json").is_file());
    let two = run_rl(&dir, &mut world, &plan(3), &goal, &mut |_, _| {}).unwrap();
    assert_eq!(two.space, one.space);
    assert_eq!(two.records.len(), 3);
    let (x, y) = (&one.records[0], &two.records[0]);
    assert_eq!(
        (x.index, x.seed, x.action, x.success),
        (y.index, y.seed, y.action, y.success)
    );
    for r in &two.records {
        assert!(r.action.unwrap() < 16);
        let rew = r.reward.unwrap();
        assert!((-1.0..=1.0).contains(&rew), "{rew}");
    }
    assert_eq!(two.q_values.len(), 16);
}

#[test]
fn behaviour_cloning_trains_on_a_collection_and_runs_its_samples() {
    let base_guard = tempfile::tempdir().unwrap();
    let base = base_guard.path().join("base");
    let engine = model();
    let mut world = SimWorld::new(None).unwrap();
    let plan = vrb_learn::collect::CollectPlan {
        target: target(&engine, 3),
        episodes: 3,
    };
    let records = vrb_learn::collect::collect(&base, &mut world, &plan, &mut |_, _| {}).unwrap();
    // Ranked and conditioned on the VRB encoder's pooled features (the f32 twin).
    let f32_model = Engine::open(
        &PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../../fixtures/models/tiny/model.safetensors"),
    )
    .unwrap();
    let feats = Features::Encoder(&f32_model);
    let frames = vrb_learn::knn::record_features(&base, &records, feats).unwrap();
    assert_eq!(frames.len(), 3);
    let dim = frames[0].1[0].len();
    assert!(dim > 0 && frames.iter().all(|(_, f)| f.iter().all(|v| v.len() == dim)));
    // The int8 blob has no encoder features to give: said so.
    let e = vrb_learn::knn::record_features(&base, &records, Features::Encoder(&engine))
        .unwrap_err()
        .to_string();
    assert!(e.contains("f32 model"), "{e}");
    let run = vrb_learn::bc::behaviour_cloning(
        &base,
        &mut world,
        &records,
        Task::Light,
        SceneId::Default,
        2,
        Features::Encoder(&f32_model),
        &vrb_learn::knn::ReRuns {
            grasps: vrb_robot::act::Grasps::All,
            seed: 0,
        },
    )
    .unwrap();
    assert_eq!(run.success.len(), 2);
    assert!(!run.trained_on.is_empty() && run.trained_on.len() <= 3);
    assert!(run.loss.is_finite());
}
