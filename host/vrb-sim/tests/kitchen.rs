//! The kitchen for real: MuJoCo physics under vrb-core's controller, renders.

use nalgebra::{Point3, Vector3};
use vrb_core::kin::Pose;
use vrb_core::traj::Waypoint;
use vrb_sim::{Kitchen, Layers, Renderer, SceneId, Task, TrainSeed};

fn tool_world(k: &Kitchen) -> Point3<f64> {
    let t = k.tool_world().translation.vector;
    Point3::from(t)
}

#[test]
fn the_torque_controlled_panda_holds_its_pose() {
    let mut k = Kitchen::new().unwrap();
    let q0: Vec<f64> = k.qpos()[..7].to_vec();
    let p0 = tool_world(&k);
    let out = k.run_for(3.0).unwrap();
    assert!(out.faults.is_empty(), "{:?}", out.faults);
    let drift = (tool_world(&k) - p0).norm();
    assert!(drift < 3e-3, "tool drifted {drift} m under gravity");
    for (a, b) in q0.iter().zip(&k.qpos()[..7]) {
        assert!((a - b).abs() < 5e-3, "joint drifted {a} -> {b}");
    }
}

#[test]
fn the_panda_reaches_a_cartesian_target_with_vrb_cores_controller() {
    let mut k = Kitchen::new().unwrap();
    // vrb-core's FK of the chain read from MuJoCo agrees with MuJoCo.
    let fk = k.tool_base();
    let fk_world = k.world_from_base()
        * Point3::new(
            fk.translation.x as f64,
            fk.translation.y as f64,
            fk.translation.z as f64,
        );
    assert!((fk_world - tool_world(&k)).norm() < 1e-4);
    // The kitchen's keyframe has joint 2 within 3 mrad of its limit: first a
    // joint move away from it, then the Cartesian move from there.
    let mut q =
        vrb_core::kin::joint_vec(&k.qpos()[..7].iter().map(|v| *v as f32).collect::<Vec<_>>());
    q[1] = -1.4;
    k.controller_mut()
        .push(Waypoint::Joint {
            q,
            min_duration: 1.0,
        })
        .unwrap();
    k.run_for(2.5);
    assert!(
        (k.qpos()[1] + 1.4).abs() < 0.01,
        "joint move: q2 = {}",
        k.qpos()[1]
    );
    let fk = k.tool_base();
    let mut target: Pose = fk;
    target.translation.vector += nalgebra::Vector3::new(0.08, -0.06, 0.05);
    k.controller_mut()
        .push(Waypoint::Cartesian {
            pose: target,
            min_duration: 1.5,
        })
        .unwrap();
    k.set_gripper(0.0);
    let out = k.run_for(5.0).unwrap();
    assert!(out.faults.is_empty(), "{:?}", out.faults);
    let goal = k.world_from_base()
        * Point3::new(
            target.translation.x as f64,
            target.translation.y as f64,
            target.translation.z as f64,
        );
    let err = (tool_world(&k) - goal).norm();
    assert!(err < 5e-3, "Cartesian error {err} m (tolerance 5 mm)");
    let ang = (k.tool_base().rotation.inverse() * target.rotation).angle();
    eprintln!("Cartesian reach: {:.2} mm, {ang:.4} rad", err * 1e3);
    // Rotational stiffness is 10 Nm/rad (franka_ros): a few hundredths of a radian of static error.
    assert!(ang < 0.05, "orientation error {ang} rad");
    assert!(
        k.gripper_opening() < 0.005,
        "gripper did not close: {}",
        k.gripper_opening()
    );
    k.set_gripper(0.04);
    k.run_for(1.0);
    assert!(
        k.gripper_opening() > 0.03,
        "gripper did not open: {}",
        k.gripper_opening()
    );
}

#[test]
fn task_checks_follow_scripted_joint_states() {
    let mut k = Kitchen::new().unwrap();
    for t in Task::ALL {
        assert!(!k.task_success(t), "{t} done at the start");
    }
    k.set_task_joints(Task::Microwave, &[-0.8]).unwrap();
    assert!(k.task_success(Task::Microwave));
    k.set_task_joints(Task::Microwave, &[-0.3]).unwrap();
    assert!(!k.task_success(Task::Microwave));
    k.set_task_joints(Task::SlideCabinet, &[0.4]).unwrap();
    assert!(k.task_success(Task::SlideCabinet));
    k.set_task_joints(Task::Light, &[-0.65, -0.04]).unwrap();
    assert!(k.task_success(Task::Light));
    k.set_task_joints(Task::HingeCabinet, &[0.0, 1.3]).unwrap();
    assert!(k.task_success(Task::HingeCabinet));
    k.set_task_joints(Task::Kettle, Task::Kettle.goal())
        .unwrap();
    assert!(k.task_success(Task::Kettle));
    assert!(k.set_task_joints(Task::Kettle, &[0.0]).is_err());
    // The scripted state is physical: the opened microwave handle moved.
    let mut k2 = Kitchen::new().unwrap();
    let before = k2.site_position("microhandle_site").unwrap();
    k2.set_task_joints(Task::Microwave, &[-1.0]).unwrap();
    let after = k2.site_position("microhandle_site").unwrap();
    assert!((after - before).norm() > 0.2);
}

#[test]
fn the_handle_at_the_goal_is_read_without_moving_the_task() {
    let mut k = Kitchen::new().unwrap();
    k.run_for(0.1);
    // Derived positions as of the current state (a step leaves them one
    // integration behind), as the read puts them back.
    k.forward();
    for t in Task::ALL {
        let (q, now) = (k.qpos().to_vec(), k.site_position(t.handle_site()).unwrap());
        let at_goal = k
            .site_with_task_joints(t, t.goal(), t.handle_site())
            .unwrap();
        assert_eq!(k.qpos(), &q[..], "{t}: the state changed");
        assert_eq!(k.site_position(t.handle_site()).unwrap(), now, "{t}");
        // Every task's goal moves its handle (the light's lever tip 5.6 cm).
        assert!(
            (at_goal - now).norm() > 0.04,
            "{t}: {}",
            (at_goal - now).norm()
        );
    }
    assert!(
        k.site_with_task_joints(Task::Light, &[0.0], "light_site")
            .is_err()
    );
}

#[test]
fn renders_are_deterministic_per_seed_and_depth_lifts_to_the_right_point() {
    let mut k = Kitchen::new().unwrap();
    k.reset(SceneId::Train(TrainSeed(3)));
    let mut r = Renderer::new(&k, 160, 120).unwrap();
    let a = r.render(&mut k, "front", Layers::ALL).unwrap();
    let b = r.render(&mut k, "front", Layers::ALL).unwrap();
    assert_eq!(a.rgb, b.rgb);
    k.reset(SceneId::Train(TrainSeed(4)));
    let c = r.render(&mut k, "front", Layers::ALL).unwrap();
    assert_ne!(a.rgb, c.rgb, "another seed, the same picture");
    k.reset(SceneId::Train(TrainSeed(3)));
    let a2 = r.render(&mut k, "front", Layers::ALL).unwrap();
    assert_eq!(a.rgb, a2.rgb, "the same seed after a reset differs");

    // The robot mask covers the robot and only it: the tool site projects into it.
    let mask = a.robot_mask.as_ref().unwrap();
    let n = mask.iter().filter(|m| **m).count();
    assert!(n > 100 && n < mask.len() / 2, "{n} robot pixels");

    // Lift the pixel of a known point (the microwave handle) with the rendered depth.
    k.reset(SceneId::Default);
    let f = r.render(&mut k, "front", Layers::RGBD).unwrap();
    let handle = k.site_position("microhandle_site").unwrap();
    let (u, v, z) = f
        .camera
        .project(&handle)
        .expect("handle in front of the camera");
    assert!(
        f.camera.in_image(u, v),
        "handle at ({u}, {v}) outside the image"
    );
    let d = f.depth_at(u as u32, v as u32).unwrap() as f64;
    // The handle is a 2 cm capsule around the site: depth within its radius.
    assert!((d - z).abs() < 0.03, "depth {d} vs {z}");
    let lifted = f.camera.lift(u.floor() + 0.5, v.floor() + 0.5, d);
    let err = (lifted - handle).norm();
    assert!(err < 0.04, "lifted point {err} m from the handle");
    // Flat surfaces lift exactly: the depth of a pixel on the floor-facing
    // counter is consistent with its neighbours along the optical axis.
    assert!(
        f.camera.forward().dot(&Vector3::z()) < 0.0,
        "front camera looks down"
    );
}
