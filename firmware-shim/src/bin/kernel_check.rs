//! On the Cortex-M4 (under QEMU): the DSP (SMLAD) path gives exactly the
//! scalar path's integers, for the shared multiply-accumulate and for a whole
//! model in flash; prints the outputs and exits 0, or 1 on any difference.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use cortex_m_semihosting::hprintln;
use vrb_core::model::Model;
use vrb_core::nn::conv2d::{ConvArgs, conv2d_s8, conv2d_scratch_len};
use vrb_core::nn::dot::{mac_rows, weight_sums};
use vrb_core::nn::window::{Dims, Window};
use vrb_core::nn::{Act, ChannelParams, Isa};

static BLOB: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/model.vrbq"));

/// Arena for the model, 16-byte aligned.
#[repr(C, align(16))]
struct Arena([u8; 1 << 20]);
static mut ARENA: Arena = Arena([0; 1 << 20]);

struct Lcg(u32);
impl Lcg {
    fn next(&mut self) -> u32 {
        self.0 = self.0.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        self.0 >> 8
    }
    fn range(&mut self, lo: i32, hi: i32) -> i32 {
        lo + (self.next() % (hi - lo + 1) as u32) as i32
    }
}

fn check_mac(rng: &mut Lcg) -> bool {
    let mut patches = [0i16; 7 * 75];
    let mut weights = [0i8; 9 * 75];
    let (mut a, mut b) = ([0i32; 63], [0i32; 63]);
    let mut wsum = [0i32; 9];
    for len in [1usize, 3, 4, 5, 16, 37, 75] {
        // Every tile the DSP path has: 3 x 1, 2 x 1, 1 x 1, and their mixes.
        for &(np, cout) in &[
            (1usize, 1usize),
            (2, 3),
            (3, 2),
            (4, 9),
            (5, 4),
            (6, 1),
            (7, 9),
        ] {
            let zp = rng.range(-128, 127);
            for p in patches[..np * len].iter_mut() {
                *p = (rng.range(-128, 127) - zp) as i16;
            }
            for w in weights[..cout * len].iter_mut() {
                *w = rng.range(-127, 127) as i8;
            }
            weight_sums(&weights[..cout * len], len, &mut wsum[..cout]);
            let w = &weights[..cout * len];
            let run = |isa, out: &mut [i32]| {
                let p = &mut patches.clone();
                mac_rows(isa, p, np, len, zp, w, &wsum, cout, out)
            };
            let (ok1, ok2) = (run(Isa::Scalar, &mut a), run(Isa::Dsp, &mut b));
            if ok1.is_err() || ok2.is_err() || a[..np * cout] != b[..np * cout] {
                hprintln!("mac_rows differs: len {} np {} cout {}", len, np, cout);
                return false;
            }
        }
    }
    true
}

/// Convolutions through the interleaved groups, DSP against scalar: odd
/// and even quad counts, one quad (the per-channel path), padded rows
/// (3 and 10 channels), ReLU and none, the zero point gathered or folded;
/// then transposed ones (4 x 4, stride 2): phase groups whose taps run in
/// one kernel (32 and 16 channels), by channel (8) and tap by tap (3
/// columns a phase).
fn check_conv(rng: &mut Lcg) -> bool {
    // (h, w, cin, k, stride, pad, cout); odd indices without an activation:
    // those fold the requantization into the kernel, and the last two of
    // the forward ones (many pixels for few channels) also the input zero
    // point into the bias.
    const FORWARD: [(u16, u16, u16, u8, u8, u8, u16); 10] = [
        (6, 7, 4, 3, 1, 1, 5),
        (7, 7, 12, 3, 2, 1, 9),
        (5, 5, 8, 1, 1, 0, 16),
        (4, 6, 4, 1, 1, 0, 3),
        (12, 12, 3, 7, 2, 3, 16),
        (6, 6, 16, 3, 1, 1, 7),
        (5, 9, 10, 3, 1, 1, 2),
        (12, 12, 3, 7, 2, 3, 2),
        (5, 5, 4, 3, 1, 1, 4),
        (10, 10, 8, 3, 1, 1, 3),
    ];
    const TRANSPOSED: [(u16, u16, u16, u8, u8, u8, u16); 4] = [
        (3, 5, 32, 4, 2, 1, 8),
        (6, 6, 16, 4, 2, 1, 4),
        (4, 4, 8, 4, 2, 1, 3),
        (3, 3, 64, 4, 2, 1, 5),
    ];
    let forward = FORWARD.iter().map(|&s| (s, false));
    let transposed = TRANSPOSED.iter().map(|&s| (s, true));
    for (i, (shape, up)) in forward.chain(transposed).enumerate() {
        if !conv_agrees(rng, shape, up, i % 2 == 0) {
            hprintln!("conv2d differs: shape {} (transposed: {})", i, up);
            return false;
        }
    }
    true
}

/// One convolution (`up`: transposed) of `shape` on random data, DSP
/// against scalar.
fn conv_agrees(
    rng: &mut Lcg,
    (h, w, cin, k, st, pad, cout): (u16, u16, u16, u8, u8, u8, u16),
    up: bool,
    relu: bool,
) -> bool {
    use vrb_core::nn::conv_transpose2d::{conv_transpose_scratch_len, conv_transpose2d_s8};
    static mut BUFS: ([i8; 4096], [i8; 16 * 7 * 7 * 16], [i8; 4096], [i8; 4096]) =
        ([0; 4096], [0; 16 * 7 * 7 * 16], [0; 4096], [0; 4096]);
    static mut SCRATCH: [i32; 1 << 14] = [0; 1 << 14];
    // SAFETY: the only references to BUFS and SCRATCH, one call at a time.
    let (input, weights, a, b) = unsafe { &mut *core::ptr::addr_of_mut!(BUFS) };
    // SAFETY: as above.
    let scratch = unsafe { &mut *core::ptr::addr_of_mut!(SCRATCH) };
    let mut params = [0u8; 12 * 16];
    let win = Window::square(k, st, pad);
    let out = if up {
        win.transpose_out(h, w)
    } else {
        win.forward_out(h, w)
    };
    let Ok((oh, ow)) = out else {
        return false;
    };
    let (d, o) = (Dims::new(h, w, cin), Dims::new(oh as u16, ow as u16, cout));
    let n_in = h as usize * w as usize * cin as usize;
    let n_w = cout as usize * (k as usize).pow(2) * cin as usize;
    let n_out = oh * ow * cout as usize;
    if n_in > input.len() || n_w > weights.len() || n_out > a.len() {
        return false;
    }
    input[..n_in]
        .iter_mut()
        .for_each(|x| *x = rng.range(-128, 127) as i8);
    weights[..n_w]
        .iter_mut()
        .for_each(|x| *x = rng.range(-127, 127) as i8);
    for ch in params[..12 * cout as usize].chunks_exact_mut(12) {
        let m0 = rng.range(1 << 30, i32::MAX);
        let words = [rng.range(-3000, 3000), m0, rng.range(-14, -6)];
        for (dst, v) in ch.chunks_exact_mut(4).zip(words) {
            dst.copy_from_slice(&v.to_le_bytes());
        }
    }
    let Ok(cp) = ChannelParams::new(&params[..12 * cout as usize]) else {
        return false;
    };
    let args = ConvArgs {
        input: d,
        output: o,
        window: win,
        in_zp: rng.range(-128, 127),
        out_zp: rng.range(-20, 20),
        params: cp,
        act: if relu { Act::relu(-5) } else { Act::NONE },
    };
    let (x, wq) = (&input[..n_in], &weights[..n_w]);
    let mut run = |isa, out: &mut [i8]| {
        if up {
            let len = conv_transpose_scratch_len(d, &win, o);
            conv_transpose2d_s8(isa, &args, x, wq, out, &mut scratch[..len])
        } else {
            let len = conv2d_scratch_len(d, &win, o);
            conv2d_s8(isa, &args, x, wq, out, &mut scratch[..len])
        }
    };
    let (s, v) = (
        run(Isa::Scalar, &mut a[..n_out]),
        run(Isa::Dsp, &mut b[..n_out]),
    );
    s.is_ok() && v.is_ok() && a[..n_out] == b[..n_out]
}

#[entry]
fn main() -> ! {
    let mut rng = Lcg(12345);
    let mut ok = Isa::Dsp.available() && check_mac(&mut rng);
    let conv = check_conv(&mut rng);
    hprintln!(
        "dsp path compiled in: {}; mac_rows scalar == dsp: {}; conv2d scalar == dsp: {}",
        Isa::Dsp.available(),
        ok,
        conv
    );
    ok &= conv;
    match Model::load(BLOB) {
        Err(e) => {
            hprintln!("model blob rejected ({} bytes): {:?}", BLOB.len(), e);
            ok = false;
        }
        Ok(model) => {
            let (w, h) = model.input_size();
            // SAFETY: the only reference to ARENA, taken once in main.
            let arena = unsafe { &mut (*core::ptr::addr_of_mut!(ARENA)).0 };
            let mut image = [0u8; 96 * 96 * 3];
            let n = (w * h * 3).min(image.len());
            for (i, px) in image[..n].iter_mut().enumerate() {
                *px = (i * 7 % 251) as u8;
            }
            let s = model.run(Isa::Scalar, &image[..n], arena);
            let d = model.run(Isa::Dsp, &image[..n], arena);
            match (s, d) {
                (Ok(s), Ok(d)) => {
                    hprintln!(
                        "model {}: {} MACs, arena {} B, contacts {:?}",
                        model.graph().name,
                        model.macs(),
                        model.arena_bytes(),
                        s.contacts.as_slice()
                    );
                    if s != d {
                        hprintln!("model outputs differ between scalar and dsp");
                        ok = false;
                    }
                }
                (s, d) => {
                    hprintln!("model run failed: {:?} / {:?}", s.err(), d.err());
                    ok = false;
                }
            }
        }
    }
    hprintln!("kernel check {}", if ok { "passed" } else { "FAILED" });
    vrb_firmware::semihost::exit(ok)
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    vrb_firmware::semihost::panic(info)
}
