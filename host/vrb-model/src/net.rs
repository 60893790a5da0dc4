//! The affordance network in burn: the f32 twin of the graph the int8 core runs.
//!
//! ResNet18 encoder -> (a) three transposed convs and two convs to K heatmaps,
//! spatial soft-argmax to K contact points; (b) the 512-d spatial tokens
//! projected, with a learned position embedding, through pre-LN transformer
//! layers, layer-normed, mean-pooled, and an MLP to N waypoints.
//!
//! Outputs are normalised to the crop: contacts in `0..1`, waypoint offsets as
//! fractions of the crop side. Every point where the int8 graph has a tensor
//! is named and can be tapped for calibration ([`crate::calib`]).

use crate::calib::{Tap, tap};
use crate::config::NetConfig;
use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{
    BatchNorm, BatchNormConfig, Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig,
    PaddingConfig2d,
};
use burn::tensor::activation::{gelu, relu, softmax};
use burn::tensor::{Device, Tensor, TensorData};

/// ImageNet channel means (RGB).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (RGB).
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Convolution (no bias) + batch norm, optionally followed by ReLU.
#[derive(Module, Debug)]
pub struct ConvBn {
    /// Convolution.
    pub conv: Conv2d,
    /// Batch norm (folded into the convolution at quantization).
    pub bn: BatchNorm,
    /// Whether a ReLU follows.
    pub relu: bool,
}

impl ConvBn {
    pub(crate) fn new(
        cin: usize,
        cout: usize,
        k: usize,
        stride: usize,
        relu: bool,
        device: &Device,
    ) -> Self {
        let p = k / 2;
        let conv = Conv2dConfig::new([cin, cout], [k, k])
            .with_stride([stride, stride])
            .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
            .with_bias(false)
            .init(device);
        Self {
            conv,
            bn: BatchNormConfig::new(cout).init(device),
            relu,
        }
    }

    pub(crate) fn forward(&self, x: Tensor<4>, name: &str, t: &mut Tap) -> Tensor<4> {
        let y = self.bn.forward(self.conv.forward(x));
        let y = if self.relu { relu(y) } else { y };
        tap(t, name, &y);
        y
    }
}

/// ResNet basic block: two 3x3 conv-BN, identity or 1x1 conv-BN shortcut, ReLU after the sum.
#[derive(Module, Debug)]
pub struct BasicBlock {
    /// First 3x3 (carries the stride).
    pub conv1: ConvBn,
    /// Second 3x3.
    pub conv2: ConvBn,
    /// Projection shortcut when the shape changes.
    pub down: Option<ConvBn>,
}

impl BasicBlock {
    fn new(cin: usize, cout: usize, stride: usize, device: &Device) -> Self {
        let down =
            (stride != 1 || cin != cout).then(|| ConvBn::new(cin, cout, 1, stride, false, device));
        Self {
            conv1: ConvBn::new(cin, cout, 3, stride, true, device),
            conv2: ConvBn::new(cout, cout, 3, 1, false, device),
            down,
        }
    }

    fn forward(&self, x: Tensor<4>, name: &str, t: &mut Tap) -> Tensor<4> {
        let h = self.conv1.forward(x.clone(), &format!("{name}.conv1"), t);
        let h = self.conv2.forward(h, &format!("{name}.conv2"), t);
        let s = match &self.down {
            Some(d) => d.forward(x, &format!("{name}.down"), t),
            None => x,
        };
        let y = relu(h + s);
        tap(t, &format!("{name}.out"), &y);
        y
    }
}

/// ResNet18 without the classifier.
#[derive(Module, Debug)]
pub struct Encoder {
    /// 7x7 stride-2 stem.
    pub stem: ConvBn,
    /// 3x3 stride-2 max pool.
    pub pool: MaxPool2d,
    /// Four stages of two blocks.
    pub blocks: Vec<BasicBlock>,
}

impl Encoder {
    /// ResNet18 with stage widths `w`: two basic blocks per stage, stride 2
    /// from the second stage on.
    pub fn new(w: [usize; 4], device: &Device) -> Self {
        let mut blocks = Vec::new();
        let mut cin = w[0];
        for (i, &c) in w.iter().enumerate() {
            blocks.push(BasicBlock::new(cin, c, if i == 0 { 1 } else { 2 }, device));
            blocks.push(BasicBlock::new(c, c, 1, device));
            cin = c;
        }
        Self {
            stem: ConvBn::new(3, w[0], 7, 2, true, device),
            pool: MaxPool2dConfig::new([3, 3])
                .with_strides([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(),
            blocks,
        }
    }

    /// The four stages' outputs (strides 4, 8, 16, 32), recording named
    /// activation ranges (`enc.stem`, `enc.b{i}.conv1`, ...) when `t` is set.
    pub fn stages(&self, x: Tensor<4>, t: &mut Tap) -> [Tensor<4>; 4] {
        let mut h = self.pool.forward(self.stem.forward(x, "enc.stem", t));
        // `new` builds two blocks per stage; a loaded network keeps its shape.
        std::array::from_fn(|stage| {
            for i in 2 * stage..2 * stage + 2 {
                h = self.blocks[i].forward(h.clone(), &format!("enc.b{i}"), t);
            }
            h.clone()
        })
    }
}

/// One pre-LN transformer layer with fused QKV.
#[derive(Module, Debug)]
pub struct Block {
    /// Norm before attention.
    pub ln1: LayerNorm,
    /// Q, K, V projections in one matrix.
    pub qkv: Linear,
    /// Output projection.
    pub proj: Linear,
    /// Norm before the MLP.
    pub ln2: LayerNorm,
    /// MLP expansion.
    pub fc1: Linear,
    /// MLP contraction.
    pub fc2: Linear,
}

/// The whole affordance network.
#[derive(Module, Debug)]
#[allow(missing_docs)]
pub struct AffordanceNet {
    pub encoder: Encoder,
    /// Upsampling transposed convs (k4 s2 p1), each with ReLU.
    pub up: Vec<ConvTranspose2d>,
    /// 3x3 conv with ReLU.
    pub mid: Conv2d,
    /// 3x3 conv to the heatmaps.
    pub heat: Conv2d,
    /// Token projection.
    pub proj: Linear,
    /// Learned position embedding `[tokens, d_model]`.
    pub pos: Param<Tensor<2>>,
    /// Transformer layers.
    pub blocks: Vec<Block>,
    /// Final norm.
    pub ln: LayerNorm,
    /// Waypoint MLP, hidden layer (ReLU).
    pub fc_a: Linear,
    /// Waypoint MLP, output.
    pub fc_b: Linear,
    /// Soft-argmax inverse temperature.
    pub heat_beta: f32,
    /// Attention heads.
    pub heads: usize,
    /// Trajectory hypotheses ([`NetConfig::traj_modes`]).
    pub traj_modes: usize,
}

/// Outputs of a forward pass, normalised to the crop.
#[derive(Clone, Debug)]
pub struct NetOutput {
    /// `[batch, K, 2]` contact points in `0..1`.
    pub contacts: Tensor<3>,
    /// `[batch, M 2N]` waypoint offsets as fractions of the crop: the M
    /// trajectory hypotheses back to back (M = 1: the paper's one).
    pub waypoints: Tensor<2>,
    /// `[batch, M]` score logits of the hypotheses, when M > 1.
    pub mode_logits: Option<Tensor<2>>,
}

fn conv3(cin: usize, cout: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([cin, cout], [3, 3])
        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
        .init(device)
}

impl AffordanceNet {
    /// A network with freshly initialised weights.
    pub fn new(cfg: &NetConfig, device: &Device) -> Self {
        let w = cfg.widths;
        let encoder = Encoder::new(w, device);
        let mut up = Vec::new();
        let mut c = w[3];
        for &d in &cfg.decoder {
            up.push(
                ConvTranspose2dConfig::new([c, d], [4, 4])
                    .with_stride([2, 2])
                    .with_padding([1, 1])
                    .init(device),
            );
            c = d;
        }
        let tokens = cfg.grid() * cfg.grid();
        let d = cfg.d_model;
        let lin = |i, o| LinearConfig::new(i, o).init(device);
        let blocks = (0..cfg.layers)
            .map(|_| Block {
                ln1: LayerNormConfig::new(d).init(device),
                qkv: lin(d, 3 * d),
                proj: lin(d, d),
                ln2: LayerNormConfig::new(d).init(device),
                fc1: lin(d, cfg.mlp),
                fc2: lin(cfg.mlp, d),
            })
            .collect();
        Self {
            encoder,
            up,
            mid: conv3(c, cfg.head_mid, device),
            heat: conv3(cfg.head_mid, cfg.contacts, device),
            proj: lin(w[3], d),
            pos: Initializer::Normal {
                mean: 0.0,
                std: 0.02,
            }
            .init([tokens, d], device),
            blocks,
            ln: LayerNormConfig::new(d).init(device),
            fc_a: lin(d, cfg.traj_hidden),
            fc_b: lin(cfg.traj_hidden, cfg.traj_outputs()),
            heat_beta: cfg.heat_beta,
            heads: cfg.heads,
            traj_modes: cfg.traj_modes.max(1),
        }
    }

    /// Forward pass on ImageNet-normalised crops `[batch, 3, crop, crop]`.
    pub fn forward(&self, x: Tensor<4>) -> NetOutput {
        self.forward_tapped(x, &mut None)
    }

    /// The encoder's output averaged over its spatial grid: `[batch, channels]`
    /// (the image feature k-NN and behaviour cloning can rank by).
    pub fn pooled(&self, x: Tensor<4>) -> Tensor<2> {
        let [.., h] = self.encoder.stages(x, &mut None);
        let [b, c, _, _] = h.dims();
        h.mean_dim(3).mean_dim(2).reshape([b, c])
    }

    /// Forward pass, recording named activation ranges when `t` is set.
    pub fn forward_tapped(&self, x: Tensor<4>, t: &mut Tap) -> NetOutput {
        tap(t, "input", &x);
        let [.., h] = self.encoder.stages(x, t);
        let contacts = self.contact_head(h.clone(), t);
        let out = self.trajectory_head(h, t);
        let (waypoints, mode_logits) = if self.traj_modes > 1 {
            let [b, n] = out.dims();
            let m = self.traj_modes;
            (
                out.clone().narrow(1, 0, n - m),
                Some(out.narrow(1, n - m, m).reshape([b, m])),
            )
        } else {
            (out, None)
        };
        NetOutput {
            contacts,
            waypoints,
            mode_logits,
        }
    }

    fn contact_head(&self, mut h: Tensor<4>, t: &mut Tap) -> Tensor<3> {
        for (i, u) in self.up.iter().enumerate() {
            h = relu(u.forward(h));
            tap(t, &format!("dec.up{i}"), &h);
        }
        let h = relu(self.mid.forward(h));
        tap(t, "dec.mid", &h);
        let heat = self.heat.forward(h);
        tap(t, "dec.heat", &heat);
        soft_argmax(heat, self.heat_beta)
    }

    fn trajectory_head(&self, h: Tensor<4>, t: &mut Tap) -> Tensor<2> {
        let [b, c, gh, gw] = h.dims();
        // NCHW -> [batch, tokens, C] with token index y * w + x (the int8 row order).
        let tokens = h.reshape([b, c, gh * gw]).swap_dims(1, 2);
        let x = self.proj.forward(tokens);
        tap(t, "traj.proj", &x);
        let mut x = x + self.pos.val().unsqueeze::<3>();
        tap(t, "traj.tok", &x);
        for (i, blk) in self.blocks.iter().enumerate() {
            x = block_forward(blk, x, self.heads, &format!("traj.b{i}"), t);
        }
        let x = self.ln.forward(x);
        tap(t, "traj.ln", &x);
        let pooled = x.mean_dim(1).squeeze_dim::<2>(1);
        tap(t, "traj.pool", &pooled);
        let a = relu(self.fc_a.forward(pooled));
        tap(t, "traj.fc_a", &a);
        let w = self.fc_b.forward(a);
        tap(t, "traj.out", &w);
        w
    }
}

/// Multi-head self-attention on a fused QKV tensor `[b, T, 3d]` -> `[b, T, d]`.
pub fn attention(qkv: Tensor<3>, heads: usize) -> Tensor<3> {
    let [b, n, d3] = qkv.dims();
    let d = d3 / 3;
    let dh = d / heads;
    let split = |i: usize| {
        qkv.clone()
            .narrow(2, i * d, d)
            .reshape([b, n, heads, dh])
            .swap_dims(1, 2)
    };
    let (q, k, v) = (split(0), split(1), split(2));
    let scores = q.matmul(k.swap_dims(2, 3)).div_scalar((dh as f32).sqrt());
    let p = softmax(scores, 3);
    p.matmul(v).swap_dims(1, 2).reshape([b, n, d])
}

fn block_forward(blk: &Block, x: Tensor<3>, heads: usize, name: &str, t: &mut Tap) -> Tensor<3> {
    let h = blk.ln1.forward(x.clone());
    tap(t, &format!("{name}.ln1"), &h);
    let qkv = blk.qkv.forward(h);
    tap(t, &format!("{name}.qkv"), &qkv);
    let a = attention(qkv, heads);
    tap(t, &format!("{name}.attn"), &a);
    let p = blk.proj.forward(a);
    tap(t, &format!("{name}.proj"), &p);
    let x = x + p;
    tap(t, &format!("{name}.res1"), &x);
    mlp_residual(x, &blk.ln2, &blk.fc1, &blk.fc2, name, t)
}

/// A pre-LN block's second half, `x + fc2(gelu(fc1(ln(x))))`, tapping
/// `{name}.ln2`, `.fc1`, `.gelu`, `.fc2`, `.res2`.
pub(crate) fn mlp_residual<const D: usize>(
    x: Tensor<D>,
    ln: &LayerNorm,
    fc1: &Linear,
    fc2: &Linear,
    name: &str,
    t: &mut Tap,
) -> Tensor<D> {
    let h = ln.forward(x.clone());
    tap(t, &format!("{name}.ln2"), &h);
    let h = fc1.forward(h);
    tap(t, &format!("{name}.fc1"), &h);
    let h = gelu(h);
    tap(t, &format!("{name}.gelu"), &h);
    let h = fc2.forward(h);
    tap(t, &format!("{name}.fc2"), &h);
    let x = x + h;
    tap(t, &format!("{name}.res2"), &x);
    x
}

/// Spatial soft-argmax: `[b, K, H, W]` -> `[b, K, 2]` expected `((x + 0.5) / W, (y + 0.5) / H)`.
pub fn soft_argmax(heat: Tensor<4>, beta: f32) -> Tensor<3> {
    let [b, k, h, w] = heat.dims();
    let device = heat.device();
    let p = softmax(heat.reshape([b, k, h * w]).mul_scalar(beta), 2);
    let xs: Vec<f32> = (0..h * w)
        .map(|i| ((i % w) as f32 + 0.5) / w as f32)
        .collect();
    let ys: Vec<f32> = (0..h * w)
        .map(|i| ((i / w) as f32 + 0.5) / h as f32)
        .collect();
    let grid = Tensor::<2>::from_data(TensorData::new([xs, ys].concat(), [2, h * w]), &device);
    // [b, K, HW] x [HW, 2]
    p.matmul(grid.transpose().unsqueeze::<3>())
}

/// ImageNet-normalised `[1, 3, h, w]` tensor from an RGB8 image (row-major HWC).
pub fn image_tensor(rgb: &[u8], width: usize, height: usize, device: &Device) -> Tensor<4> {
    let mut v = vec![0f32; 3 * width * height];
    for (i, px) in rgb.chunks_exact(3).enumerate() {
        for c in 0..3 {
            v[c * width * height + i] = (px[c] as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    Tensor::from_data(TensorData::new(v, [1, 3, height, width]), device)
}
