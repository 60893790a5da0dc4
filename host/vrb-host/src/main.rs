//! `vrb-host`: the command-line tool. Parses arguments and wires the library
//! crates together; the logic lives in those crates.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

mod act;
mod alloc_count;
mod bench;
mod blob;
mod extract;
mod infer;
mod learn;
mod output;
mod progress;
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
        what: bench::BenchCmd,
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
        Cmd::Bench { what } => bench::run(what),
        Cmd::Robot { what } => robot::run_robot(what),
        Cmd::Firmware { what } => robot::run_firmware(what),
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
