//! The simulator behind the link interface: a planned primitive runs in the
//! kitchen and the arm ends where the plan says; the e-stop latch holds;
//! the task camera's lifting lands on the handle.

use nalgebra::{Point3, Vector3};
use vrb_robot::camera::{LiftedAffordance, Pixel, lift_affordance};
use vrb_robot::link::{ArmLink, Guarded, LinkError, execute};
use vrb_robot::primitive::{PrimitiveConfig, Robot, StepKind, plan};
use vrb_sim::link::SimLink;
use vrb_sim::observe::{TASK_CAMERA, observe, place_task_camera};
use vrb_sim::{Kitchen, Renderer, SceneId, Task};

#[test]
fn a_planned_primitive_runs_in_the_kitchen_and_the_latch_holds() {
    let mut k = Kitchen::new().unwrap();
    k.reset(SceneId::Default);
    k.run_for(0.2);
    let q_now: Vec<f64> = k.qpos()[..7].to_vec();
    let mut robot = Robot::panda(k.chain().clone());
    robot.home = q_now.clone();
    // A "contact" 10 cm in front of the tool and a 10 cm push sideways: free space.
    let tool = k.tool_base().cast::<f64>().translation.vector;
    let c = Point3::from(tool + Vector3::new(0.1, 0.0, -0.05));
    let aff = LiftedAffordance {
        contact: c,
        waypoints: (0..5)
            .map(|i| c + Vector3::new(0.0, -0.1 * i as f64 / 4.0, 0.0))
            .collect(),
        depth_m: 1.0,
    };
    let p = plan(
        &robot,
        &q_now,
        &aff,
        &robot.rotations()[0],
        &PrimitiveConfig::default(),
    )
    .unwrap();
    let mut link = Guarded::new(SimLink::new(k));
    let x = execute(&mut link, &p);
    let x = x.unwrap();
    assert_eq!(x.steps_done, p.steps.len());
    // The retreat is the last target: the arm came to rest near it.
    let last = p.steps.last().unwrap();
    assert_eq!(last.kind, StepKind::Retreat);
    let err = (x.last.tool.translation.vector - last.pose.translation.vector).norm();
    assert!(
        err < 0.02,
        "ended {err} m from the retreat point; stops {:?}",
        x.errors_m
    );
    assert!(x.last.gripper_m > 0.03, "the gripper opened again");
    // After an e-stop nothing reaches the controller until re-armed.
    link.estop().unwrap();
    let w = vrb_core::traj::Waypoint::Cartesian {
        pose: last.pose.cast::<f32>(),
        min_duration: 1.0,
    };
    assert!(matches!(link.push(w), Err(LinkError::EStopped)));
    assert_eq!(
        link.inner_mut().state().unwrap().mode,
        vrb_core::control::Mode::SafeStop
    );
    link.rearm().unwrap();
    link.push(w).unwrap();
}

#[test]
fn the_task_camera_lifts_the_handle_pixel_onto_the_handle() {
    let mut k = Kitchen::new().unwrap();
    k.reset(SceneId::Default);
    let mut r = Renderer::new(&k, 456, 256).unwrap();
    for task in [Task::SlideCabinet, Task::Microwave] {
        place_task_camera(&mut k, task).unwrap();
        let obs = observe(&mut k, &mut r, TASK_CAMERA, task, 150).unwrap();
        let [x, y, w, h] = obs.task_box.expect("the handle is in view");
        // The box is centred on the projected handle (unless pushed by the border).
        let centre = Pixel {
            u: x as f64 + w as f64 / 2.0,
            v: y as f64 + h as f64 / 2.0,
        };
        let lifted = lift_affordance(&obs.calibration, &obs.depth, centre, &[centre]).unwrap();
        let truth = k.to_base(&k.site_position(task.handle_site()).unwrap());
        // The site is on the handle's axis; the surface seen is its front, 1-3 cm nearer.
        let d = (lifted.contact - truth).norm();
        assert!(
            d < 0.05,
            "{task:?}: lifted {:?}, handle {truth:?}",
            lifted.contact
        );
    }
}
