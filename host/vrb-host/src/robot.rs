//! `vrb-host robot`, `firmware`, `bench link` and `bench control`: the
//! robot side's commands, each a report from `vrb-robot` or `vrb-can`.

use crate::output::emit;
use anyhow::Context;
use clap::{Args, Subcommand};
use std::path::{Path, PathBuf};

use vrb_robot::firmware::FIRMWARE_DIR as FW_DIR;

#[derive(Subcommand)]
pub(crate) enum FirmwareCmd {
    /// Start the firmware under QEMU (UART on loopback TCP), push a Cartesian
    /// waypoint, stream state with heartbeats, then go silent and watch the
    /// watchdog stop the arm.
    Run {
        /// Firmware ELF (built by `make firmware`).
        #[arg(long, default_value_t = format!("{FW_DIR}/vrb-firmware"))]
        elf: String,
        /// Seconds of tracking with heartbeats.
        #[arg(long, default_value_t = 3.0)]
        track_s: f64,
        /// The blob the firmware embeds: also run an inference over the wire
        /// and compare it with this host's engine, bit for bit.
        #[arg(long)]
        blob: Option<PathBuf>,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Instructions per control cycle and per inference, flash and RAM
    /// (QEMU with -icount shift=0).
    Bench {
        /// Benchmark ELF (built by `make firmware`).
        #[arg(long, default_value_t = format!("{FW_DIR}/bench"))]
        elf: String,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
pub(crate) enum RobotCmd {
    /// Tool pose and geometric Jacobian at a joint configuration.
    Fk {
        /// URDF file (plain URDF, not xacro).
        #[arg(long)]
        urdf: PathBuf,
        /// Joint positions, comma-separated, one per moving joint (rad or m).
        // Hyphen values: `allow_negative_numbers` tests the whole
        // `-1.0,0.3,...` token as one number and so calls it a flag.
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        q: Vec<f32>,
        /// Tip link (default: the one leaf of the tree).
        #[arg(long)]
        tip: Option<String>,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
}

/// Arguments of `bench link`.
#[derive(Args)]
pub(crate) struct LinkArgs {
    /// Firmware ELF (built by `make firmware`).
    #[arg(long, default_value_t = format!("{FW_DIR}/vrb-firmware"))]
    elf: String,
    /// Acknowledged requests to time over the UART.
    #[arg(long, default_value_t = 200)]
    requests: usize,
    /// Seconds to count state reports.
    #[arg(long, default_value_t = 2.0)]
    seconds: f64,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Arguments of `bench control`.
#[derive(Args)]
pub(crate) struct ControlArgs {
    /// URDF of the arm (default: the core's built-in Panda table).
    #[arg(long)]
    urdf: Option<PathBuf>,
    /// Cycles to time.
    #[arg(long, default_value_t = 100_000)]
    cycles: usize,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

pub(crate) fn run_robot(what: RobotCmd) -> anyhow::Result<()> {
    let RobotCmd::Fk { urdf, q, tip, json } = what;
    let r = vrb_robot::urdf::load(&urdf, tip.as_deref())?;
    let rep = vrb_robot::fk::UrdfFk::new(&r, &q)?;
    emit(&rep, json)
}

pub(crate) fn run_firmware(what: FirmwareCmd) -> anyhow::Result<()> {
    match what {
        FirmwareCmd::Run {
            elf,
            track_s,
            blob,
            json,
        } => {
            let opts = vrb_robot::firmware::SessionOpts {
                track_s,
                infer: blob.as_deref().map(blob_and_image).transpose()?,
                ..Default::default()
            };
            let progress = |s: &str| eprintln!("[firmware run] {s}");
            let r = vrb_robot::firmware::run_session(Path::new(&elf), &opts, &progress)?;
            emit(&r, json)
        }
        FirmwareCmd::Bench { elf, json } => {
            let b = vrb_robot::firmware::run_bench(Path::new(&elf))?;
            emit(&b, json)
        }
    }
}

/// The blob at `p` and a demo crop of its input size, for an inference over the wire.
fn blob_and_image(p: &Path) -> anyhow::Result<(Vec<u8>, Vec<u8>)> {
    let b = std::fs::read(p).with_context(|| p.display().to_string())?;
    let crop =
        vrb_robot::firmware::test_crop(&b).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
    Ok((b, crop))
}

pub(crate) fn bench_link(a: LinkArgs) -> anyhow::Result<()> {
    if a.requests == 0 || !(a.seconds > 0.0 && a.seconds <= 600.0) {
        return Err(anyhow::anyhow!(
            "--requests must be at least 1 and --seconds in (0, 600]"
        ));
    }
    eprintln!("[bench link] planning");
    let plan = vrb_robot::bench::bench_plan();
    eprintln!("[bench link] CAN frames and master cycles");
    let can = vrb_can::bench::bench_can(300_000, 2_000);
    eprintln!("[bench link] UART to the firmware under QEMU ({})", a.elf);
    let uart = vrb_robot::bench::bench_uart(Path::new(&a.elf), a.requests, a.seconds)?;
    emit(&vrb_can::bench::LinkBench::new(uart, can, plan), a.json)
}

pub(crate) fn bench_control(a: ControlArgs) -> anyhow::Result<()> {
    if a.cycles == 0 {
        return Err(anyhow::anyhow!("--cycles must be at least 1"));
    }
    let chain = match a.urdf {
        Some(p) => vrb_robot::urdf::load(&p, None)?.chain,
        None => vrb_core::kin::panda(),
    };
    eprintln!("[bench control] timing {} cycles", a.cycles);
    emit(&vrb_robot::bench::bench_control(&chain, a.cycles), a.json)
}
