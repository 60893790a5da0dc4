//! Instruction counts on the emulated Cortex-M4 (run under QEMU with
//! `-icount shift=0`, where time advances one step per instruction): one
//! control cycle, one `tiny` inference, and flash/RAM from the linker.
//! Prints one JSON line prefixed `BENCH ` over semihosting.
#![no_std]
#![no_main]

use core::sync::atomic::Ordering;
use cortex_m_rt::{entry, exception};
use cortex_m_semihosting::hprintln;
use vrb_core::kin::{panda, panda_ready};
use vrb_core::model::Model;
use vrb_core::model::format::Op;
use vrb_core::nn::Isa;
use vrb_core::plant::Shuttle;
use vrb_core::stats::median;
use vrb_firmware::app::{self, Arena};
use vrb_firmware::clock::{self, WRAPS};

/// SysTick period: the full 24 bits, so wraps are rare.
const PERIOD: u32 = 1 << 24;
const CYCLES: usize = 2000;

static mut ARENA: Arena = Arena([0; app::ARENA_BYTES]);
/// The model slot, loaded in place as the firmware loads it.
static mut MODEL: Model<'static> = Model::empty();
static mut SAMPLES: [u32; CYCLES] = [0; CYCLES];

unsafe extern "C" {
    static __sidata: u32;
    static __sdata: u32;
    static __edata: u32;
    static __sheap: u32;
    static _stack_start: u32;
}

const PAINT: u32 = 0xC0FF_EE11;

fn addr(p: &u32) -> usize {
    p as *const u32 as usize
}

/// Fills the unused RAM between the statics and the current stack with a pattern.
fn paint_stack() -> (usize, usize) {
    // SAFETY: linker symbols; only their addresses are used.
    let (lo, top) = unsafe { (addr(&__sheap), addr(&_stack_start)) };
    let sp = cortex_m::register::msp::read() as usize;
    let mut a = lo;
    while a + 4 < sp - 256 {
        // SAFETY: [lo, sp - 256) is RAM no one uses: above the statics, below the live stack.
        unsafe { core::ptr::write_volatile(a as *mut u32, PAINT) };
        a += 4;
    }
    (lo, top)
}

fn stack_used(lo: usize, top: usize) -> usize {
    let mut a = lo;
    // SAFETY: reading back the painted range.
    while a < top && unsafe { core::ptr::read_volatile(a as *const u32) } == PAINT {
        a += 4;
    }
    top - a
}

/// Instructions per SysTick count, from a loop of known length (2 per turn).
fn calibrate() -> f32 {
    let n: u32 = 200_000;
    let t0 = clock::now(PERIOD);
    // SAFETY: a register-only countdown loop.
    unsafe {
        core::arch::asm!("2:", "subs {0}, {0}, #1", "bne 2b", inout(reg) n => _, options(nomem, nostack));
    }
    let t1 = clock::now(PERIOD);
    (2 * n) as f32 / (t1 - t0).max(1) as f32
}

/// Median and largest instructions of a full Cartesian control cycle (FK,
/// Jacobian, interpolation, impedance with nullspace, limits) on the simulated
/// arm, a waypoint always running.
#[inline(never)]
fn bench_control(ipc: f32, overhead: u64) -> (f32, f32) {
    let mut sh = Shuttle::new(panda(), panda_ready());
    // SAFETY: the only reference to SAMPLES.
    let samples = unsafe { &mut *core::ptr::addr_of_mut!(SAMPLES) };
    for slot in samples.iter_mut() {
        let s = sh.next_state();
        let t0 = clock::now(PERIOD);
        let out = sh.ctrl.step(&s);
        let t1 = clock::now(PERIOD);
        *slot = (t1 - t0).saturating_sub(overhead) as u32;
        sh.finish(&out);
    }
    let max = samples.iter().copied().max().unwrap_or(0);
    (median(samples).unwrap_or(0) as f32 * ipc, max as f32 * ipc)
}

/// Instructions per MAC of the DSP 3 x 1 multiply-accumulate alone (with its
/// patch reordering) on a 3x3x64 -> 64 convolution's shape, 32 pixels.
#[inline(never)]
fn bench_kernel(ipc: f32) -> f32 {
    const NP: usize = 32;
    const LEN: usize = 576;
    const COUT: usize = 64;
    // SAFETY: the only reference to ARENA at this point; 80 KiB of its 96 are used.
    let arena = unsafe { &mut (*core::ptr::addr_of_mut!(ARENA)).0 };
    let (p, rest) = arena.split_at_mut(NP * LEN * 2);
    let (w, rest) = rest.split_at_mut(COUT * LEN);
    let (a, _) = rest.split_at_mut(NP * COUT * 4);
    let (p, w, a): (&mut [i16], &[i8], &mut [i32]) = (
        bytemuck_i16(p),
        // SAFETY: i8 and u8 have the same layout.
        unsafe { core::slice::from_raw_parts(w.as_ptr() as *const i8, w.len()) },
        bytemuck_i32(a),
    );
    let wsum = [0i32; COUT];
    let t0 = clock::now(PERIOD);
    let r = vrb_core::nn::dot::mac_rows(Isa::Dsp, p, NP, LEN, 0, w, &wsum, COUT, a);
    let t1 = clock::now(PERIOD);
    if r.is_err() {
        return 0.0;
    }
    (t1 - t0) as f32 * ipc / (NP * LEN * COUT) as f32
}

fn bytemuck_i16(b: &mut [u8]) -> &mut [i16] {
    // SAFETY: the arena is 16-byte aligned and the split points are even.
    unsafe { core::slice::from_raw_parts_mut(b.as_mut_ptr() as *mut i16, b.len() / 2) }
}

fn bytemuck_i32(b: &mut [u8]) -> &mut [i32] {
    // SAFETY: the arena is 16-byte aligned and the split points are multiples of 4.
    unsafe { core::slice::from_raw_parts_mut(b.as_mut_ptr() as *mut i32, b.len() / 4) }
}

/// Most operator kinds the breakdown holds (the core has 12).
const KINDS: usize = 16;

/// Per operator kind: name, instructions, MACs. A static, so the
/// instrumentation adds nothing to the stack it measures.
static mut BY_OP: heapless::Vec<(&str, f32, u64), KINDS> = heapless::Vec::new();

/// Most layers with multiply-accumulates the per-layer list holds (tiny has 32).
const MAC_LAYERS: usize = 64;

/// Per layer with multiply-accumulates, in graph order: name, instructions,
/// MACs. A static for the same reason as [`BY_OP`].
static mut LAYERS: heapless::Vec<(&str, f32, u64), MAC_LAYERS> = heapless::Vec::new();

/// One inference's figures: the whole and the convolution layers.
struct InferenceFigures {
    insns: f32,
    macs: u64,
    conv_insns: f32,
    conv_macs: u64,
}

/// Adds `insns` and `macs` to operator kind `name`.
fn add_to_kind(
    by_op: &mut heapless::Vec<(&'static str, f32, u64), KINDS>,
    name: &'static str,
    insns: f32,
    macs: u64,
) {
    if let Some(k) = by_op.iter_mut().find(|k| k.0 == name) {
        k.1 += insns;
        k.2 += macs;
    } else {
        let _ = by_op.push((name, insns, macs));
    }
}

/// `[{"op":..,"insns":..,"macs":..},...]`.
fn layers_json(layers: &[(&str, f32, u64)]) -> heapless::String<4096> {
    use core::fmt::Write;
    let mut out = heapless::String::new();
    let _ = out.push('[');
    for (i, (name, insns, macs)) in layers.iter().enumerate() {
        let sep = if i == 0 { "" } else { "," };
        let _ = write!(
            out,
            "{sep}{{\"op\":\"{name}\",\"insns\":{insns},\"macs\":{macs}}}"
        );
    }
    let _ = out.push(']');
    out
}

/// `{"conv2d":{"insns":..,"macs":..},...}`.
fn by_op_json(by_op: &[(&str, f32, u64)]) -> heapless::String<1024> {
    use core::fmt::Write;
    let mut out = heapless::String::new();
    let _ = out.push('{');
    for (i, (name, insns, macs)) in by_op.iter().enumerate() {
        let sep = if i == 0 { "" } else { "," };
        let _ = write!(out, "{sep}\"{name}\":{{\"insns\":{insns},\"macs\":{macs}}}");
    }
    let _ = out.push('}');
    out
}

/// Instructions of one tiny inference (DSP path), its MACs, the same for
/// the convolution layers alone and per operator kind.
#[inline(never)]
fn bench_inference(ipc: f32) -> InferenceFigures {
    let mut fig = InferenceFigures {
        insns: 0.0,
        macs: 0,
        conv_insns: 0.0,
        conv_macs: 0,
    };
    // SAFETY: the only reference to BY_OP, taken once here.
    let by_op = unsafe { &mut *core::ptr::addr_of_mut!(BY_OP) };
    // SAFETY: the only reference to LAYERS, taken once here.
    let layers = unsafe { &mut *core::ptr::addr_of_mut!(LAYERS) };
    // SAFETY: the only reference to MODEL, taken once here.
    let slot = unsafe { &mut *core::ptr::addr_of_mut!(MODEL) };
    if slot.load_into(vrb_firmware::BLOB).is_err() {
        return fig;
    }
    let model = &*slot;
    let (w, h) = model.input_size();
    let image = vrb_firmware::EXPECT.get(..w * h * 3).unwrap_or(&[]);
    // SAFETY: the only reference to ARENA, taken once here.
    let arena = unsafe { &mut (*core::ptr::addr_of_mut!(ARENA)).0 };
    let (ops, tensors) = (&model.graph().ops, &model.graph().tensors);
    let isa = if Isa::Dsp.available() {
        Isa::Dsp
    } else {
        Isa::Scalar
    };
    let mut last = clock::now(PERIOD);
    let start = last;
    let r = model.run_observed(isa, image, arena, &mut |i| {
        let now = clock::now(PERIOD);
        if let Some(op) = ops.get(i) {
            let (insns, macs) = ((now - last) as f32 * ipc, op.macs(tensors));
            add_to_kind(by_op, op.name(), insns, macs);
            if macs > 0 {
                let _ = layers.push((op.name(), insns, macs));
            }
            if matches!(
                op,
                Op::Conv2d(_) | Op::DepthwiseConv2d(_) | Op::ConvTranspose2d(_)
            ) {
                fig.conv_insns += insns;
                fig.conv_macs += macs;
            }
        }
        last = clock::now(PERIOD);
    });
    fig.insns = (clock::now(PERIOD) - start) as f32 * ipc;
    fig.macs = model.macs();
    if r.is_err() {
        hprintln!("inference failed: {:?}", r.err());
    }
    fig
}

/// Everything the `BENCH` line reports.
struct Report {
    ipc: f32,
    cycle: (f32, f32),
    fig: InferenceFigures,
    kernel_ipm: f32,
    stacks: (usize, usize),
}

/// Prints the `BENCH` line (its own frame, after the stack was measured).
#[inline(never)]
fn print_report(r: &Report) {
    let (ipc, (insns_cycle, insns_cycle_max), kernel_ipm) = (r.ipc, r.cycle, r.kernel_ipm);
    let (stack_control, stack_inference) = r.stacks;
    let (insns_inf, macs, conv_insns, conv_macs) =
        (r.fig.insns, r.fig.macs, r.fig.conv_insns, r.fig.conv_macs);
    // SAFETY: read once, after the inference wrote it.
    let by_op = by_op_json(unsafe { &*core::ptr::addr_of!(BY_OP) });
    // SAFETY: read once, after the inference wrote it.
    let layers = layers_json(unsafe { &*core::ptr::addr_of!(LAYERS) });
    // SAFETY: linker symbols; only their addresses are used.
    let (flash, ram) = unsafe {
        let data = addr(&__edata) - addr(&__sdata);
        (addr(&__sidata) + data, addr(&__sheap) - 0x2000_0000)
    };
    let stack = stack_control.max(stack_inference);
    hprintln!(
        "BENCH {{\"insns_per_count\":{},\"insns_per_cycle\":{},\"insns_per_cycle_max\":{},\"cycles\":{},\"insns_per_inference\":{},\"macs\":{},\"insns_per_mac\":{},\"conv_macs\":{},\"conv_insns_per_mac\":{},\"flash_bytes\":{},\"ram_bytes\":{},\"stack_bytes\":{},\"stack_control_bytes\":{},\"stack_inference_bytes\":{},\"kernel_insns_per_mac\":{},\"by_op\":{},\"layers\":{}}}",
        ipc,
        insns_cycle,
        insns_cycle_max,
        CYCLES,
        insns_inf,
        macs,
        if macs > 0 {
            insns_inf / macs as f32
        } else {
            0.0
        },
        conv_macs,
        if conv_macs > 0 {
            conv_insns / conv_macs as f32
        } else {
            0.0
        },
        flash,
        ram,
        stack,
        stack_control,
        stack_inference,
        kernel_ipm,
        by_op,
        layers
    );
}

#[entry]
fn main() -> ! {
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        loop {
            cortex_m::asm::wfi();
        }
    };
    clock::start(&mut cp.SYST, PERIOD);
    let ipc = calibrate();
    // What reading the clock twice costs, subtracted from every sample.
    let t0 = clock::now(PERIOD);
    let overhead = clock::now(PERIOD) - t0;
    let kernel_ipm = bench_kernel(ipc);
    // Each part's peak stack, painted afresh before it runs.
    let (lo, top) = paint_stack();
    let (insns_cycle, insns_cycle_max) = bench_control(ipc, overhead);
    let stack_control = stack_used(lo, top);
    let (lo, top) = paint_stack();
    let fig = bench_inference(ipc);
    let stack_inference = stack_used(lo, top);
    print_report(&Report {
        ipc,
        cycle: (insns_cycle, insns_cycle_max),
        fig,
        kernel_ipm,
        stacks: (stack_control, stack_inference),
    });
    vrb_firmware::semihost::exit(true)
}

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Release);
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    vrb_firmware::semihost::panic(info)
}
