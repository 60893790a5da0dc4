//! Finds the Franka Kitchen assets and builds the scene the simulator loads:
//! the shipped `kitchen_env_model.xml` with its paths made absolute, the arm's
//! position servos replaced by torque motors, and this project's additions (a
//! mocap human hand, a mocap head carrying the egocentric camera, a front
//! camera on the workspace).

use std::path::{Path, PathBuf};

use crate::SimError;

/// Environment variable that points at the extracted `kitchen_franka` folder
/// (`make setup` puts it in `.deps/kitchen_franka`).
pub const ASSETS_ENV: &str = "VRB_KITCHEN_ASSETS";

/// The scene file inside the assets folder.
pub const SCENE_FILE: &str = "kitchen_assets/kitchen_env_model.xml";

/// The arm's torque limits, Nm (Franka's datasheet, and the kitchen model's
/// `forcerange`); each motor's control range is its force range.
pub const ARM_TORQUE_LIMITS: [f64; 7] = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0];

/// Where the kitchen assets are: `$VRB_KITCHEN_ASSETS` at run time, else the
/// folder `make setup` filled when this crate was built.
pub fn assets_dir() -> PathBuf {
    std::env::var_os(ASSETS_ENV)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("VRB_KITCHEN_ASSETS")))
}

/// The skin colour of the synthetic hand (linear RGBA), a light skin tone
/// inside the HSV/YCrCb skin ranges the extraction uses.
pub const SKIN_RGBA: [f32; 4] = [0.86, 0.62, 0.50, 1.0];

/// Hand and head: mocap bodies, rendered only in group 5 (hand) and never
/// colliding (the human videos are kinematic). The hand's frame: origin at
/// the finger pads' contact point, fingers along +x, palm normal -z.
fn additions() -> String {
    let skin = SKIN_RGBA.map(|c| c.to_string()).join(" ");
    let mut s = String::new();
    s.push_str("<body name='vrb_hand' mocap='true' pos='0 -3 0.2'>\n");
    // Palm behind the contact point, fingers (6-7 cm) reaching it.
    s.push_str(&format!(
        "  <geom name='vrb_palm' type='box' size='0.045 0.042 0.014' pos='-0.115 0 0.008' rgba='{skin}' contype='0' conaffinity='0' group='5' mass='0'/>\n"
    ));
    for (i, y) in [-0.031f64, -0.0105, 0.0105, 0.031].iter().enumerate() {
        let len = [0.055, 0.066, 0.063, 0.05][i];
        s.push_str(&format!(
            "  <geom name='vrb_finger{i}' type='capsule' size='0.0095' fromto='-0.075 {y} 0.008 {} {y} 0.0' rgba='{skin}' contype='0' conaffinity='0' group='5' mass='0'/>\n",
            -0.075 + len
        ));
    }
    s.push_str(&format!(
        "  <geom name='vrb_thumb' type='capsule' size='0.011' fromto='-0.13 0.04 0.0 -0.075 0.075 -0.015' rgba='{skin}' contype='0' conaffinity='0' group='5' mass='0'/>\n"
    ));
    s.push_str("</body>\n");
    // The forearm, its own mocap body: from the wrist (origin) along +z
    // toward the shoulder, so the arm always joins the body, whatever the grip.
    s.push_str("<body name='vrb_forearm' mocap='true' pos='0 -3 0.2'>\n");
    s.push_str(&format!(
        "  <geom name='vrb_forearm' type='capsule' size='0.028' fromto='0 0 0 0 0 0.32' rgba='{skin}' contype='0' conaffinity='0' group='2' mass='0'/>\n"
    ));
    s.push_str("</body>\n");
    // The head: the camera looks along the body's -z (MuJoCo's convention).
    let head = [0.0, -0.35, 2.35];
    s.push_str(&format!(
        "<body name='vrb_head' mocap='true' pos='{}' xyaxes='{}'>\n",
        join(&head),
        look_at_xyaxes(head, [-0.2, 0.7, 1.75])
    ));
    s.push_str("  <camera name='ego' pos='0 0 0' fovy='70'/>\n");
    s.push_str("</body>\n");
    // The evaluation rig's camera: placed and given its field of view from
    // the rig's calibration file (`crate::rig`) before each view.
    s.push_str("<body name='vrb_rig' mocap='true' pos='0 -2 2.4'>\n");
    s.push_str("  <camera name='rig' pos='0 0 0' fovy='45'/>\n");
    s.push_str("</body>\n");
    // A fixed view of the workspace from behind and above the robot.
    let front = [-0.1, -0.75, 2.75];
    s.push_str(&format!(
        "<camera name='front' pos='{}' xyaxes='{}' fovy='60'/>\n",
        join(&front),
        look_at_xyaxes(front, [-0.25, 0.75, 1.9])
    ));
    s
}

fn join(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:.6}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// MJCF `xyaxes` of a camera at `eye` looking at `target` with world z up
/// (a MuJoCo camera looks along its -z, x to the right, y up).
pub fn look_at_xyaxes(eye: [f64; 3], target: [f64; 3]) -> String {
    let (x, y) = look_at_axes(eye, target);
    join(&[x[0], x[1], x[2], y[0], y[1], y[2]])
}

/// The camera x and y axes (world frame) of a look-at pose, z up.
pub fn look_at_axes(eye: [f64; 3], target: [f64; 3]) -> ([f64; 3], [f64; 3]) {
    let f = nalgebra::Vector3::from(target) - nalgebra::Vector3::from(eye);
    let f = f.normalize();
    let x = f.cross(&nalgebra::Vector3::z());
    let x = x.try_normalize(1e-9).unwrap_or(nalgebra::Vector3::x());
    let y = x.cross(&f);
    ([x.x, x.y, x.z], [y.x, y.y, y.z])
}

fn motors() -> String {
    let mut s = String::from("<actuator>\n");
    for (i, lim) in ARM_TORQUE_LIMITS.iter().enumerate() {
        let j = i + 1;
        s.push_str(&format!(
            "  <motor name='panda0_joint{j}' joint='robot:panda0_joint{j}' ctrllimited='true' ctrlrange='-{lim} {lim}'/>\n"
        ));
    }
    // The gripper stays a position servo, as on the real hand (kp from the kitchen model).
    for (name, joint) in [
        ("r_gripper_finger_joint", "robot:panda0_finger_joint1"),
        ("l_gripper_finger_joint", "robot:panda0_finger_joint2"),
    ] {
        s.push_str(&format!(
            "  <position name='{name}' joint='{joint}' class='panda_finger' kp='500' forcerange='-70 70' ctrlrange='0 0.04'/>\n"
        ));
    }
    s.push_str("</actuator>\n");
    s
}

fn replace_once(text: &str, from: &str, to: &str, file: &Path) -> Result<String, SimError> {
    if !text.contains(from) {
        return Err(SimError::Assets(format!(
            "{}: expected `{from}` (another gymnasium-robotics version?)",
            file.display()
        )));
    }
    Ok(text.replacen(from, to, 1))
}

/// The scene's MJCF text, ready for MuJoCo's string loader (every path absolute).
pub fn scene_xml(dir: &Path) -> Result<String, SimError> {
    let file = dir.join(SCENE_FILE);
    let text = std::fs::read_to_string(&file).map_err(|e| {
        SimError::Assets(format!(
            "cannot read the kitchen scene {}: {e} (run `make setup`, or set {ASSETS_ENV})",
            file.display()
        ))
    })?;
    let base = file.parent().unwrap_or(dir);
    let abs = |rel: &str| base.join(rel).display().to_string();
    let mut x = replace_once(
        &text,
        "<include file=\"../franka_assets/actuator.xml\"/>",
        &motors(),
        &file,
    )?;
    // Every remaining include, then the compiler's folders, made absolute.
    let mut out = String::with_capacity(x.len() + 4096);
    let mut rest = x.as_str();
    while let Some(i) = rest.find("<include file=\"") {
        let start = i + "<include file=\"".len();
        out.push_str(&rest[..start]);
        let end = rest[start..]
            .find('"')
            .ok_or_else(|| SimError::Assets(format!("{}: unterminated include", file.display())))?;
        out.push_str(&abs(&rest[start..start + end]));
        rest = &rest[start + end..];
    }
    out.push_str(rest);
    x = out;
    x = replace_once(
        &x,
        "texturedir=\"textures\"",
        &format!("texturedir=\"{}\"", abs("textures")),
        &file,
    )?;
    x = replace_once(
        &x,
        "meshdir=\"../franka_assets/meshes\"",
        &format!("meshdir=\"{}\"", abs("../franka_assets/meshes")),
        &file,
    )?;
    let close = x
        .rfind("</worldbody>")
        .ok_or_else(|| SimError::Assets(format!("{}: no </worldbody>", file.display())))?;
    x.insert_str(close, &additions());
    Ok(x)
}
