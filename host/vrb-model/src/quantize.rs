//! From the f32 network and calibrated ranges to a `.vrbq` blob.
//!
//! Walks the network in execution order and emits the core's operators:
//! batch norm folded into the preceding convolution, weights quantized
//! symmetrically per output channel, biases to int32 at `s_in * s_w`,
//! activations per tensor from the recorded min/max, GELU as a lookup table
//! computed with burn's own `gelu`, softmax and soft-argmax as exponential
//! tables. The input table folds the ImageNet normalisation.

use crate::calib::Ranges;
use crate::config::NetConfig;
use crate::net::{AffordanceNet, ConvBn, Encoder, IMAGENET_MEAN, IMAGENET_STD};
use burn::nn::conv::{Conv2d, ConvTranspose2d};
use burn::nn::{BatchNorm, LayerNorm, Linear};
use burn::tensor::activation::gelu;
use burn::tensor::{Device, Tensor, TensorData};
use vrb_core::fixed::Multiplier;
use vrb_core::model::format::{ConvOp, DType, InputSpec, Op, Section, TensorId};
use vrb_core::model::write::{GraphBuilder, WriteError};
use vrb_core::nn::add::AddArgs;
use vrb_core::nn::layer_norm::layer_norm_eps;
use vrb_core::nn::softmax::{DEFAULT_EXP_RANGE, exp_table_bytes};
use vrb_core::nn::window::{Dims, Window};
use vrb_core::nn::{Act, encode_channel_params};
use vrb_core::quant::{QParams, quantize_bias, quantize_symmetric, symmetric_scale};

/// Epsilon of burn's LayerNorm default (the network is built with it).
pub const LAYER_NORM_EPS: f64 = 1e-5;
/// Epsilon of burn's BatchNorm default.
pub const BATCH_NORM_EPS: f64 = 1e-5;
/// Fixed-point scale of normalised coordinates (contacts and waypoints).
pub const COORD_SCALE: f32 = 1.0 / 65536.0;

/// Why quantization failed.
#[derive(Debug, thiserror::Error)]
pub enum QuantError {
    /// No calibration range for a point of the network.
    #[error("no calibration range recorded for `{0}` (run calibration on at least one image)")]
    MissingRange(String),
    /// A multiplier outside the representable range.
    #[error("requantization multiplier out of range at `{0}`")]
    Multiplier(String),
    /// The blob it wrote does not load back (a writer bug).
    #[error("blob rejected: {0}")]
    Rejected(String),
    /// A setting that does not parse or is out of range.
    #[error(transparent)]
    Value(#[from] vrb_choice::InvalidValue),
    /// The blob writer refused.
    #[error("writing the blob: {0:?}")]
    Write(WriteError),
    /// A network the int8 blob cannot hold yet.
    #[error("{0}")]
    Unsupported(String),
    /// rayon could not be confined to the thread `bench infer` runs
    /// burn's f32 twin on.
    #[error("confining burn's f32 to this thread: {0}")]
    Thread(String),
}

/// f32 values of a tensor.
pub fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .as_slice::<f32>()
        .map(<[f32]>::to_vec)
        .unwrap_or_default()
}

fn mult(m: f64, at: &str) -> Result<Multiplier, QuantError> {
    Multiplier::from_f64(m).ok_or_else(|| QuantError::Multiplier(at.into()))
}

/// Per-channel symmetric quantization: `w[c]` has `per` values; returns the
/// int8 values (same order) and the scale of each channel.
fn quantize_per_channel(w: &[f32], per: usize) -> (Vec<i8>, Vec<f32>) {
    let mut q = Vec::with_capacity(w.len());
    let mut scales = Vec::new();
    for ch in w.chunks(per) {
        let s = symmetric_scale(ch.iter().fold(0.0f32, |m, v| m.max(v.abs())));
        q.extend(ch.iter().map(|&v| quantize_symmetric(v, s)));
        scales.push(s);
    }
    (q, scales)
}

/// The emitter: a graph under construction plus the ranges to quantize it with.
pub(crate) struct Emitter<'r> {
    pub(crate) g: GraphBuilder,
    ranges: &'r Ranges,
    exp_table: Section,
    step: f64,
}

impl<'r> Emitter<'r> {
    pub(crate) fn new(name: &str, ranges: &'r Ranges) -> Self {
        let mut g = GraphBuilder::new(name);
        let step = DEFAULT_EXP_RANGE / 255.0;
        let exp_table = g.section(&exp_table_bytes(step));
        Self {
            g,
            ranges,
            exp_table,
            step,
        }
    }

    /// The `crop x crop` RGB input over the full range of ImageNet-normalised
    /// pixels (whatever the calibration saw), and its table from bytes.
    pub(crate) fn input(&mut self, crop: usize) -> (TensorId, Section) {
        let lo = (0..3)
            .map(|c| -IMAGENET_MEAN[c] / IMAGENET_STD[c])
            .fold(f32::MAX, f32::min);
        let hi = (0..3)
            .map(|c| (1.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c])
            .fold(f32::MIN, f32::max);
        let in_q = QParams::from_range(lo, hi);
        let side = crop as u16;
        let input = self.g.tensor(Dims::new(side, side, 3), DType::I8, in_q);
        let mut lut = Vec::with_capacity(768);
        for c in 0..3 {
            for u in 0..256 {
                lut.push(
                    in_q.quantize((u as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c]) as u8,
                );
            }
        }
        (input, self.g.section(&lut))
    }

    /// ResNet18: the four stages' outputs.
    pub(crate) fn encoder(
        &mut self,
        enc: &Encoder,
        input: TensorId,
    ) -> Result<[TensorId; 4], QuantError> {
        let stem = self.conv_bn(&enc.stem, input, "enc.stem")?;
        let sd = self.dims(stem);
        let pw = Window::square(3, 2, 1);
        let (ph, pwid) = pw
            .forward_out(sd.h, sd.w)
            .map_err(|_| QuantError::Multiplier("enc.pool".into()))?;
        let mut h = self.g.tensor(
            Dims::new(ph as u16, pwid as u16, sd.c),
            DType::I8,
            self.qp(stem),
        );
        self.g.push(Op::MaxPool {
            input: stem,
            output: h,
            window: pw,
            act: Act::NONE,
        });
        let mut stages = [h; 4];
        for (i, b) in enc.blocks.iter().enumerate() {
            let name = format!("enc.b{i}");
            let c1 = self.conv_bn(&b.conv1, h, &format!("{name}.conv1"))?;
            let c2 = self.conv_bn(&b.conv2, c1, &format!("{name}.conv2"))?;
            let s = match &b.down {
                Some(d) => self.conv_bn(d, h, &format!("{name}.down"))?,
                None => h,
            };
            h = self.add(c2, s, true, &format!("{name}.out"))?;
            stages[(i / 2).min(3)] = h;
        }
        Ok(stages)
    }
    pub(crate) fn q(&self, name: &str) -> Result<QParams, QuantError> {
        let (lo, hi) = self
            .ranges
            .get(name)
            .ok_or_else(|| QuantError::MissingRange(name.into()))?;
        Ok(QParams::from_range(lo, hi))
    }

    pub(crate) fn qp(&self, t: TensorId) -> QParams {
        let d = self.g.desc(t);
        QParams {
            scale: d.scale,
            zero_point: d.zero_point,
        }
    }

    pub(crate) fn dims(&self, t: TensorId) -> Dims {
        self.g.desc(t).dims
    }

    /// Channel parameters for weight scales `sw`, real biases, input and output scales.
    fn channel_params(
        &mut self,
        sw: &[f32],
        bias: &[f32],
        s_in: f32,
        s_out: f32,
        at: &str,
    ) -> Result<vrb_core::model::format::Section, QuantError> {
        let mut p = Vec::with_capacity(sw.len());
        for (&s, &b) in sw.iter().zip(bias) {
            let acc = s_in as f64 * s as f64;
            p.push((quantize_bias(b, acc), mult(acc / s_out as f64, at)?));
        }
        Ok(self.g.section(&encode_channel_params(&p)))
    }

    /// A groups = 1 convolution from OIHW f32 weights.
    #[allow(clippy::too_many_arguments)]
    fn conv(
        &mut self,
        x: TensorId,
        w_oihw: &[f32],
        bias: &[f32],
        cout: usize,
        k: usize,
        stride: usize,
        pad: usize,
        relu: bool,
        name: &str,
    ) -> Result<TensorId, QuantError> {
        let din = self.dims(x);
        let cin = din.c as usize;
        // OIHW -> OHWI.
        let mut w = vec![0f32; w_oihw.len()];
        for co in 0..cout {
            for ci in 0..cin {
                for t in 0..k * k {
                    w[(co * k * k + t) * cin + ci] = w_oihw[(co * cin + ci) * k * k + t];
                }
            }
        }
        let (wq, sw) = quantize_per_channel(&w, k * k * cin);
        let window = Window::square(k as u8, stride as u8, pad as u8);
        let (oh, ow) = window
            .forward_out(din.h, din.w)
            .map_err(|_| QuantError::Multiplier(name.into()))?;
        let oq = self.q(name)?;
        let out = self
            .g
            .tensor(Dims::new(oh as u16, ow as u16, cout as u16), DType::I8, oq);
        let params = self.channel_params(&sw, bias, self.qp(x).scale, oq.scale, name)?;
        let weights = self.g.section_i8(&wq);
        let act = if relu {
            Act::relu(oq.zero_point)
        } else {
            Act::NONE
        };
        self.g.push(Op::Conv2d(ConvOp {
            input: x,
            output: out,
            weights,
            params,
            window,
            act,
            scratch: 0,
        }));
        Ok(out)
    }

    pub(crate) fn conv_bn(
        &mut self,
        m: &ConvBn,
        x: TensorId,
        name: &str,
    ) -> Result<TensorId, QuantError> {
        let w = values(m.conv.weight.val());
        let [cout, _, k, _] = m.conv.weight.val().dims();
        let gamma = values(m.bn.gamma.val());
        let beta = values(m.bn.beta.val());
        let mean = values(m.bn.running_mean.value());
        let var = values(m.bn.running_var.value());
        let conv_bias = m
            .conv
            .bias
            .as_ref()
            .map(|b| values(b.val()))
            .unwrap_or(vec![0.0; cout]);
        let per = w.len() / cout;
        let mut wf = w.clone();
        let mut bias = vec![0f32; cout];
        for c in 0..cout {
            let s = gamma[c] / (var[c] as f64 + BATCH_NORM_EPS).sqrt() as f32;
            for v in &mut wf[c * per..(c + 1) * per] {
                *v *= s;
            }
            bias[c] = beta[c] + (conv_bias[c] - mean[c]) * s;
        }
        self.conv(
            x,
            &wf,
            &bias,
            cout,
            k,
            m.conv.stride[0],
            k / 2,
            m.relu,
            name,
        )
    }

    pub(crate) fn conv_plain(
        &mut self,
        m: &Conv2d,
        x: TensorId,
        relu: bool,
        name: &str,
    ) -> Result<TensorId, QuantError> {
        let [cout, _, k, _] = m.weight.val().dims();
        let bias = m
            .bias
            .as_ref()
            .map(|b| values(b.val()))
            .unwrap_or(vec![0.0; cout]);
        self.conv(
            x,
            &values(m.weight.val()),
            &bias,
            cout,
            k,
            m.stride[0],
            k / 2,
            relu,
            name,
        )
    }

    /// A transposed convolution, ReLU after it; a batch norm between the two
    /// (the released network's) is folded into its weights and bias.
    pub(crate) fn conv_transpose(
        &mut self,
        m: &ConvTranspose2d,
        bn: Option<&BatchNorm>,
        x: TensorId,
        name: &str,
    ) -> Result<TensorId, QuantError> {
        let [cin, cout, k, _] = m.weight.val().dims();
        let mut w = values(m.weight.val());
        let mut bias = m
            .bias
            .as_ref()
            .map(|b| values(b.val()))
            .unwrap_or(vec![0.0; cout]);
        if let Some(bn) = bn {
            fold_bn_transposed(bn, &mut w, &mut bias, cin, cout, k * k);
        }
        // [cin][cout][kh][kw] -> per output channel c: element (tap, ci) for scales,
        // then the tap-major layout [tap][cout][cin].
        let taps = k * k;
        let mut per_c = vec![0f32; cout * taps * cin];
        for ci in 0..cin {
            for co in 0..cout {
                for t in 0..taps {
                    per_c[(co * taps + t) * cin + ci] = w[(ci * cout + co) * taps + t];
                }
            }
        }
        let (qc, sw) = quantize_per_channel(&per_c, taps * cin);
        let mut wq = vec![0i8; qc.len()];
        for co in 0..cout {
            for t in 0..taps {
                for ci in 0..cin {
                    wq[(t * cout + co) * cin + ci] = qc[(co * taps + t) * cin + ci];
                }
            }
        }
        let p = m.padding[0] as u8;
        let window = Window::square(k as u8, m.stride[0] as u8, p);
        let din = self.dims(x);
        let (oh, ow) = window
            .transpose_out(din.h, din.w)
            .map_err(|_| QuantError::Multiplier(name.into()))?;
        let oq = self.q(name)?;
        let out = self
            .g
            .tensor(Dims::new(oh as u16, ow as u16, cout as u16), DType::I8, oq);
        let params = self.channel_params(&sw, &bias, self.qp(x).scale, oq.scale, name)?;
        let weights = self.g.section_i8(&wq);
        // Every decoder upsampling is followed by ReLU.
        self.g.push(Op::ConvTranspose2d(ConvOp {
            input: x,
            output: out,
            weights,
            params,
            window,
            act: Act::relu(oq.zero_point),
            scratch: 0,
        }));
        Ok(out)
    }

    /// A linear layer; `out_q` None means "from the range of `name`".
    pub(crate) fn linear(
        &mut self,
        m: &Linear,
        x: TensorId,
        relu: bool,
        name: &str,
        fixed_out: Option<(QParams, f32)>,
    ) -> Result<TensorId, QuantError> {
        let [cin, cout] = m.weight.val().dims();
        let w = values(m.weight.val());
        // burn stores [in, out]; the core wants [out][in].
        let mut wt = vec![0f32; w.len()];
        for i in 0..cin {
            for o in 0..cout {
                wt[o * cin + i] = w[i * cout + o];
            }
        }
        let (wq, sw) = quantize_per_channel(&wt, cin);
        let din = self.dims(x);
        let dims = Dims::new(din.h, din.w, cout as u16);
        let (out, s_out, act) = match fixed_out {
            // I32 output: the stored scale may differ from the one the multiplier targets
            // (it carries the unit conversion to crop pixels).
            Some((stored, target)) => (self.g.tensor(dims, DType::I32, stored), target, Act::NONE),
            None => {
                let oq = self.q(name)?;
                let act = if relu {
                    Act::relu(oq.zero_point)
                } else {
                    Act::NONE
                };
                (self.g.tensor(dims, DType::I8, oq), oq.scale, act)
            }
        };
        let bias = m
            .bias
            .as_ref()
            .map(|b| values(b.val()))
            .unwrap_or(vec![0.0; cout]);
        let params = self.channel_params(&sw, &bias, self.qp(x).scale, s_out, name)?;
        let weights = self.g.section_i8(&wq);
        self.g.push(Op::Linear {
            input: x,
            output: out,
            weights,
            params,
            act,
            scratch: 0,
        });
        Ok(out)
    }

    pub(crate) fn add(
        &mut self,
        a: TensorId,
        b: TensorId,
        relu: bool,
        name: &str,
    ) -> Result<TensorId, QuantError> {
        let (qa, qb, oq) = (self.qp(a), self.qp(b), self.q(name)?);
        let act = if relu {
            Act::relu(oq.zero_point)
        } else {
            Act::NONE
        };
        let args = AddArgs::from_scales(
            qa.scale,
            qa.zero_point,
            qb.scale,
            qb.zero_point,
            oq.scale,
            oq.zero_point,
            act,
        )
        .ok_or_else(|| QuantError::Multiplier(name.into()))?;
        let out = self.g.tensor(self.dims(a), DType::I8, oq);
        self.g.push(Op::Add {
            a,
            b,
            output: out,
            args,
        });
        Ok(out)
    }

    pub(crate) fn layer_norm(
        &mut self,
        m: &LayerNorm,
        x: TensorId,
        name: &str,
    ) -> Result<TensorId, QuantError> {
        let gamma = values(m.gamma.val());
        let c = gamma.len();
        let beta = m
            .beta
            .as_ref()
            .map(|b| values(b.val()))
            .unwrap_or(vec![0.0; c]);
        let oq = self.q(name)?;
        let mut p = Vec::with_capacity(c);
        for ch in 0..c {
            let b = vrb_core::fixed::round_half_away_f64(beta[ch] as f64 / oq.scale as f64)
                .clamp(-1e9, 1e9) as i32;
            p.push((
                b,
                mult(gamma[ch] as f64 / (oq.scale as f64 * 4096.0), name)?,
            ));
        }
        let params = self.g.section(&encode_channel_params(&p));
        let out = self.g.tensor(self.dims(x), DType::I8, oq);
        let eps_c2 = layer_norm_eps(LAYER_NORM_EPS, self.qp(x).scale, c);
        self.g.push(Op::LayerNorm {
            input: x,
            output: out,
            params,
            eps_c2,
        });
        Ok(out)
    }

    pub(crate) fn gelu(
        &mut self,
        x: TensorId,
        name: &str,
        device: &Device,
    ) -> Result<TensorId, QuantError> {
        self.lut(x, name, |xs| {
            values(gelu(Tensor::<1>::from_data(
                TensorData::new(xs, [256]),
                device,
            )))
        })
    }

    /// The twin of [`crate::net::mlp_residual`].
    pub(crate) fn mlp_residual(
        &mut self,
        x: TensorId,
        ln: &LayerNorm,
        fc1: &Linear,
        fc2: &Linear,
        n: &str,
        device: &Device,
    ) -> Result<TensorId, QuantError> {
        let h = self.layer_norm(ln, x, &format!("{n}.ln2"))?;
        let h = self.linear(fc1, h, false, &format!("{n}.fc1"), None)?;
        let h = self.gelu(h, &format!("{n}.gelu"), device)?;
        let h = self.linear(fc2, h, false, &format!("{n}.fc2"), None)?;
        self.add(x, h, false, &format!("{n}.res2"))
    }

    /// The mean over all pixels, `[1, 1, C]`.
    pub(crate) fn global_avg_pool(
        &mut self,
        x: TensorId,
        name: &str,
    ) -> Result<TensorId, QuantError> {
        let pq = self.q(name)?;
        let pooled = self
            .g
            .tensor(Dims::new(1, 1, self.dims(x).c), DType::I8, pq);
        let pix = self.dims(x).pixels() as f64;
        self.g.push(Op::GlobalAvgPool {
            input: x,
            output: pooled,
            mult: mult(self.qp(x).scale as f64 / (pq.scale as f64 * pix), name)?,
            scratch: 0,
        });
        Ok(pooled)
    }

    /// ELU (alpha 1) as a lookup table.
    pub(crate) fn elu(&mut self, x: TensorId, name: &str) -> Result<TensorId, QuantError> {
        self.lut(x, name, |xs| {
            xs.iter()
                .map(|&v| if v > 0.0 { v } else { v.exp_m1() })
                .collect()
        })
    }

    /// An element-wise function as a 256-entry table over `x`'s int8 values.
    fn lut(
        &mut self,
        x: TensorId,
        name: &str,
        f: impl FnOnce(Vec<f32>) -> Vec<f32>,
    ) -> Result<TensorId, QuantError> {
        let (qi, oq) = (self.qp(x), self.q(name)?);
        let xs: Vec<f32> = (0..256).map(|i| qi.dequantize((i - 128) as i8)).collect();
        let table: Vec<i8> = f(xs).iter().map(|&y| oq.quantize(y)).collect();
        let table = self.g.section_i8(&table);
        let out = self.g.tensor(self.dims(x), DType::I8, oq);
        self.g.push(Op::Lut {
            input: x,
            output: out,
            table,
        });
        Ok(out)
    }

    pub(crate) fn attention(
        &mut self,
        qkv: TensorId,
        heads: usize,
        name: &str,
    ) -> Result<TensorId, QuantError> {
        let d = self.dims(qkv);
        let width = d.c as usize / 3;
        let (qi, oq) = (self.qp(qkv), self.q(name)?);
        let s2 = qi.scale as f64 * qi.scale as f64;
        let dh = (width / heads) as f64;
        let out = self
            .g
            .tensor(Dims::new(d.h, d.w, width as u16), DType::I8, oq);
        self.g.push(Op::Attention {
            input: qkv,
            output: out,
            heads: heads as u16,
            score_mult: mult(s2 / (dh.sqrt() * self.step), name)?,
            out_mult: mult(qi.scale as f64 / (32768.0 * oq.scale as f64), name)?,
            table: self.exp_table,
            scratch: 0,
        });
        Ok(out)
    }
}

/// Folds `bn` into a transposed convolution's `[cin][cout][taps]` weights and bias.
fn fold_bn_transposed(
    bn: &BatchNorm,
    w: &mut [f32],
    bias: &mut [f32],
    cin: usize,
    cout: usize,
    taps: usize,
) {
    let gamma = values(bn.gamma.val());
    let beta = values(bn.beta.val());
    let mean = values(bn.running_mean.value());
    let var = values(bn.running_var.value());
    for co in 0..cout {
        let s = gamma[co] / (var[co] as f64 + BATCH_NORM_EPS).sqrt() as f32;
        for ci in 0..cin {
            for v in &mut w[(ci * cout + co) * taps..(ci * cout + co + 1) * taps] {
                *v *= s;
            }
        }
        bias[co] = beta[co] + (bias[co] - mean[co]) * s;
    }
}

/// Quantize `net` with `ranges` (from [`AffordanceNet::forward_tapped`] on
/// calibration crops) into a blob.
pub fn build_blob(
    net: &AffordanceNet,
    cfg: &NetConfig,
    ranges: &Ranges,
    device: &Device,
) -> Result<Vec<u8>, QuantError> {
    if cfg.traj_modes > 1 {
        return Err(QuantError::Unsupported(format!(
            "a network with {} trajectory hypotheses (--traj-modes) runs on the f32 engine \
             (its .safetensors export) only: the int8 blob holds one trajectory",
            cfg.traj_modes
        )));
    }
    let mut e = Emitter::new(&cfg.name, ranges);
    let (input, lut) = e.input(cfg.crop);
    let [.., features] = e.encoder(&net.encoder, input)?;

    // Contact head.
    let mut x = features;
    for (i, u) in net.up.iter().enumerate() {
        x = e.conv_transpose(u, None, x, &format!("dec.up{i}"))?;
    }
    let x = e.conv_plain(&net.mid, x, true, "dec.mid")?;
    let heat = e.conv_plain(&net.heat, x, false, "dec.heat")?;
    let k = e.dims(heat).c;
    let contacts = e.g.tensor(
        Dims::new(1, k, 2),
        DType::I32,
        QParams {
            scale: COORD_SCALE,
            zero_point: 0,
        },
    );
    let heat_scale = e.qp(heat).scale as f64;
    e.g.push(Op::SoftArgmax {
        input: heat,
        output: contacts,
        mult: mult(heat_scale * net.heat_beta as f64 / e.step, "soft_argmax")?,
        table: e.exp_table,
    });

    // Trajectory head: tokens are the encoder's pixels (NHWC rows).
    let proj = e.linear(&net.proj, features, false, "traj.proj", None)?;
    let pos = values(net.pos.val());
    let (plo, phi) = pos
        .iter()
        .fold((0f32, 0f32), |(a, b), &v| (a.min(v), b.max(v)));
    let pos_q = QParams::from_range(plo, phi);
    let pos_vals: Vec<i8> = pos.iter().map(|&v| pos_q.quantize(v)).collect();
    let pos_t = e.g.constant(e.dims(proj), pos_q, &pos_vals);
    let mut x = e.add(proj, pos_t, false, "traj.tok")?;
    for (i, blk) in net.blocks.iter().enumerate() {
        let n = format!("traj.b{i}");
        let h = e.layer_norm(&blk.ln1, x, &format!("{n}.ln1"))?;
        let qkv = e.linear(&blk.qkv, h, false, &format!("{n}.qkv"), None)?;
        let a = e.attention(qkv, net.heads, &format!("{n}.attn"))?;
        let p = e.linear(&blk.proj, a, false, &format!("{n}.proj"), None)?;
        x = e.add(x, p, false, &format!("{n}.res1"))?;
        x = e.mlp_residual(x, &blk.ln2, &blk.fc1, &blk.fc2, &n, device)?;
    }
    let x = e.layer_norm(&net.ln, x, "traj.ln")?;
    let pooled = e.global_avg_pool(x, "traj.pool")?;
    let a = e.linear(&net.fc_a, pooled, true, "traj.fc_a", None)?;
    // Waypoints: Q16 fractions of the crop, stored with the scale that turns them into pixels.
    let px = QParams {
        scale: COORD_SCALE * cfg.crop as f32,
        zero_point: 0,
    };
    let waypoints = e.linear(&net.fc_b, a, false, "traj.out", Some((px, COORD_SCALE)))?;

    e.g.finish(InputSpec { tensor: input, lut }, contacts, waypoints)
        .map_err(QuantError::Write)
}

/// Calibrate on `images` (RGB8, `crop x crop`) and build the blob.
pub fn calibrate_and_build(
    net: &AffordanceNet,
    cfg: &NetConfig,
    images: &[Vec<u8>],
    device: &Device,
) -> Result<Vec<u8>, QuantError> {
    let mut ranges = Ranges::default();
    for img in images {
        let x = crate::net::image_tensor(img, cfg.crop, cfg.crop, device);
        net.forward_tapped(x, &mut Some(&mut ranges));
    }
    build_blob(net, cfg, &ranges, device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_calibration_is_named() {
        let device = Device::flex();
        let cfg = NetConfig::tiny();
        let net = AffordanceNet::new(&cfg, &device);
        let err = build_blob(&net, &cfg, &Ranges::default(), &device).unwrap_err();
        assert!(
            matches!(&err, QuantError::MissingRange(n) if n == "enc.stem"),
            "{err}"
        );
        assert!(err.to_string().contains("enc.stem"));
    }

    #[test]
    fn a_network_of_several_trajectory_hypotheses_is_refused_by_name() {
        let device = Device::flex();
        let cfg = NetConfig {
            traj_modes: 4,
            ..NetConfig::tiny()
        };
        let net = AffordanceNet::new(&cfg, &device);
        let err = build_blob(&net, &cfg, &Ranges::default(), &device)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("4 trajectory hypotheses") && err.contains("--traj-modes"),
            "{err}"
        );
    }

    #[test]
    fn per_channel_scales_cover_each_channel() {
        let (q, s) = quantize_per_channel(&[0.5, -1.0, 0.25, 2.0, 0.0, -0.5], 3);
        assert_eq!(s, vec![1.0 / 127.0, 2.0 / 127.0]);
        assert_eq!(q, vec![64, -127, 32, 127, 0, -32]);
    }
}
