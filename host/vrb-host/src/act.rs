//! `vrb-host run`: one image -> the model's affordance -> a checked plan ->
//! execution on a link, and a report. Wiring only: the parts live in
//! vrb-model (prediction), vrb-robot (lifting, primitive, links) and vrb-sim
//! (the simulator's camera and arm).

use anyhow::Context;
use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use serde_json::json;
use vrb_can::bus::SocketBus;
use vrb_can::link::{CanLink, Dynamics};
use vrb_learn::episode::{EpisodeSpec, SimWorld, Source, run_source};
use vrb_learn::prior::{PriorKind, Travel, set_length};
use vrb_learn::report::{AttemptReport, RunReport};
use vrb_model::predict::{Engine, PixelBox, Prediction, predict};
use vrb_robot::act::{Choice, Chosen, Grasps, ImageAffordance, PlanSummary, choose_plan};
use vrb_robot::camera::{Calibration, DepthImage, DepthRule, Pixel, TrajectoryPlane};
use vrb_robot::link::{ArmLink, Guarded, execute};
use vrb_robot::primitive::{PrimitiveConfig, Robot, Stiffness};
use vrb_robot::serial::{SerialLink, SerialOpts};
use vrb_robot::transport::Endpoint;
use vrb_sim::{Kitchen, SceneId, Task};

/// Run the affordance model on one image and act on it.
#[derive(Args)]
pub struct RunArgs {
    /// `sim` (the MuJoCo kitchen in this process), `serial:PORT` or `can:IFACE`.
    #[arg(long, default_value = "sim")]
    link: LinkSpec,
    /// The arm the plan is for.
    #[arg(long, value_enum, default_value = "panda")]
    robot: RobotChoice,
    /// Calibration JSON (intrinsics, base_from_camera, depth_unit_m). With
    /// the simulator it defaults to the simulated camera's.
    #[arg(long)]
    camera: Option<PathBuf>,
    /// The model: `.vrbq` (int8) or `.safetensors` (f32).
    #[arg(long)]
    model: PathBuf,
    /// The task (simulator): light, slide-cabinet, hinge-cabinet, microwave, kettle.
    #[arg(long, default_value = "microwave")]
    task: Task,
    /// An RGB image instead of the simulator's camera (needs --depth and --camera).
    #[arg(long, requires_all = ["depth", "camera"])]
    image: Option<PathBuf>,
    /// 16-bit depth PNG for --image (counts of the calibration's depth_unit_m).
    #[arg(long, requires = "image")]
    depth: Option<PathBuf>,
    /// Crop box `x,y,w,h` (default: the detector stand-in's object box in the simulator, else the centred square).
    #[arg(long, value_parser = PixelBox::parse)]
    r#box: Option<PixelBox>,
    /// The simulator's rig camera (`fixtures/kitchen/cameras.json`: `left`,
    /// `right`); default: the first camera that lists the task.
    #[arg(long)]
    sim_camera: Option<String>,
    /// Simulator scene: `default`, `heldout` or a training seed.
    #[arg(long, default_value = "default", value_parser = SceneId::parse)]
    scene: SceneId,
    /// Seed of the contact/rotation choice (and of the crop jitter in later attempts).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Attempts (simulator): each resets the scene, jitters the crop and picks anew.
    #[arg(long, default_value_t = 1)]
    attempts: u32,
    /// How a contact's depth is read: `nearest` (the nearest surface near
    /// the contact, the 20 % depth quantile in a 9x9 window: the handle bar,
    /// not the door behind it) or `median` (median of valid depth in 7x7).
    #[arg(long, value_enum, default_value = "nearest")]
    lift: LiftDepth,
    /// Fractions of the predicted trajectory to try in turn when the whole
    /// of it leaves the arm's reach (`1` alone: all or nothing).
    #[arg(long, default_value = "1,0.6,0.35", value_delimiter = ',')]
    travel_scales: Vec<f64>,
    /// Planes the trajectory may be lifted onto, picked at random per try:
    /// `image` (through the contact, parallel to the image plane) and
    /// `horizontal` (through the contact: doors and drawers seen from above).
    #[arg(
        long,
        value_enum,
        default_value = "image,horizontal",
        value_delimiter = ','
    )]
    planes: Vec<LiftPlane>,
    /// Which grasps a plan may use: `paper` (the paper's rotations), `facing`
    /// (and the facing grasps) or `all` (and the bar rule: a bar found in
    /// depth is grasped across its axis).
    #[arg(long, default_value = "all")]
    grasps: Grasps,
    #[command(flatten)]
    crop: crate::learn::CropArg,
    #[command(flatten)]
    travel: crate::learn::TravelArg,
    /// Cartesian stiffness of the plan's Cartesian segments,
    /// `N_PER_M,NM_PER_RAD` (default: `Stiffness::CONTACT`, 600,30).
    #[arg(long, value_delimiter = ',')]
    stiffness: Option<Vec<f64>>,
    /// Print the plan; move nothing.
    #[arg(long)]
    dry_run: bool,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// `run --robot`.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RobotChoice {
    /// Franka Panda (7-DoF): the simulator's, the firmware's and the CAN link's arm.
    Panda,
    /// Hello Robot Stretch (plans only, with --image/--depth --dry-run).
    Stretch,
}

impl RobotChoice {
    fn name(self) -> &'static str {
        match self {
            RobotChoice::Panda => "panda",
            RobotChoice::Stretch => "stretch",
        }
    }
}

/// Refuses `--robot` other than the Panda where `what` drives one.
fn needs_panda(a: &RunArgs, what: &str) -> anyhow::Result<()> {
    match a.robot {
        RobotChoice::Panda => Ok(()),
        r => Err(anyhow::anyhow!("--robot {}: {what}", r.name())),
    }
}

/// How `run` and `lift` read a contact's depth.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum LiftDepth {
    /// The nearest surface near the contact (the handle, not the door behind).
    Nearest,
    /// The median of valid depth in 7x7.
    Median,
}

impl LiftDepth {
    fn rule(self) -> DepthRule {
        match self {
            LiftDepth::Nearest => Choice::handles().depth,
            LiftDepth::Median => DepthRule::default(),
        }
    }
}

/// The frame `lift` reports in.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum LiftFrame {
    /// The camera's optical frame.
    Camera,
    /// The robot base, through the calibration's base_from_camera.
    Base,
}

/// A trajectory plane (`lift --plane`, `run --planes`).
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum LiftPlane {
    /// Through the first waypoint, parallel to the image plane.
    Image,
    /// The horizontal plane (base frame) through it.
    Horizontal,
}

impl LiftPlane {
    fn plane(self) -> TrajectoryPlane {
        match self {
            LiftPlane::Image => TrajectoryPlane::Image,
            LiftPlane::Horizontal => TrajectoryPlane::Horizontal,
        }
    }
}

/// The affordance of one RGB-D image in 3D, for your own robot stack.
#[derive(Args)]
pub struct LiftArgs {
    /// The model: `.vrbq`, `.safetensors` or the released `.pth.tar`.
    #[arg(long)]
    model: PathBuf,
    /// RGB image.
    #[arg(long)]
    image: PathBuf,
    /// 16-bit depth PNG (counts of the calibration's depth_unit_m).
    #[arg(long)]
    depth: PathBuf,
    /// Calibration JSON (intrinsics, base_from_camera, depth_unit_m).
    #[arg(long)]
    camera: PathBuf,
    /// Crop box `x,y,w,h` (default: the centred square).
    #[arg(long, value_parser = PixelBox::parse)]
    r#box: Option<PixelBox>,
    /// Frame of the positions.
    #[arg(long, value_enum, default_value = "base")]
    frame: LiftFrame,
    /// How a contact's depth is read.
    #[arg(long, value_enum, default_value = "nearest")]
    lift: LiftDepth,
    /// The plane the trajectory is lifted onto.
    #[arg(long, value_enum, default_value = "image")]
    plane: LiftPlane,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Runs `lift`.
pub fn lift(a: LiftArgs) -> anyhow::Result<()> {
    use vrb_robot::lift::{OutputFrame, Rgbd};
    let engine = Engine::open(&a.model)?;
    let rgbd = Rgbd::load(&a.image, &a.depth, &a.camera)?;
    let pred = predict(&engine, &rgbd.rgb, a.r#box)?;
    let rule = a.lift.rule();
    let plane = a.plane.plane();
    let frame = match a.frame {
        LiftFrame::Camera => OutputFrame::Camera,
        LiftFrame::Base => OutputFrame::Base,
    };
    let r = vrb_robot::lift::lift(&rgbd, &image_affordance(&pred), rule, plane, frame)?;
    if a.json {
        let v = json!({"prediction": pred, "lifted": r});
        println!("{v}");
    } else {
        println!("{r}");
    }
    Ok(())
}

fn image_affordance(p: &Prediction) -> ImageAffordance {
    let px = |v: &[[f32; 2]]| {
        v.iter()
            .map(|q| Pixel {
                u: q[0] as f64,
                v: q[1] as f64,
            })
            .collect()
    };
    ImageAffordance {
        contacts: px(&p.contacts),
        waypoints: px(&p.waypoints),
    }
}

/// The prediction's waypoints at travel `t` in its crop, their direction kept.
fn with_travel(p: &mut Prediction, t: Travel, depth: &DepthImage, fx: f64) {
    let mut w = image_affordance(p).waypoints;
    set_length(&mut w, t.pixels_in(p.crop_box, depth, fx));
    p.waypoints = w.iter().map(|q| [q.u as f32, q.v as f32]).collect();
}

fn plan_json(c: &Chosen) -> serde_json::Value {
    json!(PlanSummary::from(c))
}

fn print_plan(c: &Chosen) {
    print!("{}", PlanSummary::from(c));
}

/// Runs `run`.
pub fn run(a: RunArgs) -> anyhow::Result<()> {
    let engine = Engine::open(&a.model)?;
    let cfg = PrimitiveConfig {
        stiffness: match &a.stiffness {
            Some(v) => stiffness(v)?,
            None => Stiffness::CONTACT,
        },
        ..PrimitiveConfig::default()
    };
    if let Some(image) = &a.image {
        return run_on_image(&a, &engine, image, &cfg);
    }
    match a.link {
        LinkSpec::Sim => {}
        _ => {
            anyhow::bail!(
                "--link {}: a live link needs its camera's image: give --image, --depth and --camera",
                a.link
            );
        }
    }
    needs_panda(
        &a,
        "the simulator's arm is a Panda (plan for another arm with --image/--depth --dry-run)",
    )?;
    let report = run_in_sim(&a, &engine, &cfg)?;
    if a.json {
        println!("{}", json!(report));
    } else {
        print!("{report}");
    }
    Ok(())
}

/// `run`'s attempts in the simulated kitchen (each printed as it ends,
/// unless `--json`).
fn run_in_sim(a: &RunArgs, engine: &Engine, cfg: &PrimitiveConfig) -> anyhow::Result<RunReport> {
    let task = a.task;
    let choice = choice(a)?;
    let scene = a.scene;
    let given = match &a.camera {
        Some(p) => Some(Calibration::load(p)?),
        None => None,
    };
    let mut world = SimWorld::new(a.sim_camera.as_deref())?;
    world.set_crop_rule(a.crop.crop);
    let source = Source::Prior {
        kind: PriorKind::Vrb,
        engine: Some(engine),
        travel: a.travel.travel()?,
    };
    let mut attempts = Vec::new();
    let t0 = Instant::now();
    for i in 0..a.attempts.max(1) {
        let spec = EpisodeSpec {
            task,
            scene,
            seed: a.seed.wrapping_mul(1_000_003).wrapping_add(i as u64),
            jitter: i > 0,
            crop: a.r#box,
            contact_sigma: 0.0,
            calibration: given,
        };
        let executed = !a.dry_run;
        let ep = run_source(&mut world, &source, &spec, cfg, &choice, executed)?;
        let report = AttemptReport::new(i, &ep, task.name(), executed);
        if !a.json {
            print!("{report}");
        }
        attempts.push(report);
    }
    let successes = attempts.iter().filter(|r| r.success == Some(true)).count();
    let n = attempts.len();
    Ok(RunReport {
        link: a.link.to_string(),
        robot: a.robot.name(),
        task: task.name(),
        model: a.model.display().to_string(),
        engine: engine.kind().to_string(),
        dry_run: a.dry_run,
        attempts,
        successes,
        success_rate: (!a.dry_run).then(|| successes as f64 / n as f64),
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// `--stiffness`: two finite, non-negative numbers.
fn stiffness(v: &[f64]) -> anyhow::Result<Stiffness> {
    match v {
        [t, r] if t.is_finite() && r.is_finite() && *t >= 0.0 && *r >= 0.0 => Ok(Stiffness {
            translational: *t,
            rotational: *r,
        }),
        _ => Err(anyhow::anyhow!(
            "--stiffness {v:?}: expected N_PER_M,NM_PER_RAD, both finite and >= 0"
        )),
    }
}

/// The contact/trajectory choice from `--lift`, `--travel-scales` and `--planes`.
fn choice(a: &RunArgs) -> anyhow::Result<Choice> {
    let depth = a.lift.rule();
    if a.travel_scales.is_empty() || a.travel_scales.iter().any(|&s| !(s > 0.0 && s <= 1.0)) {
        anyhow::bail!(
            "--travel-scales {:?}: each must be in (0, 1]",
            a.travel_scales
        );
    }
    let planes: Vec<TrajectoryPlane> = a.planes.iter().map(|p| p.plane()).collect();
    if planes.is_empty() {
        return Err(anyhow::anyhow!(
            "--planes: give at least one of image, horizontal"
        ));
    }
    Ok(Choice {
        depth,
        travel_scales: a.travel_scales.clone(),
        planes,
        ..Choice::handles_with(a.grasps)
    })
}

/// What `--link` names.
#[derive(Clone, Debug)]
pub enum LinkSpec {
    /// The MuJoCo kitchen in this process.
    Sim,
    /// The firmware's wire protocol over a serial port or TCP.
    Serial(Endpoint),
    /// CiA 402 drives on a SocketCAN interface.
    Can(String),
}

impl std::str::FromStr for LinkSpec {
    type Err = vrb_choice::InvalidValue;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = |why: String| vrb_choice::InvalidValue::new("--link", s, why);
        match s.split_once(':') {
            None if s == "sim" => Ok(Self::Sim),
            Some(("serial", rest)) => Endpoint::parse(rest)
                .map(Self::Serial)
                .map_err(|e| bad(e.to_string())),
            Some(("can", iface)) if !iface.is_empty() => Ok(Self::Can(iface.to_string())),
            _ => Err(bad("expected sim, serial:PORT or can:IFACE".into())),
        }
    }
}

impl std::fmt::Display for LinkSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Sim => write!(f, "sim"),
            Self::Serial(e) => write!(f, "serial:{e}"),
            Self::Can(iface) => write!(f, "can:{iface}"),
        }
    }
}

fn run_on_image(
    a: &RunArgs,
    engine: &Engine,
    image: &std::path::Path,
    cfg: &PrimitiveConfig,
) -> anyhow::Result<()> {
    let spec = a.link.clone();
    if !a.dry_run && matches!(spec, LinkSpec::Sim) {
        return Err(anyhow::anyhow!(
            "--image with --link sim: the simulator looks through its own camera; drop --image, \
             name a live link (serial:PORT) or use --dry-run to print the plan"
        ));
    }
    let calib_path = a.camera.as_ref().context("--image needs --camera")?;
    let depth_path = a.depth.as_ref().context("--image needs --depth")?;
    let vrb_robot::lift::Rgbd { rgb, depth, calib } =
        vrb_robot::lift::Rgbd::load(image, depth_path, calib_path)?;
    let mut pred = predict(engine, &rgb, a.r#box)?;
    if let Some(t) = a.travel.travel()? {
        with_travel(&mut pred, t, &depth, calib.intrinsics.fx);
    }
    if let (false, LinkSpec::Serial(ep)) = (a.dry_run, &spec) {
        needs_panda(a, "the firmware drives a Panda (vrb_core::kin::panda)")?;
        // TCP endpoints are taken for QEMU's emulated UART (slow: longer watchdog).
        let opts = match ep {
            Endpoint::Tcp(_) => SerialOpts::qemu(),
            Endpoint::Port { .. } => SerialOpts::default(),
        };
        let link = SerialLink::open(ep.clone(), opts)?;
        return act_on_link(a, Guarded::new(link), &calib, &depth, &pred, cfg);
    }
    if let (false, LinkSpec::Can(iface)) = (a.dry_run, &spec) {
        needs_panda(a, "the CAN link drives seven CiA 402 joints as a Panda")?;
        let bus = SocketBus::open(iface)?;
        let link = CanLink::open(bus, vrb_core::kin::panda(), Dynamics::PANDA)?;
        let cap = link.max_rotational_stiffness();
        if cfg.stiffness.rotational as f32 > cap {
            eprintln!(
                "[can] rotational stiffness {} Nm/rad capped to {cap:.1} at the bus period (above it the wrist rings)",
                cfg.stiffness.rotational
            );
        }
        return act_on_link(a, Guarded::new(link), &calib, &depth, &pred, cfg);
    }
    let robot = match a.robot {
        RobotChoice::Panda => Robot::panda(vrb_core::kin::panda()),
        RobotChoice::Stretch => Robot::stretch()?,
    };
    let home = robot.home.clone();
    let chosen = choose_plan(
        &robot,
        &home,
        &calib,
        &depth,
        &image_affordance(&pred),
        cfg,
        &choice(a)?,
        a.seed,
    )?;
    if a.json {
        println!(
            "{}",
            json!({"robot": a.robot.name(), "contacts": pred.contacts, "waypoints": pred.waypoints,
                   "plan": plan_json(&chosen), "dry_run": true})
        );
    } else {
        println!(
            "{} ({}): {} contacts; planning for the {} from its home pose",
            image.display(),
            engine.kind(),
            pred.contacts.len(),
            a.robot.name()
        );
        print_plan(&chosen);
    }
    Ok(())
}

/// Plans from the arm's current pose and executes on a live link; prints
/// what happened. The paper's rotations are offsets from the pose the arm
/// is in when asked (its ready pose).
fn act_on_link<L: ArmLink>(
    a: &RunArgs,
    mut link: Guarded<L>,
    calib: &Calibration,
    depth: &DepthImage,
    pred: &Prediction,
    cfg: &PrimitiveConfig,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    link.start()?;
    let now = link.state()?;
    let mut robot = Robot::panda(link.inner_mut().chain());
    robot.home = now.q.clone();
    let chosen = choose_plan(
        &robot,
        &now.q,
        calib,
        depth,
        &image_affordance(pred),
        cfg,
        &choice(a)?,
        a.seed,
    )?;
    if !a.json {
        println!(
            "{}: contact ({:.1}, {:.1}) px",
            link.inner_mut().name(),
            pred.contacts[chosen.contact][0],
            pred.contacts[chosen.contact][1]
        );
        print_plan(&chosen);
    }
    let exec = execute(&mut link, &chosen.plan);
    let report = match &exec {
        Ok(x) => json!({"steps_done": x.steps_done, "tracking_error_m": x.errors_m,
                        "mode": format!("{:?}", x.last.mode), "gripper": x.gripper, "error": null}),
        Err(e) => json!({"error": e.to_string()}),
    };
    if a.json {
        println!(
            "{}",
            json!({"link": link.inner_mut().name(), "robot": a.robot.name(),
                   "model": a.model.display().to_string(), "contacts": pred.contacts,
                   "waypoints": pred.waypoints, "plan": plan_json(&chosen), "dry_run": false,
                   "execution": report, "seconds": t0.elapsed().as_secs_f64()})
        );
    } else {
        match &exec {
            Ok(x) => println!(
                "  executed {} steps: tracking error at each stop {:?} mm",
                x.steps_done,
                x.errors_m
                    .iter()
                    .map(|e| (e * 1000.0).round() as i64)
                    .collect::<Vec<_>>()
            ),
            Err(e) => println!("  execution stopped (e-stop sent): {e}"),
        }
    }
    exec?;
    Ok(())
}

/// Hardware in the loop: the firmware under QEMU controls the MuJoCo Panda.
#[derive(Args)]
pub struct HilArgs {
    /// Firmware ELF (built by `make firmware`).
    #[arg(
        long,
        default_value = vrb_robot::firmware::FIRMWARE_ELF
    )]
    elf: PathBuf,
    /// Move the tool toward this task's handle.
    #[arg(long, default_value = "microwave")]
    task: Task,
    /// Distance to move, metres.
    #[arg(long, default_value_t = 0.08)]
    distance: f32,
    /// Control cycles to run with the link up (one per exchanged state, 1 ms
    /// of simulated time each; QEMU's UART carries about 18 a second).
    #[arg(long, default_value_t = 2000)]
    cycles: u32,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Runs `hil`.
pub fn hil(a: HilArgs) -> anyhow::Result<()> {
    if !(a.distance.is_finite() && (0.0..=0.3).contains(&a.distance)) {
        anyhow::bail!("--distance {}: must be 0..=0.3 m", a.distance);
    }
    let task = a.task;
    let mut kitchen = Kitchen::new()?;
    kitchen.reset(SceneId::Default);
    // From the Panda's ready pose, far from every joint limit (the kitchen's
    // keyframe sits near joint 2's).
    kitchen.set_arm(&vrb_sim::hil::READY);
    let handle = kitchen.to_base(&kitchen.site_position(task.handle_site())?);
    let tool = kitchen.tool_base().translation.vector.cast::<f64>();
    let dir = (handle.coords - tool)
        .try_normalize(1e-9)
        .unwrap_or(nalgebra::Vector3::x());
    let off = dir * a.distance as f64;
    let cfg = vrb_sim::hil::HilConfig {
        offset: [off.x as f32, off.y as f32, off.z as f32],
        cycles: a.cycles,
        ..Default::default()
    };
    eprintln!("[hil] starting the firmware under QEMU");
    let mut fw = vrb_robot::firmware::FirmwareLink::spawn(&a.elf)?;
    let r = vrb_sim::hil::run_hil(&mut kitchen, &mut fw, &cfg)?;
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!(
            "hil: {} cycles ({:.0} Hz), {} lost, {} repeated, {} bad frames",
            r.cycles, r.state_rate_hz, r.lost, r.repeats, r.host_bad_frames
        );
        println!(
            "  round trip {:.3} ms median, {:.3} ms p99",
            r.roundtrip_ms_median, r.roundtrip_ms_p99
        );
        println!(
            "  {:.0} mm toward the {} handle: final error {:.1} mm",
            a.distance * 1e3,
            task.name(),
            r.final_error_m * 1e3
        );
        println!(
            "  link cut: firmware {} (faults {:#06x}){}",
            r.mode_after_cut,
            r.faults_after_cut,
            if r.stopped_safely {
                ", stopped by its watchdog"
            } else {
                ", NOT stopped"
            }
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stiffness_takes_two_non_negative_numbers() {
        let s = stiffness(&[450.0, 20.0]).unwrap();
        assert_eq!((s.translational, s.rotational), (450.0, 20.0));
        for bad in [
            &[600.0][..],
            &[600.0, -1.0],
            &[f64::NAN, 30.0],
            &[1.0, 2.0, 3.0],
        ] {
            assert!(
                stiffness(bad)
                    .unwrap_err()
                    .to_string()
                    .contains("--stiffness"),
                "{bad:?}"
            );
        }
    }
}
