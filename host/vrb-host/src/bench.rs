//! `vrb-host bench infer`: wiring around `vrb_model::bench`.

use anyhow::Context;
use std::path::{Path, PathBuf};

use clap::{Args, Subcommand, ValueEnum};
use vrb_core::nn::Isa;
use vrb_model::bench::Weights;
use vrb_model::predict::Engine;

/// The int8 kernel path to time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum IsaChoice {
    /// The fastest this CPU has.
    Auto,
    /// Portable Rust, the reference.
    Scalar,
    /// x86-64 AVX2.
    Avx2,
    /// x86-64 AVX-VNNI.
    AvxVnni,
    /// x86-64 AVX512-VNNI on 256-bit vectors.
    Avx512Vnni,
    /// Armv7E-M DSP.
    Dsp,
}

impl IsaChoice {
    /// The path, if this CPU has it.
    fn isa(self) -> anyhow::Result<Isa> {
        let isa = match self {
            IsaChoice::Auto => return Ok(Isa::detect()),
            IsaChoice::Scalar => Isa::Scalar,
            IsaChoice::Avx2 => Isa::Avx2,
            IsaChoice::AvxVnni => Isa::AvxVnni,
            IsaChoice::Avx512Vnni => Isa::Avx512Vnni,
            IsaChoice::Dsp => Isa::Dsp,
        };
        if !isa.available() {
            let name = self.to_possible_value().map(|v| v.get_name().to_string());
            anyhow::bail!(
                "--isa {} is not available on this CPU",
                name.unwrap_or_default()
            );
        }
        Ok(isa)
    }
}

/// `bench infer`'s arguments.
#[derive(Args)]
pub struct InferArgs {
    /// Network configuration.
    #[arg(long, value_enum, default_value = "paper")]
    config: crate::train::ConfigChoice,
    /// int8 kernel path.
    #[arg(long, value_enum, default_value = "auto")]
    isa: IsaChoice,
    /// Threads each int8 convolution and linear layer is split over
    /// (burn's f32 stays on one).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Timed runs of each engine (the median is reported).
    #[arg(long, default_value_t = 15)]
    runs: usize,
    /// Weight seed (random weights).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Trained f32 weights (`vrb-host export`) instead of random ones,
    /// the configuration from the file; or the released VRB checkpoint
    /// (`.pth`, `.pth.tar`).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// The int8 blob made from `--weights` (default: calibrate one on test cards).
    #[arg(long, requires = "weights")]
    blob: Option<PathBuf>,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Runs `bench infer`; `heap_probe` reads the calling thread's allocation counter.
pub fn infer(a: InferArgs, heap_probe: &dyn Fn() -> u64) -> anyhow::Result<()> {
    if a.runs == 0 {
        return Err(anyhow::anyhow!("--runs must be at least 1"));
    }
    let isa = a.isa.isa()?;
    let w = match &a.weights {
        None => Weights::Random(a.config.net(), a.seed),
        Some(path) => weights(path, a.blob.as_deref())?,
    };
    let progress = |s: &str| eprintln!("[bench infer] {s}");
    let b = vrb_model::bench::bench_infer(w, isa, a.threads, a.runs, heap_probe, &progress)?;
    if a.json {
        println!("{}", serde_json::to_string(&b)?);
    } else {
        print!("{b}");
    }
    Ok(())
}

/// `--weights`: exported SafeTensors of either network or the released
/// checkpoint; `--blob` only with our network's weights.
fn weights(path: &Path, blob: Option<&Path>) -> anyhow::Result<Weights> {
    let read = |b: &Path| std::fs::read(b).with_context(|| b.display().to_string());
    match Engine::open(path)? {
        Engine::Official { .. } if blob.is_some() => Err(anyhow::anyhow!(
            "--blob: the released network is calibrated here, on test cards"
        )),
        Engine::Official { net, .. } => Ok(Weights::Official(net)),
        Engine::F32 { net, cfg, .. } => Ok(Weights::Trained {
            cfg,
            net,
            blob: blob.map(read).transpose()?,
        }),
        Engine::Int8(_) => Err(anyhow::anyhow!(
            "--weights {}: f32 weights (.safetensors or .pth.tar), not an int8 blob (give it as --blob)",
            path.display()
        )),
    }
}

#[derive(Subcommand)]
pub enum BenchCmd {
    /// int8 engine vs burn f32: latency, MACs, bytes (one thread unless --threads).
    Infer(InferArgs),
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
    Extract(crate::extract::RunArgs),
    /// The simulation table: per task and prior, collect episodes on the
    /// held-out scene and re-run the k-NN top K (success rate, 95 % interval).
    Sim(crate::learn::BenchSimArgs),
    /// Affordance quality without a robot: a prior's contacts on the
    /// kitchen's rig images against the handles' true regions.
    Affordance(crate::learn::BenchAffordanceArgs),
    /// The links: host<->firmware round trip and state rate over QEMU's
    /// emulated UART, CAN frames encoded/decoded per second, the CANopen
    /// master's cycle, planning time per primitive.
    Link(crate::robot::LinkArgs),
    /// Time per full 7-DoF Cartesian control cycle of vrb-core on this CPU.
    Control(crate::robot::ControlArgs),
}

/// Runs a `bench` command.
pub fn run(what: BenchCmd) -> anyhow::Result<()> {
    match what {
        BenchCmd::Extract(args) => crate::extract::bench(args),
        BenchCmd::Sim(args) => crate::learn::bench_sim(args),
        BenchCmd::Affordance(args) => crate::learn::bench_affordance(args),
        BenchCmd::SimSpeed { scale, json } => crate::sim::bench_sim_speed(scale, json),
        BenchCmd::Infer(args) => infer(args, &|| {
            crate::alloc_count::THREAD_ALLOCATED.with(|c| c.get())
        }),
        BenchCmd::Link(args) => crate::robot::bench_link(args),
        BenchCmd::Control(args) => crate::robot::bench_control(args),
    }
}
