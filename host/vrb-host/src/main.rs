//! `vrb-host`: the command-line tool. Parses arguments and wires the library
//! crates together; the logic lives in those crates.

use clap::{Parser, Subcommand};
use std::alloc::{GlobalAlloc, Layout, System};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicU64, Ordering};

mod act;
mod bench;
mod extract;
mod infer;
mod learn;
mod sim;
mod train;

/// Counts every byte allocated, so benchmarks can show the core allocates none.
struct CountingAlloc;

static ALLOCATED: AtomicU64 = AtomicU64::new(0);

thread_local! {
    /// Bytes allocated by this thread (the benchmark's own thread, not burn's workers).
    static THREAD_ALLOCATED: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

// SAFETY: forwards to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATED.fetch_add(layout.size() as u64, Ordering::Relaxed);
        let _ = THREAD_ALLOCATED.try_with(|c| c.set(c.get() + layout.size() as u64));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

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
        what: RobotCmd,
    },
    /// The controller firmware under QEMU: a scripted session, or its benchmark.
    Firmware {
        #[command(subcommand)]
        what: FirmwareCmd,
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
    DemoBlob {
        /// `paper` or `tiny`.
        #[arg(long, default_value = "tiny")]
        config: String,
        /// Output `.vrbq` file.
        #[arg(long)]
        out: PathBuf,
        /// Weight seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Also write a demo input crop and the int8 engine's output digest
        /// for it (what the firmware self-test compares against).
        #[arg(long)]
        expect: Option<PathBuf>,
    },
    /// Write the firmware self-test's expectation for an existing blob: a
    /// demo input crop and the int8 engine's output digest for it.
    Expect {
        /// The `.vrbq` the firmware embeds.
        #[arg(long)]
        blob: PathBuf,
        /// Output file (crop bytes, then the digest, little-endian).
        #[arg(long)]
        out: PathBuf,
    },
}

const FW_DIR: &str = "firmware-shim/target/thumbv7em-none-eabihf/release";

#[derive(Subcommand)]
enum FirmwareCmd {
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
enum RobotCmd {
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
    Link {
        /// Firmware ELF (built by `make firmware`).
        #[arg(
            long,
            default_value = "firmware-shim/target/thumbv7em-none-eabihf/release/vrb-firmware"
        )]
        elf: PathBuf,
        /// Acknowledged requests to time over the UART.
        #[arg(long, default_value_t = 200)]
        requests: usize,
        /// Seconds to count state reports.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Time per full 7-DoF Cartesian control cycle of vrb-core on this CPU.
    Control {
        /// URDF of the arm (default: the core's built-in Panda table).
        #[arg(long)]
        urdf: Option<PathBuf>,
        /// Cycles to time.
        #[arg(long, default_value_t = 100_000)]
        cycles: usize,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
}

pub(crate) fn config(name: &str) -> Result<vrb_model::config::NetConfig, String> {
    vrb_model::config::NetConfig::by_name(name)
        .ok_or_else(|| format!("unknown --config `{name}` (expected `paper` or `tiny`)"))
}

/// Write `bytes` to `path` through a temporary file in the same folder and a rename.
fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<(), String> {
    vrb_durable::write_atomic(path, bytes).map_err(|e| format!("writing {}: {e}", path.display()))
}

fn run(cli: Cli) -> Result<(), String> {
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
        } => bench::infer(args, &|| THREAD_ALLOCATED.with(|c| c.get())),
        Cmd::Robot {
            what: RobotCmd::Fk { urdf, q, tip, json },
        } => {
            let r = vrb_robot::urdf::load(&urdf, tip.as_deref()).map_err(|e| e.to_string())?;
            let rep = vrb_robot::fk_report(&r.chain, &q).map_err(|e| e.to_string())?;
            if json {
                println!(
                    "{}",
                    serde_json::to_string(&rep).map_err(|e| e.to_string())?
                );
            } else {
                println!(
                    "{} ({} joints, {} -> {})",
                    r.name,
                    r.chain.dof(),
                    r.base_link,
                    r.tip_link
                );
                println!("  position (m)      {:?}", rep.position);
                println!("  quaternion wxyz   {:?}", rep.quaternion_wxyz);
                println!("  within limits     {}", rep.within_limits);
                println!("  jacobian (vx vy vz wx wy wz rows)");
                for row in &rep.jacobian {
                    let cells: Vec<String> = row.iter().map(|x| format!("{x:8.4}")).collect();
                    println!("    {}", cells.join(" "));
                }
            }
            Ok(())
        }
        Cmd::Firmware {
            what:
                FirmwareCmd::Run {
                    elf,
                    track_s,
                    blob,
                    json,
                },
        } => {
            let infer = match blob {
                Some(p) => {
                    let b = std::fs::read(&p).map_err(|e| format!("{}: {e}", p.display()))?;
                    let m = vrb_core::model::Model::load(&b)
                        .map_err(|e| format!("{}: not a model blob: {e:?}", p.display()))?;
                    let crop = m.input_size().0;
                    Some((b, vrb_model::bench::demo_image(crop, 99)))
                }
                None => None,
            };
            let opts = vrb_robot::firmware::SessionOpts {
                track_s,
                infer,
                ..Default::default()
            };
            let progress = |s: &str| eprintln!("[firmware run] {s}");
            let r = vrb_robot::firmware::run_session(std::path::Path::new(&elf), &opts, &progress)
                .map_err(|e| e.to_string())?;
            if json {
                println!("{}", serde_json::to_string(&r).map_err(|e| e.to_string())?);
            } else {
                println!("firmware run ({elf})");
                println!(
                    "  states {} (missing {}), acks {}, errors {:?}",
                    r.states, r.states_missing, r.acks, r.errors
                );
                println!(
                    "  target {:?} m, final {:?} m, error {:.2} mm",
                    r.target, r.final_position, r.final_error_mm
                );
                match r.safe_stop_after_ms {
                    Some(ms) => println!(
                        "  silent host -> safe stop after {ms} ms (faults {:#x})",
                        r.faults
                    ),
                    None => println!(
                        "  silent host -> NO safe stop (mode {}, faults {:#x})",
                        r.final_mode, r.faults
                    ),
                }
                println!(
                    "  cycle max {:.1} us, overruns {}, bad frames fw {} host {}",
                    r.max_cycle_us, r.overruns, r.firmware_bad_frames, r.host_bad_frames
                );
                if let Some(m) = r.inference_matches {
                    println!(
                        "  inference over the wire: {} us, equals host engine: {m}",
                        r.inference_us.unwrap_or(0)
                    );
                }
            }
            Ok(())
        }
        Cmd::Firmware {
            what: FirmwareCmd::Bench { elf, json },
        } => {
            let b = vrb_robot::firmware::run_bench(std::path::Path::new(&elf))
                .map_err(|e| e.to_string())?;
            if json {
                println!("{}", serde_json::to_string(&b).map_err(|e| e.to_string())?);
            } else {
                println!("firmware bench (QEMU mps2-an386 Cortex-M4F, -icount shift=0; {elf})");
                println!(
                    "  control cycle   {:8.0} instructions median, {:.0} max (7-DoF Cartesian + nullspace)",
                    b.insns_per_cycle, b.insns_per_cycle_max
                );
                println!(
                    "  tiny inference  {:8.1} M instructions, {:.2} per MAC ({:.2} per MAC in conv layers)",
                    b.insns_per_inference / 1e6,
                    b.insns_per_mac,
                    b.conv_insns_per_mac
                );
                println!(
                    "  MAC kernel      {:8.2} instructions per MAC (DSP, 3x3x64 -> 64 shape)",
                    b.kernel_insns_per_mac
                );
                println!(
                    "  flash {} B, static RAM {} B, peak stack {} B (control {} B, inference {} B)",
                    b.flash_bytes,
                    b.ram_bytes,
                    b.stack_bytes,
                    b.stack_control_bytes,
                    b.stack_inference_bytes
                );
            }
            Ok(())
        }
        Cmd::Bench {
            what:
                BenchCmd::Link {
                    elf,
                    requests,
                    seconds,
                    json,
                },
        } => {
            if requests == 0 || !(seconds > 0.0 && seconds <= 600.0) {
                return Err("--requests must be at least 1 and --seconds in (0, 600]".into());
            }
            eprintln!("[bench link] planning");
            let plan = vrb_robot::bench::bench_plan();
            eprintln!("[bench link] CAN frames and master cycles");
            let can = vrb_can::bench::bench_can(300_000, 2_000);
            eprintln!(
                "[bench link] UART to the firmware under QEMU ({})",
                elf.display()
            );
            let uart = vrb_robot::bench::bench_uart(&elf, requests, seconds)?;
            if json {
                let v = serde_json::json!({
                    "uart_roundtrip_ms": uart.uart_roundtrip_ms,
                    "state_rate_hz": uart.state_rate_hz,
                    "can_frames_per_s": can.can_frames_per_s,
                    "plan_ms": plan.plan_ms,
                    "uart": uart,
                    "can": can,
                    "plan": plan,
                });
                println!("{v}");
            } else {
                println!("bench link");
                println!(
                    "  UART (QEMU)   round trip {:.1} ms median, {:.1} ms p99 over {} requests; {:.0} state reports/s (asked {:.0})",
                    uart.uart_roundtrip_ms,
                    uart.uart_roundtrip_p99_ms,
                    uart.requests,
                    uart.state_rate_hz,
                    uart.state_rate_asked_hz
                );
                println!(
                    "  CAN           {:.2e} PDO frames encoded+decoded/s; master {:.0} cycles/s on 7 simulated drives; {:.0} frames/cycle, {:.0} % of 1 Mbit/s at 250 Hz",
                    can.can_frames_per_s,
                    can.master_cycles_per_s,
                    can.frames_per_cycle,
                    can.bus_load_1mbit * 100.0
                );
                println!(
                    "  plan          {:.2} ms median, {:.2} ms p99 per primitive ({} plans, {} refused)",
                    plan.plan_ms, plan.plan_p99_ms, plan.plans, plan.refused
                );
            }
            Ok(())
        }
        Cmd::Bench {
            what: BenchCmd::Control { urdf, cycles, json },
        } => {
            if cycles == 0 {
                return Err("--cycles must be at least 1".into());
            }
            let chain = match urdf {
                Some(p) => {
                    vrb_robot::urdf::load(&p, None)
                        .map_err(|e| e.to_string())?
                        .chain
                }
                None => vrb_core::kin::panda(),
            };
            eprintln!("[bench control] timing {cycles} cycles");
            let b = vrb_robot::bench::bench_control(&chain, cycles);
            if json {
                println!("{}", serde_json::to_string(&b).map_err(|e| e.to_string())?);
            } else {
                println!(
                    "bench control ({} joints, {} cycles, Cartesian impedance + nullspace)",
                    b.dof, b.cycles
                );
                println!(
                    "  per cycle  {:.3} us median, {:.3} us p99, {:.3} us max",
                    b.host_us_per_cycle, b.host_us_p99, b.host_us_max
                );
            }
            Ok(())
        }
        Cmd::DemoBlob {
            config: name,
            out,
            seed,
            expect,
        } => {
            let cfg = config(&name)?;
            let device = burn::tensor::Device::flex();
            device.seed(seed);
            let net = vrb_model::net::AffordanceNet::new(&cfg, &device);
            let calib: Vec<Vec<u8>> = (0..4)
                .map(|s| vrb_model::bench::demo_image(cfg.crop, s))
                .collect();
            let blob = vrb_model::quantize::calibrate_and_build(&net, &cfg, &calib, &device)
                .map_err(|e| e.to_string())?;
            write_atomic(&out, &blob)?;
            eprintln!("wrote {} ({} bytes)", out.display(), blob.len());
            match expect {
                Some(path) => write_expect(&blob, &path),
                None => Ok(()),
            }
        }
        Cmd::Expect { blob, out } => {
            let bytes = std::fs::read(&blob).map_err(|e| format!("{}: {e}", blob.display()))?;
            write_expect(&bytes, &out).map_err(|e| format!("{}: {e}", blob.display()))
        }
    }
}

/// The firmware self-test's expectation for a blob: a demo input crop of
/// the blob's size followed by the int8 engine's output digest for it.
fn write_expect(blob: &[u8], path: &std::path::Path) -> Result<(), String> {
    let model = vrb_core::model::Model::load(blob).map_err(|e| format!("blob: {e:?}"))?;
    let (w, h) = model.input_size();
    if w != h {
        return Err(format!("a {w}x{h} input: the demo crop is square"));
    }
    let image = vrb_model::bench::demo_image(w, 99);
    let digest = vrb_model::bench::int8_digest(blob, &image)?;
    let mut bytes = image;
    bytes.extend_from_slice(&digest.to_le_bytes());
    write_atomic(path, &bytes)?;
    eprintln!(
        "wrote {} (input crop + output digest {digest:08x})",
        path.display()
    );
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
