//! Blob round trip and rejection of every kind of damage.

use vrb_core::fixed::Multiplier;
use vrb_core::model::bind::Fault;
use vrb_core::model::format::*;
use vrb_core::model::workers::{Job, Share, Workers};
use vrb_core::model::write::{GraphBuilder, decode_parts, encode_blob};
use vrb_core::model::{LoadError, Model, RunError};
use vrb_core::nn::add::AddArgs;
use vrb_core::nn::softmax::{DEFAULT_EXP_RANGE, exp_table_bytes};
use vrb_core::nn::window::{Dims, Window};
use vrb_core::nn::{Act, Isa, encode_channel_params};
use vrb_core::quant::QParams;

fn q(scale: f32, zero_point: i32) -> QParams {
    QParams { scale, zero_point }
}

fn params(n: usize, seed: i32) -> Vec<u8> {
    let p: Vec<_> = (0..n)
        .map(|i| {
            (
                (i as i32 * 37 + seed) % 200 - 100,
                Multiplier::from_f64(0.004 + i as f64 * 1e-4).unwrap(),
            )
        })
        .collect();
    encode_channel_params(&p)
}

fn weights(n: usize, seed: u32) -> Vec<i8> {
    (0..n as u32)
        .map(|i| ((i.wrapping_mul(2654435761).wrapping_add(seed) >> 13) % 255) as i32 as i8)
        .map(|v| v.max(-127))
        .collect()
}

/// A small graph using most operators: conv, max pool, residual add, a 1x1
/// conv to heatmaps, soft-argmax, global pooling and an int32 linear head.
fn tiny_blob() -> Vec<u8> {
    let mut g = GraphBuilder::new("test");
    let a = q(0.05, -3);
    let input = g.tensor(Dims::new(8, 8, 3), DType::I8, q(0.02, 0));
    let lut: Vec<u8> = (0..768).map(|i| ((i % 256) - 128) as i8 as u8).collect();
    let lut = g.section(&lut);
    let c1 = g.tensor(Dims::new(8, 8, 6), DType::I8, a);
    let (w, p) = (g.section_i8(&weights(6 * 27, 1)), g.section(&params(6, 3)));
    g.push(Op::Conv2d(ConvOp {
        input,
        output: c1,
        weights: w,
        params: p,
        window: Window::square(3, 1, 1),
        act: Act::relu(-3),
        scratch: 0,
    }));
    let mp = g.tensor(Dims::new(4, 4, 6), DType::I8, a);
    g.push(Op::MaxPool {
        input: c1,
        output: mp,
        window: Window::square(2, 2, 0),
        act: Act::NONE,
    });
    let bias = g.constant(Dims::new(4, 4, 6), q(0.03, 1), &weights(96, 7));
    let sum = g.tensor(Dims::new(4, 4, 6), DType::I8, q(0.07, -10));
    g.push(Op::Add {
        a: mp,
        b: bias,
        output: sum,
        args: AddArgs::from_scales(0.05, -3, 0.03, 1, 0.07, -10, Act::NONE).unwrap(),
    });
    let heat = g.tensor(Dims::new(4, 4, 2), DType::I8, q(0.1, 0));
    let (w, p) = (g.section_i8(&weights(12, 2)), g.section(&params(2, 5)));
    g.push(Op::Conv2d(ConvOp {
        input: sum,
        output: heat,
        weights: w,
        params: p,
        window: Window::square(1, 1, 0),
        act: Act::NONE,
        scratch: 0,
    }));
    let contacts = g.tensor(Dims::new(1, 2, 2), DType::I32, q(1.0 / 65536.0, 0));
    let table = g.section(&exp_table_bytes(DEFAULT_EXP_RANGE / 255.0));
    g.push(Op::SoftArgmax {
        input: heat,
        output: contacts,
        mult: Multiplier::from_f64(2.0).unwrap(),
        table,
    });
    let pooled = g.tensor(Dims::new(1, 1, 6), DType::I8, q(0.07, -10));
    g.push(Op::GlobalAvgPool {
        input: sum,
        output: pooled,
        mult: Multiplier::from_f64(1.0 / 16.0).unwrap(),
        scratch: 0,
    });
    let wp = g.tensor(Dims::new(1, 1, 4), DType::I32, q(0.01, 0));
    let (w, p) = (g.section_i8(&weights(24, 3)), g.section(&params(4, 9)));
    g.push(Op::Linear {
        input: pooled,
        output: wp,
        weights: w,
        params: p,
        act: Act::NONE,
        scratch: 0,
    });
    g.finish(InputSpec { tensor: input, lut }, contacts, wp)
        .unwrap()
}

fn image() -> Vec<u8> {
    (0..8 * 8 * 3).map(|i| (i * 7 % 256) as u8).collect()
}

fn run(blob: &[u8], isa: Isa) -> vrb_core::model::RawOutputs {
    let m = Model::load(blob).unwrap();
    let mut arena = vec![0u32; m.arena_bytes().div_ceil(4)];
    m.run(isa, &image(), bytemuck::cast_slice_mut(&mut arena))
        .unwrap()
}

#[test]
fn round_trip_and_paths_agree() {
    let blob = tiny_blob();
    let a = run(&blob, Isa::Scalar);
    for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
        assert_eq!(run(&blob, isa), a, "{isa:?}");
    }
    assert_eq!(a.contacts.len(), 2);
    assert_eq!(a.waypoints.len(), 4);
    for c in &a.contacts {
        assert!((0..=65536).contains(&c[0]) && (0..=65536).contains(&c[1]));
    }
    // Deterministic: the same blob written twice is byte-identical.
    assert_eq!(blob, tiny_blob());
}

/// Runs the shares of an operator last to first on this thread, counting
/// them and those cut by channel.
struct Backwards {
    n: usize,
    shares: std::cell::Cell<usize>,
    by_channel: std::cell::Cell<usize>,
}

impl Backwards {
    fn new(n: usize) -> Self {
        Self {
            n,
            shares: Default::default(),
            by_channel: Default::default(),
        }
    }
}

impl Workers for Backwards {
    fn count(&self, _: u64) -> usize {
        self.n
    }

    fn run(&self, shares: &mut [Share<'_>], job: &Job<'_>) -> Result<(), vrb_core::nn::NnError> {
        self.shares.set(self.shares.get() + shares.len());
        let by_channel = shares.iter().filter(|s| s.cols.is_some()).count();
        self.by_channel.set(self.by_channel.get() + by_channel);
        shares.iter_mut().rev().try_for_each(job)
    }
}

#[test]
fn operators_cut_into_shares_give_bit_identical_outputs() {
    let trained = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../fixtures/models/tiny/model.vrbq"
    );
    let trained = std::fs::read(trained).unwrap();
    for (blob, has_wide_layers) in [(tiny_blob(), false), (trained, true)] {
        let m = Model::load(&blob).unwrap();
        let (w, h) = m.input_size();
        let img: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect();
        let mut arena = vec![0u32; m.arena_bytes().div_ceil(4)];
        let arena: &mut [u8] = bytemuck::cast_slice_mut(&mut arena);
        let whole = m.run(Isa::Scalar, &img, arena).unwrap();
        for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
            for n in [2, 3, 7] {
                let workers = Backwards::new(n);
                let mut spare = vec![0i32; (n - 1) * m.share_scratch_words()];
                arena.fill(0x5a);
                let cut = m
                    .run_split(isa, &img, arena, &workers, &mut spare, &mut |_| {})
                    .unwrap();
                assert_eq!(cut, whole, "{isa:?}, {n} shares");
                assert!(workers.shares.get() >= 2 * n, "{isa:?}: operators were cut");
                if n == 2 && has_wide_layers {
                    // The 9-token linear layers: half the features each.
                    assert!(workers.by_channel.get() >= 2, "{isa:?}: cut by channel");
                }
            }
        }
    }
}

#[test]
fn without_spare_scratch_operators_run_whole() {
    let blob = tiny_blob();
    let m = Model::load(&blob).unwrap();
    let mut arena = vec![0u32; m.arena_bytes().div_ceil(4)];
    let workers = Backwards::new(4);
    let out = m
        .run_split(
            Isa::Scalar,
            &image(),
            bytemuck::cast_slice_mut(&mut arena),
            &workers,
            &mut [],
            &mut |_| {},
        )
        .unwrap();
    assert_eq!(out, run(&blob, Isa::Scalar));
    assert_eq!(workers.shares.get(), 0);
}

#[test]
fn truncation_is_an_error_at_every_length() {
    let blob = tiny_blob();
    for n in 0..blob.len() {
        assert!(
            Model::load(&blob[..n]).is_err(),
            "prefix of {n} bytes loaded"
        );
    }
}

#[test]
fn bit_flips_are_rejected() {
    let blob = tiny_blob();
    for i in (0..blob.len()).step_by(3) {
        for bit in [0, 3, 7] {
            let mut b = blob.clone();
            b[i] ^= 1 << bit;
            let r = Model::load(&b);
            assert!(r.is_err(), "flip at byte {i} bit {bit} loaded");
        }
    }
}

#[test]
fn version_and_magic() {
    let mut blob = tiny_blob();
    blob[0] = b'X';
    assert_eq!(Model::load(&blob).unwrap_err(), LoadError::BadMagic);
    let mut blob = tiny_blob();
    let other = vrb_core::model::format::FORMAT_VERSION as u8 + 1;
    blob[4] = other; // postcard varint of the version
    assert_eq!(
        Model::load(&blob).unwrap_err(),
        LoadError::UnsupportedVersion(other as u16)
    );
    let mut blob = tiny_blob();
    let n = blob.len();
    blob[n - 1] ^= 0xff;
    assert!(matches!(
        Model::load(&blob).unwrap_err(),
        LoadError::CrcMismatch { .. }
    ));
}

/// Rewrite the graph with a valid CRC so the semantic checks are what reject it.
fn rewrite(edit: impl FnOnce(&mut Graph)) -> Result<(), LoadError> {
    let blob = tiny_blob();
    let (mut graph, data) = decode_parts(&blob).unwrap();
    edit(&mut graph);
    let data = data.to_vec();
    let out = encode_blob(&graph, &data).unwrap();
    Model::load(&out).map(|_| ())
}

#[test]
fn a_multiplier_that_is_not_normalised_is_rejected_at_load() {
    for m0 in [1, -7, i32::MIN, (1 << 30) - 1] {
        let r = rewrite(|g| {
            if let Op::Add { args, .. } = &mut g.ops[2] {
                args.out_mult = Multiplier { m0, shift: 30 };
            }
        });
        assert!(
            matches!(r, Err(LoadError::Op { index: 2, .. })),
            "m0 {m0}: {r:?}"
        );
    }
    assert_eq!(rewrite(|_| {}), Ok(()));
}

#[test]
fn a_blob_asking_for_more_work_than_the_cap_is_rejected() {
    // The first convolution's output made 60000 x 60000: 5.8e11 MACs.
    let r = rewrite(|g| g.tensors[1].dims = Dims::new(60000, 60000, 6));
    match r {
        Err(LoadError::TooMuchWork { macs }) => assert!(macs > vrb_core::model::MAX_MACS),
        other => panic!("{other:?}"),
    }
}

#[test]
fn bad_offsets_and_shapes_are_named() {
    assert_eq!(
        rewrite(|g| g.tensors[1].place = Place::Arena(g.arena_bytes)),
        Err(LoadError::Tensor {
            index: 1,
            fault: Fault::ArenaOutOfRange
        })
    );
    assert_eq!(
        rewrite(|g| g.tensors[1].place = Place::Arena(8)),
        Err(LoadError::Tensor {
            index: 1,
            fault: Fault::Misaligned
        })
    );
    assert_eq!(
        rewrite(|g| if let Op::Conv2d(c) = &mut g.ops[0] {
            c.weights.offset = 1 << 30
        }),
        Err(LoadError::Op {
            index: 0,
            fault: Fault::SectionOutOfRange
        })
    );
    assert_eq!(
        rewrite(|g| if let Op::Conv2d(c) = &mut g.ops[0] {
            c.weights.len -= 1
        }),
        Err(LoadError::Op {
            index: 0,
            fault: Fault::Kernel(vrb_core::nn::NnError::BufferSize)
        })
    );
    assert_eq!(
        rewrite(|g| if let Op::MaxPool { window, .. } = &mut g.ops[1] {
            window.stride_h = 0
        }),
        Err(LoadError::Op {
            index: 1,
            fault: Fault::Kernel(vrb_core::nn::NnError::Param)
        })
    );
    assert_eq!(
        rewrite(|g| g.tensors[1].dims.h = 5),
        Err(LoadError::Op {
            index: 0,
            fault: Fault::Kernel(vrb_core::nn::NnError::Shape)
        })
    );
    assert_eq!(
        rewrite(|g| if let Op::MaxPool { output, .. } = &mut g.ops[1] {
            *output = 999
        }),
        Err(LoadError::Op {
            index: 1,
            fault: Fault::UnknownTensor(999)
        })
    );
    // Aliasing the output onto the input.
    assert_eq!(
        rewrite(|g| {
            let p = g.tensors[1].place;
            g.tensors[2].place = p;
        }),
        Err(LoadError::Op {
            index: 1,
            fault: Fault::Overlap
        })
    );
    assert_eq!(
        rewrite(|g| g.tensors[0].scale = f32::NAN),
        Err(LoadError::Tensor {
            index: 0,
            fault: Fault::Quant
        })
    );
    assert_eq!(
        rewrite(|g| g.contacts = 1),
        Err(LoadError::Output(Fault::DType))
    );
}

#[test]
fn run_checks_arena_and_input() {
    let blob = tiny_blob();
    let m = Model::load(&blob).unwrap();
    let mut arena = vec![0u32; m.arena_bytes() / 4 + 1];
    let a: &mut [u8] = bytemuck::cast_slice_mut(&mut arena);
    assert_eq!(
        m.run(Isa::Scalar, &image()[1..], a),
        Err(RunError::InputSize { expected: 192 })
    );
    let n = m.arena_bytes();
    assert_eq!(
        m.run(Isa::Scalar, &image(), &mut a[..n - 1]),
        Err(RunError::ArenaTooSmall {
            needed: m.arena_bytes()
        })
    );
    assert_eq!(
        m.run(Isa::Scalar, &image(), &mut a[1..]),
        Err(RunError::ArenaMisaligned)
    );
}

#[test]
fn a_model_loaded_in_place_equals_the_whole_decode_and_a_failed_load_empties_the_slot() {
    let blob = tiny_blob();
    let (whole, _) = decode_parts(&blob).unwrap();
    let mut slot = Model::empty();
    assert!(!slot.is_loaded());
    slot.load_into(&blob).unwrap();
    assert!(slot.is_loaded());
    assert_eq!(slot.graph(), &whole);
    let mut arena = vec![0u32; slot.arena_bytes() / 4 + 1];
    let a: &mut [u8] = bytemuck::cast_slice_mut(&mut arena);
    assert_eq!(
        slot.run(Isa::Scalar, &image(), a).unwrap(),
        run(&blob, Isa::Scalar)
    );
    // A damaged blob into the same slot: refused, and the slot is empty again.
    let mut bad = blob.clone();
    let last = bad.len() - 1;
    bad[last] ^= 1;
    assert!(slot.load_into(&bad).is_err());
    assert!(!slot.is_loaded());
    assert_eq!(slot.input_size(), (0, 0));
    assert_eq!(slot.run(Isa::Scalar, &image(), a), Err(RunError::NotLoaded));
}

proptest::proptest! {
    #[test]
    fn the_in_place_graph_decode_agrees_with_postcards_on_damaged_bytes(
        cut in 0usize..400, flip in 0usize..400, bit in 0u8..8,
    ) {
        let blob = tiny_blob();
        let (whole, _) = decode_parts(&blob).unwrap();
        let mut buf = [0u8; 8192];
        let bytes = postcard::to_slice(&whole, &mut buf).unwrap().to_vec();
        let mut damaged = bytes[..cut.min(bytes.len())].to_vec();
        if let Some(b) = damaged.get_mut(flip) {
            *b ^= 1 << bit;
        }
        // The loader's rule: the graph must use every byte of its section.
        let theirs = postcard::take_from_bytes::<Graph>(&damaged)
            .ok()
            .filter(|(_, rest)| rest.is_empty())
            .map(|(g, _)| g);
        let mut ours = Graph::empty();
        let ok = ours.decode_into(&damaged).is_ok();
        proptest::prop_assert_eq!(ok, theirs.is_some());
        proptest::prop_assert_eq!(ours, theirs.unwrap_or(Graph::empty()));
    }
}
