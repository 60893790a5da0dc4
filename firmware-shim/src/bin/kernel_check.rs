//! On the Cortex-M4 (under QEMU): the DSP (SMLAD) path gives exactly the
//! scalar path's integers, for the shared multiply-accumulate and for a whole
//! model in flash; prints the outputs and exits 0, or 1 on any difference.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use cortex_m_semihosting::hprintln;
use vrb_core::model::Model;
use vrb_core::nn::Isa;
use vrb_core::nn::dot::{mac_rows, weight_sums};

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

#[entry]
fn main() -> ! {
    let mut rng = Lcg(12345);
    let mut ok = Isa::Dsp.available() && check_mac(&mut rng);
    hprintln!(
        "dsp path compiled in: {}; mac_rows scalar == dsp: {}",
        Isa::Dsp.available(),
        ok
    );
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
