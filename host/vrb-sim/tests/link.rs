//! The simulator behind the link interface, on the links' common scenario
//! (`vrb_robot::conformance`): a planned primitive runs in the kitchen with
//! each step within 1 cm of its target; the e-stop latch holds until
//! re-armed, then the arm moves;
//! each rig camera sees its tasks past the arm; the detector box is the object's.

use std::time::Duration;

use nalgebra::{Point3, Vector3};
use vrb_robot::camera::lift_affordance;
use vrb_robot::conformance::{Scenario, primitive_runs, rearmed_arm_moves, stop_latches};
use vrb_robot::link::Guarded;
use vrb_sim::detect::object_box;
use vrb_sim::link::SimLink;
use vrb_sim::observe::{Capture, observe};
use vrb_sim::rig::{RIG_CAMERA, Rig};
use vrb_sim::{Kitchen, Renderer, SceneId, Task};

#[test]
fn a_planned_primitive_runs_in_the_kitchen_and_the_latch_holds() {
    let mut k = Kitchen::new().unwrap();
    k.reset(SceneId::Default);
    k.run_for(0.2);
    // A "contact" 10 cm in front of the tool and a 10 cm push sideways: free space.
    let tool = k.tool_base().cast::<f64>().translation.vector;
    let s = Scenario {
        contact: Point3::from(tool + Vector3::new(0.1, 0.0, -0.05)),
        push: Vector3::new(0.0, -0.1, 0.0),
        step_tolerance_m: 0.01,
    };
    let mut link = Guarded::new(SimLink::new(k));
    let x = primitive_runs(&mut link, &s);
    assert!(x.last.gripper_m > 0.03, "the gripper opened again");
    // After an e-stop nothing reaches the controller until re-armed.
    link.estop().unwrap();
    stop_latches(&mut link, Duration::from_secs(1));
    rearmed_arm_moves(&mut link, &s, Duration::from_secs(5));
}

#[test]
fn each_rig_camera_sees_its_tasks_with_the_arm_out_of_the_way() {
    let rig = Rig::kitchen().unwrap();
    let mut k = Kitchen::new().unwrap();
    let mut renderers: Vec<((u32, u32), Renderer)> = Vec::new();
    let exact = Capture {
        noise: None,
        ..Capture::real(0)
    };
    for task in Task::ALL {
        let cam = rig.for_task(task).unwrap();
        cam.place(&mut k);
        k.reset(SceneId::HeldOut);
        k.set_arm(&cam.observe_q);
        k.run_for(0.2);
        if !renderers.iter().any(|(s, _)| *s == cam.size()) {
            renderers.push((
                cam.size(),
                Renderer::new(&k, cam.size().0, cam.size().1).unwrap(),
            ));
        }
        let r = &mut renderers
            .iter_mut()
            .find(|(s, _)| *s == cam.size())
            .unwrap()
            .1;
        let obs = observe(&mut k, r, cam, task, &exact).unwrap();
        let [x, y, w, h] = obs.object_box.expect("the object is in view");
        // The rig file's calibration is the rendered camera: the handle's
        // projection through it lifts back onto the handle.
        let truth = k.to_base(&k.site_position(task.handle_site()).unwrap());
        let (px, _) = obs
            .calibration
            .intrinsics
            .project(&(obs.calibration.base_from_camera.inverse() * truth))
            .unwrap();
        assert!(
            px.u >= x as f64
                && px.u <= (x + w) as f64
                && px.v >= y as f64
                && px.v <= (y + h) as f64,
            "{task:?}: handle at {px:?} outside the object box {:?}",
            [x, y, w, h]
        );
        let lifted = lift_affordance(&obs.calibration, &obs.depth, px, &[px]).unwrap();
        let d = (lifted.contact - truth).norm();
        assert!(
            d < 0.06,
            "{task:?}: lifted {:?}, handle {truth:?}",
            lifted.contact
        );
        // The arm is drawn, and out of the object's box.
        let covered = (y..y + h)
            .flat_map(|v| (x..x + w).map(move |u| (u, v)))
            .filter(|&(u, v)| obs.robot_mask[(v * cam.size().0 + u) as usize])
            .count();
        assert!(
            covered * 100 < (w * h) as usize,
            "{task:?}: the arm covers {covered} of the box's {} pixels",
            w * h
        );
    }
}

#[test]
fn the_object_box_ignores_the_handle() {
    let rig = Rig::kitchen().unwrap();
    let mut k = Kitchen::new().unwrap();
    let cam = rig.for_task(Task::Microwave).unwrap();
    cam.place(&mut k);
    k.reset(SceneId::Default);
    let info = Renderer::new(&k, 640, 360)
        .unwrap()
        .camera_info(&k, RIG_CAMERA)
        .unwrap();
    let before = object_box(&k, &info, Task::Microwave).unwrap().unwrap();
    // Move the handle's site 8 cm: the box is of the whole object, not of its handle.
    let site = k.site_position(Task::Microwave.handle_site()).unwrap();
    let id = vrb_sim::kitchen::object_id(
        k.data().model(),
        mujoco_rs::prelude::MjtObjBase::mjOBJ_SITE,
        Task::Microwave.handle_site(),
    )
    .unwrap();
    k.data_mut().site_xpos_mut()[id] = [site.x + 0.08, site.y, site.z - 0.05];
    let after = object_box(&k, &info, Task::Microwave).unwrap().unwrap();
    assert_eq!(before, after);
    // The box holds the whole microwave, far wider than a handle crop.
    assert!(before[2] - before[0] > 150.0, "{before:?}");
}

#[test]
fn the_handle_truth_marks_pixels_around_the_handle_and_inside_the_object_box() {
    let rig = Rig::kitchen().unwrap();
    let mut k = Kitchen::new().unwrap();
    let exact = Capture {
        noise: None,
        ..Capture::real(0)
    };
    for task in Task::ALL {
        let cam = rig.for_task(task).unwrap();
        cam.place(&mut k);
        k.reset(SceneId::HeldOut);
        k.set_arm(&cam.observe_q);
        k.run_for(0.2);
        let mut r = Renderer::new(&k, cam.size().0, cam.size().1).unwrap();
        let t = vrb_sim::observe::handle_truth(&mut k, &mut r, task, 0.05).unwrap();
        let obs = observe(&mut k, &mut r, cam, task, &exact).unwrap();
        let [x, y, w, h] = obs.object_box.unwrap();
        let marked: Vec<(u32, u32)> = (0..t.region.len() as u32)
            .filter(|i| t.region[*i as usize])
            .map(|i| (i % t.width, i / t.width))
            .collect();
        assert!(marked.len() > 30, "{task:?}: {} pixels", marked.len());
        let [su, sv] = t.site_px.unwrap();
        // Every marked pixel is near the handle's pixel and inside the box.
        for (u, v) in &marked {
            let d = ((*u as f64 - su).powi(2) + (*v as f64 - sv).powi(2)).sqrt();
            assert!(
                d < 60.0,
                "{task:?}: pixel ({u}, {v}) is {d:.0} px from the handle"
            );
            assert!(
                *u + 2 >= x && *u <= x + w + 2 && *v + 2 >= y && *v <= y + h + 2,
                "{task:?}"
            );
        }
    }
}
