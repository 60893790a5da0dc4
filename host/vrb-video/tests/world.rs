//! The human-video world's pieces: the jointed hand closes, its skin tones
//! pass the extraction's skin rule, every furniture kind compiles and moves
//! along its joint, shards fill one run folder together.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use vrb_video::furniture::{Furniture, Kind, Materials};
use vrb_video::hand::{Grip, Hand, SKIN_TONES, Side, hand_mjcf};
use vrb_video::{HumanVideoConfig, RunPaths, Split, generate};

fn model(body: &str) -> mujoco_rs::prelude::MjModel {
    let xml = format!(
        "<mujoco><asset><material name='m'/></asset><worldbody>{body}</worldbody></mujoco>"
    );
    mujoco_rs::prelude::MjModel::from_xml_string(&xml).unwrap()
}

#[test]
fn closing_the_hand_brings_the_fingertips_toward_the_palm() {
    for side in [Side::Right, Side::Left] {
        let m = model(&hand_mjcf(side));
        let hand = Hand::find(&m, side).unwrap();
        let mut d = mujoco_rs::prelude::MjData::new(Box::new(m));
        hand.place(
            &mut d,
            &nalgebra::Isometry3::identity(),
            &nalgebra::Point3::new(-0.5, 0.0, 0.3),
        );
        let tips = |d: &mut mujoco_rs::prelude::MjData<_>, c: f64| {
            hand.set_closure(d, Grip::VerticalBar, c);
            d.forward();
            hand.fingertips(d)
        };
        let open = tips(&mut d, 0.0);
        let closed = tips(&mut d, 1.0);
        assert_eq!(open.len(), 5);
        // Fingers (not the thumb) curl toward the palm side (-z) and back (-x).
        for (o, c) in open.iter().zip(&closed).take(4) {
            assert!(c.z < o.z - 0.01 && c.x < o.x - 0.02, "{side:?}: {o} -> {c}");
        }
        // The thumb sits on +y for a right hand, -y for a left one.
        assert!(
            open[4].y * side.sign() > 0.02,
            "{side:?}: thumb at {}",
            open[4]
        );
    }
}

#[test]
fn every_skin_tone_passes_the_extractions_skin_rule() {
    for t in SKIN_TONES {
        assert!(vrb_extract::skin::is_skin(t[0], t[1], t[2]), "{t:?}");
    }
}

#[test]
fn every_furniture_kind_compiles_and_its_part_moves() {
    let kinds = [
        Kind::HingedDoor { left: true },
        Kind::HingedDoor { left: false },
        Kind::Drawer,
        Kind::SlidingDoor,
        Kind::Lid,
        Kind::Toggle,
        Kind::Rocker,
        Kind::Kettle,
        Kind::Pot,
    ];
    for (i, kind) in kinds.into_iter().enumerate() {
        let mut r = ChaCha8Rng::seed_from_u64(i as u64);
        let m = Materials {
            body: "m".into(),
            handle: "m".into(),
            inside: "m".into(),
        };
        let f = Furniture::draw(&mut r, i, kind, [0.0, 0.5, 0.3], 0.2, m);
        let (xml, part) = f.build();
        let model = model(&xml);
        let body = model
            .name_to_id(mujoco_rs::prelude::MjtObjBase::mjOBJ_BODY, &part.body)
            .unwrap();
        let mut d = mujoco_rs::prelude::MjData::new(Box::new(model));
        d.forward();
        let at = |d: &mujoco_rs::prelude::MjData<_>| nalgebra::Vector3::from(d.xpos()[body]);
        let before = at(&d);
        let grip_before = d.xmat()[body];
        let q = d.model().body_jntadr()[body] as usize;
        let adr = d.model().jnt_qposadr()[q] as usize;
        match part.motion {
            vrb_video::part::Motion::Joint { to, .. } => d.qpos_mut()[adr] = to,
            vrb_video::part::Motion::Carry { lift, .. } => d.qpos_mut()[adr + 2] += lift,
        }
        d.forward();
        let moved = (at(&d) - before).norm()
            + (0..9)
                .map(|k| (d.xmat()[body][k] - grip_before[k]).abs())
                .sum::<f64>();
        assert!(moved > 0.02, "{kind:?} did not move ({moved})");
    }
}

#[test]
fn two_shards_fill_one_run_and_the_last_writes_its_files() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = |i| HumanVideoConfig {
        clips: 3,
        seed: 2,
        fps: 6.0,
        split: Split::Train,
        shard: format!("{i}/2").parse().unwrap(),
        jpeg_quality: Some(70),
        ..Default::default()
    };
    let a = generate(dir.path(), &cfg(0), &mut |_| {}).unwrap();
    let paths = RunPaths {
        root: dir.path().to_path_buf(),
    };
    if a.waiting_for_other_shards > 0 {
        assert!(!paths.truth().exists());
    }
    let b = generate(dir.path(), &cfg(1), &mut |_| {}).unwrap();
    assert_eq!(a.in_shard + b.in_shard, 3);
    assert_eq!(b.waiting_for_other_shards, 0);
    assert_eq!(
        vrb_epic::truth::read_jsonl(&paths.truth()).unwrap().len(),
        3
    );
    let assets: vrb_video::RunAssets =
        serde_json::from_str(&std::fs::read_to_string(paths.assets()).unwrap()).unwrap();
    assert_eq!(assets.clips.len(), 3);
    assert!(!assets.scenes.is_empty() && assets.scenes.values().all(|s| !s.files.is_empty()));
}

#[test]
fn a_held_out_run_targets_only_held_out_categories() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = HumanVideoConfig {
        clips: 2,
        seed: 4,
        fps: 5.0,
        split: Split::HeldOut,
        ..Default::default()
    };
    let s = generate(dir.path(), &cfg, &mut |_| {}).unwrap();
    for k in s.targets.keys() {
        assert!(
            vrb_video::scene::HELD_OUT_KINDS.contains(&k.as_str()),
            "{k}"
        );
    }
}

#[test]
fn every_libero_drawer_is_gripped_at_its_handle_and_pulls_out_toward_the_person() {
    use mujoco_rs::prelude::{MjData, MjModel, MjtObjBase};
    let root = vrb_video::assets_dir().join("libero");
    let yaw: f64 = 0.2;
    for c in vrb_video::libero::CABINETS {
        for f in c.files(&root).unwrap() {
            assert!(f.is_file(), "{}: {} missing", c.model, f.display());
        }
        let xml = format!(
            "<mujoco><compiler angle='radian'/>{}<asset>{}</asset><worldbody>{}</worldbody></mujoco>",
            vrb_video::libero::SIZE,
            c.asset(&root),
            c.mjcf([0.0, 0.5, 0.3], yaw)
        );
        let m = MjModel::from_xml_string(&xml).unwrap();
        let mut d = MjData::new(Box::new(m.clone()));
        for part in c.parts() {
            let body = m.name_to_id(MjtObjBase::mjOBJ_BODY, &part.body).unwrap();
            let grip = |d: &MjData<_>| {
                let r = nalgebra::Matrix3::from_row_slice(&d.xmat()[body]);
                nalgebra::Vector3::from(d.xpos()[body])
                    + r * nalgebra::Vector3::from(part.grip_local)
            };
            d.forward();
            // The grip point is the handle mesh's centre (within 5 mm).
            let handle = (0..m.ffi().ngeom as usize)
                .find(|&g| {
                    m.geom_bodyid()[g] as usize == body
                        && m.geom_dataid()[g] >= 0
                        && m.id_to_name(MjtObjBase::mjOBJ_MESH, m.geom_dataid()[g] as usize)
                            .is_some_and(|n| n.contains("handle"))
                })
                .unwrap_or_else(|| panic!("{}: no handle mesh", part.body));
            let before = grip(&d);
            let off = (nalgebra::Vector3::from(d.geom_xpos()[handle]) - before).norm();
            assert!(off < 0.005, "{}: grip {off} m off the handle", part.body);
            let vrb_video::part::Motion::Joint { to, .. } = part.motion else {
                panic!("a drawer slides");
            };
            let adr = m.jnt_qposadr()[m.body_jntadr()[body] as usize] as usize;
            d.qpos_mut()[adr] = to;
            d.forward();
            // Out along the cabinet's front normal (-y turned by the yaw).
            let out = nalgebra::Vector3::new(yaw.sin(), -yaw.cos(), 0.0);
            let moved = grip(&d) - before;
            assert!(
                (moved.dot(&out) - to.abs()).abs() < 1e-6 && moved.norm() < to.abs() + 1e-6,
                "{}: moved {moved:?}",
                part.body
            );
            d.qpos_mut()[adr] = 0.0;
        }
    }
}
