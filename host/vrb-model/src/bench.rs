//! `bench infer`: int8 engine vs the same network in burn f32, one thread.

use crate::ceiling::{self, Ceilings};
use crate::config::NetConfig;
use crate::int8::Int8Engine;
use crate::net::{AffordanceNet, image_tensor};
use crate::official::{CROP as OFFICIAL_CROP, OfficialNet};
use crate::official_quant::calibrate_and_build_official;
use crate::quantize::{QuantError, calibrate_and_build, values};
use burn::tensor::{Device, Tensor};
use std::collections::BTreeMap;
use std::time::Instant;
use vrb_core::affordance::Affordance;
use vrb_core::model::Model;
use vrb_core::model::format::Place;
use vrb_core::nn::Isa;
use vrb_core::stats::median;

/// Figures of one `bench infer` run.
#[derive(Clone, Debug, serde::Serialize)]
#[allow(missing_docs)]
pub struct InferBench {
    /// Configuration name.
    pub config: String,
    /// `random`, `trained` or `checkpoint` (the released network).
    pub weights: &'static str,
    /// Kernel path of the int8 engine.
    pub isa: String,
    /// Operators that run from weights laid out at load (Winograd's 3x3
    /// convolutions on AVX2: `vrb_core::nn::winograd`).
    pub winograd_layers: usize,
    /// Bytes of those weights, beside the blob.
    pub prepared_bytes: usize,
    /// Threads each int8 convolution and linear layer is split over.
    pub threads: usize,
    /// Timed runs of each engine.
    pub runs: usize,
    /// Median int8 latency, ms.
    pub int8_ms: f64,
    /// Median burn f32 latency (flex backend), ms.
    pub f32_ms: f64,
    /// Fastest int8 run, ms.
    pub int8_min_ms: f64,
    /// Fastest f32 run, ms.
    pub f32_min_ms: f64,
    /// `f32_ms / int8_ms`.
    pub speedup: f64,
    /// With `--threads` above 1: median of the same blob on one thread,
    /// timed in the same rounds, ms.
    pub one_thread_ms: Option<f64>,
    /// With `--threads` above 1: the median over rounds of one thread's
    /// time over the threads' in that round (a paired ratio: on a VM whose
    /// neighbours come and go, more stable than a ratio of medians).
    pub thread_speedup: Option<f64>,
    /// Multiply-accumulates per inference.
    pub macs: u64,
    /// Achieved int8 GMAC/s.
    pub int8_gmacs: f64,
    /// Multiply-accumulates per cycle and core the int8 path's instructions
    /// can issue at best on the widest cores ([`macs_per_cycle`]).
    pub isa_macs_per_cycle: u32,
    /// Core clock, GHz: measured ([`crate::ceiling`]) where the ceilings
    /// are, else as the OS reports it (`/proc/cpuinfo`; none elsewhere).
    pub clock_ghz: Option<f64>,
    /// This core's int8 and f32 multiply ceilings, measured (x86-64).
    pub ceilings: Option<Ceilings>,
    /// `int8_gmacs` over the ceiling: the measured one times `threads`,
    /// else `isa_macs_per_cycle * clock_ghz * threads`. Counts the direct
    /// convolution's MACs: a Winograd layer issues 16 of every 36, so the
    /// fraction may pass 1.
    pub peak_fraction: Option<f64>,
    /// Multiply-accumulates the kernels issue per inference (Winograd's
    /// layers issue fewer than `macs` counts).
    pub issued_macs: u64,
    /// `issued_macs` at the measured int8 ceiling on `threads` cores: the
    /// time these kernels would take if they did nothing but multiply.
    pub ceiling_ms: Option<f64>,
    /// `ceiling_ms / int8_ms`: the share of the run spent at the ceiling.
    pub issued_fraction: Option<f64>,
    /// Weight, parameter and table bytes in the blob.
    pub weight_bytes: usize,
    /// Blob size.
    pub blob_bytes: usize,
    pub arena_bytes: usize,
    /// Largest sum of one operator's arena inputs and output.
    pub peak_pair_bytes: usize,
    /// `arena_bytes / peak_pair_bytes`.
    pub arena_ratio: f64,
    /// Heap bytes allocated during the int8 runs (the core must not allocate).
    pub heap_bytes: u64,
    /// Worst |int8 - f32| over contact coordinates, crop pixels.
    pub contact_px_int8_vs_f32: f32,
    /// Worst |int8 - f32| over waypoint coordinates, crop pixels.
    pub waypoint_px_int8_vs_f32: f32,
    /// int8 time per operator kind, ms: the median over up to seven profiled runs.
    pub int8_ms_by_op: std::collections::BTreeMap<String, f64>,
    /// GMAC/s per operator kind that multiplies (convolutions, linear, attention).
    pub int8_gmacs_by_op: std::collections::BTreeMap<String, f64>,
    /// Time in the operators without multiply-accumulates (add, layer norm,
    /// pooling, look-up tables, soft-argmax), ms: the glue between the
    /// matrix kernels. The gathers and requantization inside those are
    /// part of their time.
    pub int8_ms_outside_mac_ops: f64,
    /// Every operator's time, in graph order: where a kernel falls short.
    pub int8_layers: Vec<LayerTime>,
    /// The int8 contact points, crop pixels.
    pub contacts: Vec<[f32; 2]>,
    /// The int8 waypoints, crop pixels.
    pub waypoints: Vec<[f32; 2]>,
}

impl InferBench {
    /// The share of the ceiling reached (the measured ceilings where there
    /// are), the MACs, and the products the kernels issue.
    fn fmt_ceiling(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let b = self;
        match (b.peak_fraction, b.clock_ghz, b.ceilings) {
            (Some(p), _, Some(c)) => writeln!(
                f,
                "  of the ceiling    {:9.1} % (measured: int8 {:.1} GMAC/s = {:.1} MACs/cycle at \
                 {:.2} GHz, x {}; f32 FMA {:.1} GMAC/s, int8/f32 {:.2})",
                p * 100.0,
                c.int8_gmacs,
                c.int8_macs_per_cycle(),
                c.clock_ghz,
                b.threads,
                c.f32_gmacs,
                c.int8_over_f32()
            )?,
            (Some(p), Some(ghz), None) => writeln!(
                f,
                "  of the ISA's peak {:9.1} % ({} MACs/cycle x {ghz:.2} GHz x {})",
                p * 100.0,
                b.isa_macs_per_cycle,
                b.threads
            )?,
            _ => {}
        }
        writeln!(f, "  MACs              {:9.1} M", b.macs as f64 / 1e6)?;
        if let (Some(ms), Some(share)) = (b.ceiling_ms, b.issued_fraction) {
            writeln!(
                f,
                "  issued MACs       {:9.1} M ({ms:.2} ms at the ceiling: {:.0} % of the run)",
                b.issued_macs as f64 / 1e6,
                share * 100.0
            )?;
        }
        Ok(())
    }
}

impl std::fmt::Display for InferBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let b = self;
        let threads = match b.threads {
            1 => "one thread".to_string(),
            n => format!("int8 on {n} threads, f32 on one"),
        };
        writeln!(
            f,
            "bench infer --config {} ({} weights, {} runs, int8 path {}, {threads})",
            b.config, b.weights, b.runs, b.isa
        )?;
        writeln!(
            f,
            "  int8 (vrb-core)   {:9.2} ms median, {:.2} min   {:.2} GMAC/s",
            b.int8_ms, b.int8_min_ms, b.int8_gmacs
        )?;
        writeln!(
            f,
            "  f32  (burn flex)  {:9.2} ms median, {:.2} min",
            b.f32_ms, b.f32_min_ms
        )?;
        writeln!(f, "  speedup           {:9.2} x", b.speedup)?;
        if let (Some(one), Some(x)) = (b.one_thread_ms, b.thread_speedup) {
            writeln!(
                f,
                "  int8 on 1 thread  {one:9.2} ms median; {} threads {x:.2} x (paired)",
                b.threads
            )?;
        }
        b.fmt_ceiling(f)?;
        writeln!(
            f,
            "  Winograd layers   {:9} ({:.1} KiB of weights laid out at load)",
            b.winograd_layers,
            b.prepared_bytes as f64 / 1024.0
        )?;
        writeln!(
            f,
            "  weights           {:9.1} KiB (blob {:.1} KiB)",
            b.weight_bytes as f64 / 1024.0,
            b.blob_bytes as f64 / 1024.0
        )?;
        writeln!(
            f,
            "  arena             {:9.1} KiB ({:.2} x the largest op's in+out, {:.1} KiB)",
            b.arena_bytes as f64 / 1024.0,
            b.arena_ratio,
            b.peak_pair_bytes as f64 / 1024.0
        )?;
        writeln!(f, "  heap in int8 runs {:9} B", b.heap_bytes)?;
        writeln!(
            f,
            "  int8 vs f32       contacts {:.3} px, waypoints {:.3} px (worst coordinate)",
            b.contact_px_int8_vs_f32, b.waypoint_px_int8_vs_f32
        )?;
        b.write_ops(f)?;
        let pts = |v: &[[f32; 2]]| {
            v.iter()
                .map(|p| format!("({:.1}, {:.1})", p[0], p[1]))
                .collect::<Vec<_>>()
                .join(" ")
        };
        writeln!(f, "  contacts (px)     {}", pts(&b.contacts))?;
        writeln!(f, "  waypoints (px)    {}", pts(&b.waypoints))
    }
}

impl InferBench {
    /// The per-operator lines: time and rate by kind, the glue, the slowest layers.
    fn write_ops(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let b = self;
        let ops: Vec<String> = b
            .int8_ms_by_op
            .iter()
            .map(|(k, v)| format!("{k} {v:.2}"))
            .collect();
        writeln!(f, "  int8 ms by op     {}", ops.join(", "))?;
        let rates: Vec<String> = b
            .int8_gmacs_by_op
            .iter()
            .map(|(k, v)| format!("{k} {v:.1}"))
            .collect();
        writeln!(f, "  GMAC/s by op      {}", rates.join(", "))?;
        writeln!(
            f,
            "  outside MAC ops   {:9.2} ms (add, norms, pools, tables)",
            b.int8_ms_outside_mac_ops
        )?;
        let mut slow: Vec<&LayerTime> = b.int8_layers.iter().collect();
        slow.sort_by(|x, y| y.ms.total_cmp(&x.ms));
        let slow: Vec<String> = slow
            .iter()
            .take(5)
            .map(|l| {
                let op = match l.winograd {
                    true => format!("{} (winograd)", l.op),
                    false => l.op.clone(),
                };
                match l.gmacs {
                    Some(r) => format!("#{} {op} {:.3} ms ({r:.1} GMAC/s)", l.index, l.ms),
                    None => format!("#{} {op} {:.3} ms", l.index, l.ms),
                }
            })
            .collect();
        writeln!(f, "  slowest layers    {}", slow.join(", "))?;
        Ok(())
    }
}

/// The most int8 multiply-accumulates per cycle and core an ISA's
/// instructions issue: AVX2 32 (a `vpmaddubsw` + `vpmaddwd` pair, 32 MACs,
/// at one pair per cycle), 256-bit VNNI 64 (`vpdpbusd`, 32 MACs, two per
/// cycle), the M4's DSP 2 (`SMLAD`), scalar 1.
pub fn macs_per_cycle(isa: Isa) -> u32 {
    match isa {
        Isa::Scalar => 1,
        Isa::Avx2 => 32,
        Isa::AvxVnni | Isa::Avx512Vnni => 64,
        Isa::Dsp => 2,
    }
}

/// The first core's clock in GHz from `/proc/cpuinfo` (Linux), if any.
pub fn clock_ghz() -> Option<f64> {
    let info = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("cpu MHz"))?;
    let mhz: f64 = line.split(':').nth(1)?.trim().parse().ok()?;
    (mhz > 0.0).then_some(mhz / 1e3)
}

/// Test card `seed` ([`vrb_core::model::card::test_card`]) of `crop` px.
pub fn demo_image(crop: usize, seed: u32) -> Vec<u8> {
    let mut v = vec![0; crop * crop * 3];
    vrb_core::model::card::test_card(crop, seed, &mut v);
    v
}

/// Which weights `bench infer` times.
pub enum Weights {
    /// A random-weight network of this configuration drawn from this seed,
    /// calibrated on test cards.
    Random(NetConfig, u64),
    /// Trained f32 weights and, when given, the int8 blob made from them
    /// (otherwise one is calibrated on test cards).
    Trained {
        /// Their configuration.
        cfg: NetConfig,
        /// The f32 network.
        net: Box<AffordanceNet>,
        /// Its `.vrbq`, if any.
        blob: Option<Vec<u8>>,
    },
    /// The released VRB network from its checkpoint, calibrated on test cards.
    Official(Box<OfficialNet>),
}

/// The f32 twin `bench infer` times beside the blob.
enum F32Net {
    Ours(Box<AffordanceNet>),
    Official(Box<OfficialNet>),
}

impl F32Net {
    /// Contacts and waypoints as crop fractions, waypoint y down.
    fn run(&self, x: Tensor<4>) -> Result<(Vec<f32>, Vec<f32>), QuantError> {
        match self {
            F32Net::Ours(net) => {
                let o = net.forward(x);
                Ok((values(o.contacts), values(o.waypoints)))
            }
            F32Net::Official(net) => net
                .fractions(x)
                .map_err(|e| QuantError::Multiplier(e.to_string())),
        }
    }
}

/// Name, crop, kind, the f32 network and its blob.
fn prepare(
    weights: Weights,
    device: &Device,
    progress: &dyn Fn(&str),
) -> Result<(String, usize, &'static str, F32Net, Vec<u8>), QuantError> {
    let calib = |crop| -> Vec<Vec<u8>> { (0..4).map(|s| demo_image(crop, s)).collect() };
    Ok(match weights {
        Weights::Random(cfg, seed) => {
            progress("building the network and calibrating");
            device.seed(seed);
            let net = AffordanceNet::new(&cfg, device);
            let blob = calibrate_and_build(&net, &cfg, &calib(cfg.crop), device)?;
            (
                cfg.name,
                cfg.crop,
                "random",
                F32Net::Ours(Box::new(net)),
                blob,
            )
        }
        Weights::Trained { cfg, net, blob } => {
            let blob = match blob {
                Some(b) => b,
                None => {
                    progress("calibrating the trained network on test cards");
                    calibrate_and_build(&net, &cfg, &calib(cfg.crop), device)?
                }
            };
            (cfg.name, cfg.crop, "trained", F32Net::Ours(net), blob)
        }
        Weights::Official(net) => {
            progress("calibrating the released network on test cards");
            let blob = calibrate_and_build_official(&net, &calib(OFFICIAL_CROP), device)
                .map_err(|e| QuantError::Multiplier(e.to_string()))?;
            let name = "official".to_string();
            (
                name,
                OFFICIAL_CROP,
                "checkpoint",
                F32Net::Official(net),
                blob,
            )
        }
    })
}

/// Time both engines on `weights`.
///
/// `heap_probe` returns the process's allocated-bytes counter (a counting
/// global allocator in the binary); it brackets the int8 runs.
pub fn bench_infer(
    weights: Weights,
    isa: Isa,
    threads: usize,
    runs: usize,
    heap_probe: &dyn Fn() -> u64,
    progress: &dyn Fn(&str),
) -> Result<InferBench, QuantError> {
    let device = Device::flex();
    let (name, crop, weights_kind, net, blob) = prepare(weights, &device, progress)?;
    let engine = Int8Engine::new(blob)
        .map_err(|e| QuantError::Rejected(format!("{e:?}")))?
        .with_isa(isa)
        .with_threads(threads)?;
    let model = engine.model();
    if model.input_size() != (crop, crop) {
        return Err(QuantError::Multiplier(format!(
            "the blob takes {:?} crops, the weights {crop} px: not made from them",
            model.input_size(),
        )));
    }
    let img = demo_image(crop, 11);

    progress("timing int8 and burn f32, interleaved");
    let x = image_tensor(&img, crop, crop, &device);
    let single = match threads {
        1 => None,
        _ => Some(
            Int8Engine::new(engine.blob().to_vec())
                .map_err(|e| QuantError::Rejected(format!("{e:?}")))?
                .with_isa(isa),
        ),
    };
    let rivals = Rivals {
        engine: &engine,
        single: single.as_ref(),
        net: &net,
    };
    let timed = time_interleaved(&rivals, &img, x, runs, heap_probe)?;
    let (t8, t32, heap_bytes) = (timed.int8_ms, timed.f32_ms, timed.heap_bytes);
    let t8_rounds = t8.clone();
    let (by_op, gmacs_by_op, layers) = profile_ops(&engine, model, &img, runs.clamp(1, 7));
    let side = crop as f32;
    let aff = Affordance::decode(&timed.raw, side, side);
    let (dc, dw) = int8_vs_f32_px(&aff, &timed.f32_out, side);
    let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let (int8_min_ms, f32_min_ms) = (min(&t8), min(&t32));
    let med = |mut v: Vec<f64>| median(&mut v).unwrap_or(f64::NAN);
    let (int8_ms, f32_ms) = (med(t8), med(t32));
    let macs = model.macs();
    let ceilings = ceiling::measure(isa);
    let clock_ghz = ceilings.map(|c| c.clock_ghz).or_else(clock_ghz);
    let ceiling_gmacs = match ceilings {
        Some(c) => Some(c.int8_gmacs),
        None => clock_ghz.map(|ghz| macs_per_cycle(isa) as f64 * ghz),
    };
    let peak_pair_bytes = peak_pair_bytes(model);
    let issued_macs: u64 = layers.iter().map(|l| l.issued_macs).sum();
    let ceiling_ms =
        ceilings.map(|c| issued_macs as f64 / (c.int8_gmacs * 1e6 * engine.threads() as f64));
    Ok(InferBench {
        config: name,
        weights: weights_kind,
        isa: format!("{isa:?}"),
        winograd_layers: layers.iter().filter(|l| l.winograd).count(),
        prepared_bytes: engine.prepared_bytes(),
        threads: engine.threads(),
        runs,
        int8_ms,
        f32_ms,
        int8_min_ms,
        f32_min_ms,
        speedup: f32_ms / int8_ms,
        one_thread_ms: single.as_ref().map(|_| med(timed.single_ms.clone())),
        thread_speedup: single.as_ref().map(|_| {
            let paired = timed.single_ms.iter().zip(&t8_rounds).map(|(a, b)| a / b);
            med(paired.collect())
        }),
        macs,
        int8_gmacs: macs as f64 / (int8_ms * 1e6),
        isa_macs_per_cycle: macs_per_cycle(isa),
        clock_ghz,
        ceilings,
        peak_fraction: ceiling_gmacs
            .map(|g| macs as f64 / (int8_ms * 1e6) / (g * engine.threads() as f64)),
        issued_macs,
        ceiling_ms,
        issued_fraction: ceiling_ms.map(|c| c / int8_ms),
        weight_bytes: model.data_bytes(),
        blob_bytes: engine.blob().len(),
        arena_bytes: model.arena_bytes(),
        peak_pair_bytes,
        arena_ratio: model.arena_bytes() as f64 / peak_pair_bytes.max(1) as f64,
        heap_bytes,
        contact_px_int8_vs_f32: dc,
        waypoint_px_int8_vs_f32: dw,
        int8_ms_outside_mac_ops: by_op
            .iter()
            .filter(|(k, _)| !gmacs_by_op.contains_key(*k))
            .map(|(_, v)| v)
            .sum(),
        int8_ms_by_op: by_op,
        int8_gmacs_by_op: gmacs_by_op,
        int8_layers: layers,
        contacts: aff.contacts.iter().map(|p| [p.x, p.y]).collect(),
        waypoints: aff.waypoints.iter().map(|p| [p.dx, p.dy]).collect(),
    })
}

/// Runs `f` with rayon confined to the calling thread, as burn's f32 twin
/// runs. Its matrix products otherwise split over rayon's global pool,
/// whose idle workers then spin on the cores the int8 threads use; and a
/// pool thread of its own would leave the caller's caches on a core it
/// may not wake on. The pool joins the calling thread once (rayon keeps
/// such a pool's registry for the thread's life).
fn on_this_thread<R: Send>(f: impl FnOnce() -> R + Send) -> Result<R, QuantError> {
    thread_local! {
        static POOL: Result<rayon::ThreadPool, String> = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .use_current_thread()
            .build()
            .map_err(|e| e.to_string());
    }
    POOL.with(|pool| match pool {
        Ok(p) => Ok(p.install(f)),
        Err(e) => Err(QuantError::Thread(e.clone())),
    })
}

/// The interleaved runs' times (ms), heap bytes the int8 runs allocated,
/// and each engine's last output.
struct Timed {
    int8_ms: Vec<f64>,
    /// The one-thread engine's, when there is one.
    single_ms: Vec<f64>,
    f32_ms: Vec<f64>,
    heap_bytes: u64,
    raw: vrb_core::model::RawOutputs,
    f32_out: (Vec<f32>, Vec<f32>),
}

/// What `bench infer` times in each round.
struct Rivals<'a> {
    /// The int8 engine on `--threads`.
    engine: &'a Int8Engine,
    /// The same blob on one thread, when `--threads` is above 1.
    single: Option<&'a Int8Engine>,
    /// Run on the calling thread alone ([`on_this_thread`]).
    net: &'a F32Net,
}

/// Interleaves the engines so all see the same machine conditions
/// (frequency, neighbours); the heap counter brackets the int8 runs only.
fn time_interleaved(
    rivals: &Rivals<'_>,
    img: &[u8],
    x: Tensor<4>,
    runs: usize,
    heap_probe: &dyn Fn() -> u64,
) -> Result<Timed, QuantError> {
    let Rivals {
        engine,
        single,
        net,
    } = *rivals;
    let f32_run = |x: Tensor<4>| on_this_thread(|| net.run(x))?;
    let ms = |e: &Int8Engine| {
        let t = Instant::now();
        let _ = e.run(img);
        t.elapsed().as_secs_f64() * 1e3
    };
    let _ = engine.run(img);
    let _ = single.map(ms);
    let _ = f32_run(x.clone())?;
    let mut single_ms = Vec::with_capacity(runs);
    let trace = std::env::var_os("VRB_BENCH_TRACE").is_some();
    let (mut t8, mut t32) = (Vec::with_capacity(runs), Vec::with_capacity(runs));
    let mut heap_bytes = 0;
    let (mut raw, mut out) = (None, None);
    for round in 0..runs {
        // The run after f32's finds the caches (L3 too) flushed: the two
        // int8 engines take that place in turn, so neither gains by order.
        let single_first = round % 2 == 1;
        if single_first {
            single_ms.extend(single.map(ms));
        }
        let heap0 = heap_probe();
        let t = Instant::now();
        let r = engine.run(img);
        let dt = t.elapsed().as_secs_f64() * 1e3;
        heap_bytes += heap_probe() - heap0;
        raw = Some(r);
        if !single_first {
            single_ms.extend(single.map(ms));
        }
        let t = Instant::now();
        // Reads both outputs back, which forces the computation.
        let o = f32_run(x.clone())?;
        let dt32 = t.elapsed().as_secs_f64() * 1e3;
        out = Some(o);
        if trace {
            eprintln!("int8 {dt:.2} ms, f32 {dt32:.2} ms");
        }
        t8.push(dt);
        t32.push(dt32);
    }
    let raw = raw
        .and_then(Result::ok)
        .ok_or_else(|| QuantError::Multiplier("int8 run failed".into()))?;
    Ok(Timed {
        int8_ms: t8,
        single_ms,
        f32_ms: t32,
        heap_bytes,
        raw,
        f32_out: out.unwrap_or_default(),
    })
}

/// The largest distance (crop pixels) between the int8 engine's contacts
/// and waypoints and the f32 network's `(contacts, waypoints)` fractions.
fn int8_vs_f32_px(aff: &Affordance, (c32, w32): &(Vec<f32>, Vec<f32>), side: f32) -> (f32, f32) {
    let mut dc = 0f32;
    for (k, p) in aff.contacts.iter().enumerate() {
        dc = dc
            .max((p.x - c32[2 * k] * side).abs())
            .max((p.y - c32[2 * k + 1] * side).abs());
    }
    let mut dw = 0f32;
    for (k, p) in aff.waypoints.iter().enumerate() {
        dw = dw
            .max((p.dx - w32[2 * k] * side).abs())
            .max((p.dy - w32[2 * k + 1] * side).abs());
    }
    (dc, dw)
}

/// The most arena bytes one operator's inputs and output take together.
fn peak_pair_bytes(model: &Model<'_>) -> usize {
    let g = model.graph();
    let bytes = |id: u16| match g.tensors[id as usize].place {
        Place::Arena(_) => g.tensors[id as usize].bytes().unwrap_or(0),
        Place::Const(_) => 0,
    };
    g.ops
        .iter()
        .map(|op| {
            let (ins, n) = op.inputs();
            ins[..n].iter().map(|&i| bytes(i)).sum::<usize>() + bytes(op.output())
        })
        .max()
        .unwrap_or(0)
}

/// One operator's int8 time: the median over the profiled runs.
#[derive(Clone, Debug, serde::Serialize)]
#[allow(missing_docs)]
pub struct LayerTime {
    /// Its place in the graph.
    pub index: usize,
    /// Its kind.
    pub op: String,
    pub macs: u64,
    /// Multiply-accumulates its kernel issues: fewer than `macs` where it
    /// runs as Winograd's.
    pub issued_macs: u64,
    pub ms: f64,
    /// Multiply-accumulates per second (operators that multiply).
    pub gmacs: Option<f64>,
    /// Whether it ran as Winograd's F(2x2, 3x3) from prepared weights.
    pub winograd: bool,
}

/// The int8 run's time per operator (up to `runs` profiled runs), and
/// summed per kind: ms (the median of each run's sum) and GMAC/s.
fn profile_ops(
    engine: &Int8Engine,
    model: &Model<'_>,
    img: &[u8],
    runs: usize,
) -> (BTreeMap<String, f64>, BTreeMap<String, f64>, Vec<LayerTime>) {
    let g = model.graph();
    let mut per_layer = vec![Vec::with_capacity(runs); g.ops.len()];
    let mut by_kind = BTreeMap::<String, Vec<f64>>::new();
    for _ in 0..runs {
        let mut run = vec![0.0; g.ops.len()];
        let mut last = Instant::now();
        let mut observe = |i: usize| {
            let now = Instant::now();
            run[i] += (now - last).as_secs_f64() * 1e3;
            last = now;
        };
        let _ = engine.run_observed(img, &mut observe);
        let mut kinds = BTreeMap::<String, f64>::new();
        for (i, t) in run.into_iter().enumerate() {
            per_layer[i].push(t);
            *kinds.entry(g.ops[i].name().to_string()).or_default() += t;
        }
        for (k, v) in kinds {
            by_kind.entry(k).or_default().push(v);
        }
    }
    let rate = |macs: u64, ms: f64| (macs > 0 && ms > 0.0).then(|| macs as f64 / (ms * 1e6));
    let layers: Vec<LayerTime> = g
        .ops
        .iter()
        .zip(per_layer)
        .enumerate()
        .map(|(index, (op, mut t))| {
            let (macs, ms) = (op.macs(&g.tensors), median(&mut t).unwrap_or(f64::NAN));
            LayerTime {
                index,
                op: op.name().to_string(),
                macs,
                issued_macs: model.issued_macs(engine.isa(), index),
                ms,
                gmacs: rate(macs, ms),
                winograd: engine.is_prepared(index),
            }
        })
        .collect();
    let mut macs = BTreeMap::<String, u64>::new();
    for l in &layers {
        *macs.entry(l.op.clone()).or_default() += l.macs;
    }
    let ms: BTreeMap<String, f64> = by_kind
        .into_iter()
        .map(|(k, mut v)| (k, median(&mut v).unwrap_or(f64::NAN)))
        .collect();
    let gmacs = ms
        .iter()
        .filter_map(|(k, &t)| Some((k.clone(), rate(*macs.get(k)?, t)?)))
        .collect();
    (ms, gmacs, layers)
}

#[cfg(test)]
mod tests {
    use super::on_this_thread;

    #[test]
    fn the_f32_twin_runs_on_the_calling_thread_alone() {
        let me = std::thread::current().id();
        for _ in 0..2 {
            // What burn's matrix products ask rayon for.
            assert_eq!(on_this_thread(rayon::current_num_threads).unwrap(), 1);
            assert_eq!(on_this_thread(|| std::thread::current().id()).unwrap(), me);
        }
    }
}
