//! `vrb-host`: the command-line tool. Parses arguments and wires the library
//! crates together; the logic lives in those crates.

use anyhow::Context;
use clap::{Parser, Subcommand};
use std::process::ExitCode;

mod act;
mod alloc_count;
mod bench;
mod blob;
mod extract;
mod infer;
mod learn;
mod robot;
mod sim;
mod train;

#[derive(Parser)]
#[command(
    name = "vrb-host",
    version,
    about = "VRB: affordances from human videos, for robots"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Robot learning in the simulated kitchen (the paper's paradigms).
    Learn {
        #[command(subcommand)]
        what: learn::LearnCmd,
    },
    /// Benchmarks that print figures.
    Bench {
        #[command(subcommand)]
        what: BenchCmd,
    },
    /// Robot descriptions: kinematics from a URDF.
    Robot {
        #[command(subcommand)]
        what: robot::RobotCmd,
    },
    /// The controller firmware under QEMU: a scripted session, or its benchmark.
    Firmware {
        #[command(subcommand)]
        what: robot::FirmwareCmd,
    },
    /// The MuJoCo Franka Kitchen: renders and task state.
    Sim {
        #[command(subcommand)]
        what: sim::SimCmd,
    },
    /// Affordance labels from egocentric videos (EPIC-KITCHENS + 100DOH detections).
    Extract(extract::ExtractCmd),
    /// Train the affordance network on extracted labels (burn; CPU, or CUDA GPUs in a `cuda` build).
    Train(train::TrainArgs),
    /// Quantize a trained run to the core's int8 blob, with the parity report.
    Quantize(train::QuantizeArgs),
    /// Export a trained run's f32 weights as SafeTensors (named tensors).
    Export(infer::ExportArgs),
    /// Run a model (int8 `.vrbq` or f32 `.safetensors`) on an image.
    Infer(infer::InferArgs),
    /// One image -> affordance -> plan -> execution on a link (default: the simulator).
    Run(act::RunArgs),
    /// One RGB-D image -> the affordance in 3D (camera or base frame), for
    /// your own robot stack.
    Lift(act::LiftArgs),
    /// Hardware in the loop: the firmware under QEMU drives the MuJoCo Panda over its UART.
    Hil(act::HilArgs),
    /// Synthetic data: egocentric human videos in the EPIC-KITCHENS layout.
    Fixtures {
        #[command(subcommand)]
        what: sim::FixturesCmd,
    },
    /// Write a random-weight, calibrated blob of a configuration (for tests, fuzzing, firmware).
    DemoBlob(blob::DemoBlobArgs),
    /// Write the firmware self-test's expectation for an existing blob: a
    /// demo input crop and the int8 engine's output digest for it.
    Expect(blob::ExpectArgs),
}

#[derive(Subcommand)]
enum BenchCmd {
    /// int8 engine vs burn f32: latency, MACs, bytes (one thread unless --threads).
    Infer(bench::InferArgs),
    /// Simulator speed: physics steps/s, environment steps/s with a 128x128
    /// RGB-D render, human-video generator frames/s.
    SimSpeed {
        /// Length of each measurement (1.0: a few seconds each).
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// The extraction's speed: frames/s of the whole pipeline, homography pairs/s per core.
    Extract(extract::RunArgs),
    /// The simulation table: per task and prior, collect episodes on the
    /// held-out scene and re-run the k-NN top K (success rate, 95 % interval).
    Sim(learn::BenchSimArgs),
    /// Affordance quality without a robot: a prior's contacts on the
    /// kitchen's rig images against the handles' true regions.
    Affordance(learn::BenchAffordanceArgs),
    /// The links: host<->firmware round trip and state rate over QEMU's
    /// emulated UART, CAN frames encoded/decoded per second, the CANopen
    /// master's cycle, planning time per primitive.
    Link(robot::LinkArgs),
    /// Time per full 7-DoF Cartesian control cycle of vrb-core on this CPU.
    Control(robot::ControlArgs),
}

/// `--config`: the network configurations.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub(crate) enum ConfigChoice {
    /// The paper's sizes (ResNet18 at 150 px, 6 transformer layers).
    Paper,
    /// A quarter of the widths at 96 px: weights under 1 MB (tests, firmware).
    Tiny,
}

impl ConfigChoice {
    pub(crate) fn net(self) -> vrb_model::config::NetConfig {
        match self {
            ConfigChoice::Paper => vrb_model::config::NetConfig::paper(),
            ConfigChoice::Tiny => vrb_model::config::NetConfig::tiny(),
        }
    }
}

/// Print `report` as one JSON object (`json`) or as its text.
pub(crate) fn emit<T: serde::Serialize + std::fmt::Display>(
    report: &T,
    json: bool,
) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string(report)?);
    } else {
        print!("{report}");
    }
    Ok(())
}

/// Write `bytes` to `path` through a temporary file in the same folder and a rename.
fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> anyhow::Result<()> {
    vrb_durable::write_atomic(path, bytes).with_context(|| format!("writing {}", path.display()))
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Sim { what } => sim::run_sim(what),
        Cmd::Fixtures { what } => sim::run_fixtures(what),
        Cmd::Extract(cmd) => extract::run(cmd),
        Cmd::Train(args) => train::run(args),
        Cmd::Quantize(args) => train::quantize(args),
        Cmd::Export(args) => infer::export(args),
        Cmd::Infer(args) => infer::infer(args),
        Cmd::Run(args) => act::run(args),
        Cmd::Lift(args) => act::lift(args),
        Cmd::Learn { what } => learn::run(what),
        Cmd::Hil(args) => act::hil(args),
        Cmd::Bench {
            what: BenchCmd::Extract(args),
        } => extract::bench(args),
        Cmd::Bench {
            what: BenchCmd::Sim(args),
        } => learn::bench_sim(args),
        Cmd::Bench {
            what: BenchCmd::Affordance(args),
        } => learn::bench_affordance(args),
        Cmd::Bench {
            what: BenchCmd::SimSpeed { scale, json },
        } => sim::bench_sim_speed(scale, json),
        Cmd::Bench {
            what: BenchCmd::Infer(args),
        } => bench::infer(args, &|| alloc_count::THREAD_ALLOCATED.with(|c| c.get())),
        Cmd::Robot { what } => robot::run_robot(what),
        Cmd::Firmware { what } => robot::run_firmware(what),
        Cmd::Bench {
            what: BenchCmd::Link(args),
        } => robot::bench_link(args),
        Cmd::Bench {
            what: BenchCmd::Control(args),
        } => robot::bench_control(args),
        Cmd::DemoBlob(args) => blob::demo_blob(args),
        Cmd::Expect(args) => blob::expect(args),
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
