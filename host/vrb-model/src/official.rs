//! The released VRB network (`model_checkpoint_1249.pth.tar` of the public
//! VRB code), in eval mode, and its checkpoint loader.
//!
//! It is neither the paper's text nor our `paper` config: contacts are
//! regressed (not soft-argmaxed from heatmaps) from a U-Net decoder with
//! per-pixel self-attention and a global pool; the trajectory comes from the
//! pooled ResNet feature through a transformer over a single token and the
//! decoder half of a CVAE fed a zero latent. Two facts of the released forward
//! shape this port:
//! - `nn.MultiheadAttention` (not `batch_first`) is called on `(B, HW, C)`,
//!   so it attends across the batch; at batch 1, how the demo runs it, each
//!   pixel attends only to itself and the block is `out_proj(W_v x + b_v)`.
//!   That is what this network computes, for every image alone.
//! - Its transformer sees one token, so attention is the identity on `V`:
//!   each block is `x + proj(W_v LN(x))`, then the MLP. `proj_q`/`proj_k`
//!   cannot change the output and are not loaded.
//!
//! The widths are read from the checkpoint's tensors, so the full-size file
//! and the reduced test fixture load through the same path.

use std::collections::HashMap;
use std::path::Path;

use burn::module::{Module, Param};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::store::pytorch_reader::PytorchReader;
use burn::store::{KeyRemapper, ModuleSnapshot, PytorchStore};
use burn::tensor::activation::{elu, relu};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::TrainError;
use crate::calib::{Tap, tap};
use crate::net::{ConvBn, Encoder, NetOutput, mlp_residual};
use crate::quantize::values;

/// The released network's input: a 224 x 224 crop, ImageNet-normalised.
pub const CROP: usize = 224;

/// The sizes of a released-layout network, read from its tensors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct OfficialConfig {
    /// ResNet18 stage widths (`r3m.convnet.layerN`).
    pub widths: [usize; 4],
    /// Output channels of `deconv3`.
    pub deconv3: usize,
    /// Channels of `cb1`/`cb2` and of the per-pixel attention.
    pub map: usize,
    /// Rows of the pixel position table `pos_encoding`.
    pub pos_rows: usize,
    /// Transformer width (`downproject`'s output, `cond_dim`).
    pub embed: usize,
    /// Transformer blocks.
    pub depth: usize,
    /// Transformer MLP width.
    pub mlp: usize,
    /// Rows of the time table `encoder.time_embed.pe`.
    pub time_rows: usize,
    /// Hidden width of the CVAE decoder.
    pub hidden: usize,
    /// CVAE latent size (fed zeros).
    pub latent: usize,
    /// Contact points.
    pub contacts: usize,
    pub waypoints: usize,
}

/// Tensor shapes by checkpoint key.
type Shapes = HashMap<String, Vec<usize>>;

fn bad(path: &Path, what: impl std::fmt::Display) -> TrainError {
    TrainError::Checkpoint(format!("{}: {what}", path.display()))
}

fn dim(path: &Path, shapes: &Shapes, key: &str, axis: usize) -> Result<usize, TrainError> {
    let s = shapes.get(key).ok_or_else(|| {
        bad(
            path,
            format!("no tensor `{key}`: not a released VRB checkpoint"),
        )
    })?;
    s.get(axis).copied().ok_or_else(|| {
        bad(
            path,
            format!("`{key}` has shape {s:?}, expected {} axes", axis + 1),
        )
    })
}

impl OfficialConfig {
    /// Reads the sizes from a checkpoint's tensor shapes.
    pub fn from_shapes(path: &Path, shapes: &Shapes) -> Result<Self, TrainError> {
        if shapes.contains_key("r3m.convnet.layer1.0.conv3.weight") {
            return Err(bad(
                path,
                "a resnet50 backbone: only the resnet18 release is supported",
            ));
        }
        let d = |key: &str, axis| dim(path, shapes, key, axis);
        let w = |i: usize| d(&format!("r3m.convnet.layer{i}.0.conv1.weight"), 0);
        let embed = d("downproject.weight", 0)?;
        let depth = (0..)
            .take_while(|i| {
                shapes.contains_key(&format!("encoder.encoder_blocks.{i}.norm1.weight"))
            })
            .count();
        let dec_in = d("hand_head.cvae.dec_MLP.0.weight", 1)?;
        let latent = dec_in.checked_sub(embed).ok_or_else(|| {
            bad(
                path,
                format!("dec_MLP takes {dec_in} inputs, fewer than cond_dim {embed}"),
            )
        })?;
        Ok(Self {
            widths: [w(1)?, w(2)?, w(3)?, w(4)?],
            deconv3: d("deconv3.weight", 1)?,
            map: d("cb1.conv.weight", 0)?,
            pos_rows: d("pos_encoding", 0)?,
            embed,
            depth,
            mlp: d("encoder.encoder_blocks.0.mlp.fc1.weight", 0)?,
            time_rows: d("encoder.time_embed.pe", 1)?,
            hidden: d("hand_head.cvae.dec_MLP.0.weight", 0)?,
            latent,
            contacts: d("fc_mu.weight", 0)? / 2,
            waypoints: d("hand_head.cvae.dec_MLP.2.weight", 0)? / 2,
        })
    }
}

/// `nn.MultiheadAttention`'s tensors; only the value rows are used (see the module doc).
#[derive(Module, Debug)]
pub struct PixelAttention {
    /// `[3C, C]`: query, key and value projections stacked (PyTorch layout).
    pub in_proj_weight: Param<Tensor<2>>,
    /// `[3C]`.
    pub in_proj_bias: Param<Tensor<1>>,
    /// Output projection.
    pub out_proj: Linear,
}

impl PixelAttention {
    /// `out_proj(W_v x + b_v)` on `[b, T, C]`.
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [c3, c] = self.in_proj_weight.dims();
        let c_v = c3 / 3;
        let wv = self.in_proj_weight.val().narrow(0, 2 * c_v, c_v);
        let bv = self.in_proj_bias.val().narrow(0, 2 * c_v, c_v);
        let v = x.matmul(wv.transpose().reshape([1, c, c_v])) + bv.reshape([1, 1, c_v]);
        self.out_proj.forward(v)
    }
}

/// One transformer block over a single token.
#[derive(Module, Debug)]
pub struct TokenBlock {
    /// Norm before attention.
    pub norm1: LayerNorm,
    /// Value projection (no bias).
    pub v: Linear,
    /// Attention output projection.
    pub proj: Linear,
    /// Norm before the MLP.
    pub norm2: LayerNorm,
    /// MLP expansion (GELU follows).
    pub fc1: Linear,
    /// MLP contraction.
    pub fc2: Linear,
}

/// The released `Encoder`: position and time embeddings, blocks, final norm.
#[derive(Module, Debug)]
#[allow(missing_docs)]
pub struct TokenEncoder {
    /// `[1, 1, E]` learned position embedding.
    pub pos_embed: Param<Tensor<3>>,
    /// `[1, rows, E]` sinusoidal time table (row 0 is used).
    pub time_pe: Param<Tensor<3>>,
    pub blocks: Vec<TokenBlock>,
    /// Final norm.
    pub norm: LayerNorm,
}

/// The released network.
#[derive(Module, Debug)]
pub struct OfficialNet {
    /// ResNet18 (`r3m.convnet`).
    pub backbone: Encoder,
    /// `deconv1..3`: transposed convs, kernel 2, stride 2.
    pub deconv: Vec<ConvTranspose2d>,
    /// `bn1..3` after each transposed conv (ReLU follows).
    pub deconv_bn: Vec<BatchNorm>,
    /// `cb1`, `cb2`: 3x3 conv with bias, batch norm, ReLU.
    pub cb: Vec<ConvBn>,
    /// `[rows, 1, C]` sinusoidal pixel position table.
    pub pos_encoding: Param<Tensor<3>>,
    /// Per-pixel attention.
    pub attn: PixelAttention,
    /// Pooled map to `2 x contacts` crop fractions.
    pub fc_mu: Linear,
    /// Pooled ResNet feature to the transformer width.
    pub downproject: Linear,
    /// The transformer.
    pub tokens: TokenEncoder,
    /// CVAE decoder: `[latent + E -> hidden]`, ELU, `[hidden -> 2 x waypoints]`.
    pub dec: Vec<Linear>,
    /// CVAE latent size (zeros).
    pub latent: usize,
}

fn conv_bn_bias(cin: usize, cout: usize, device: &Device) -> ConvBn {
    ConvBn {
        conv: Conv2dConfig::new([cin, cout], [3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(device),
        bn: BatchNormConfig::new(cout).init(device),
        relu: true,
    }
}

impl OfficialNet {
    /// A network of these sizes (weights to be loaded).
    pub fn new(cfg: &OfficialConfig, device: &Device) -> Self {
        let w = cfg.widths;
        let lin = |i, o, bias| LinearConfig::new(i, o).with_bias(bias).init(device);
        let deconv_widths = [(w[3], w[2]), (w[2], w[1]), (w[1], cfg.deconv3)];
        let e = cfg.embed;
        let blocks = (0..cfg.depth)
            .map(|_| TokenBlock {
                norm1: LayerNormConfig::new(e).init(device),
                v: lin(e, e, false),
                proj: lin(e, e, true),
                norm2: LayerNormConfig::new(e).init(device),
                fc1: lin(e, cfg.mlp, true),
                fc2: lin(cfg.mlp, e, true),
            })
            .collect();
        let m = cfg.map;
        Self {
            backbone: Encoder::new(w, device),
            deconv: deconv_widths
                .iter()
                .map(|&(i, o)| {
                    ConvTranspose2dConfig::new([i, o], [2, 2])
                        .with_stride([2, 2])
                        .init(device)
                })
                .collect(),
            deconv_bn: deconv_widths
                .iter()
                .map(|&(_, o)| BatchNormConfig::new(o).init(device))
                .collect(),
            cb: vec![
                conv_bn_bias(cfg.deconv3, m, device),
                conv_bn_bias(m, m, device),
            ],
            pos_encoding: Param::from_tensor(Tensor::zeros([cfg.pos_rows, 1, m], device)),
            attn: PixelAttention {
                in_proj_weight: Param::from_tensor(Tensor::zeros([3 * m, m], device)),
                in_proj_bias: Param::from_tensor(Tensor::zeros([3 * m], device)),
                out_proj: lin(m, m, true),
            },
            fc_mu: lin(m, 2 * cfg.contacts, true),
            downproject: lin(w[3], e, true),
            tokens: TokenEncoder {
                pos_embed: Param::from_tensor(Tensor::zeros([1, 1, e], device)),
                time_pe: Param::from_tensor(Tensor::zeros([1, cfg.time_rows, e], device)),
                blocks,
                norm: LayerNormConfig::new(e).init(device),
            },
            dec: vec![
                lin(cfg.latent + e, cfg.hidden, true),
                lin(cfg.hidden, 2 * cfg.waypoints, true),
            ],
            latent: cfg.latent,
        }
    }

    /// Forward pass on ImageNet-normalised crops `[batch, 3, 224, 224]`: contacts
    /// `[batch, K, 2]` and waypoints `[batch, 2N]`, both as crop fractions `(x, y)`.
    pub fn forward(&self, x: Tensor<4>) -> Result<NetOutput, TrainError> {
        self.forward_tapped(x, &mut None)
    }

    /// Contacts and waypoints as flat crop fractions `[x0, y0, x1, ...]`, the
    /// waypoints' y pointing down as ours do (the released demo draws them
    /// as displacements with y up).
    pub fn fractions(&self, x: Tensor<4>) -> Result<(Vec<f32>, Vec<f32>), TrainError> {
        let o = self.forward(x)?;
        let mut w = values(o.waypoints);
        w.iter_mut().skip(1).step_by(2).for_each(|v| *v = -*v);
        Ok((values(o.contacts), w))
    }

    /// Forward pass, recording named activation ranges when `t` is set (the
    /// names the int8 builder, [`crate::official_quant`], calibrates with).
    pub fn forward_tapped(&self, x: Tensor<4>, t: &mut Tap) -> Result<NetOutput, TrainError> {
        tap(t, "input", &x);
        let [_, c2, c3, c4] = self.backbone.stages(x, t);
        let [b, c, _, _] = c4.dims();
        let feat = c4.clone().mean_dim(3).mean_dim(2).reshape([b, c]);
        tap(t, "off.feat", &feat);
        Ok(NetOutput {
            contacts: self.contact_head(c2, c3, c4, t)?,
            waypoints: self.trajectory_head(feat, t),
            mode_logits: None,
        })
    }

    fn contact_head(
        &self,
        c2: Tensor<4>,
        c3: Tensor<4>,
        c4: Tensor<4>,
        t: &mut Tap,
    ) -> Result<Tensor<3>, TrainError> {
        let mut h = c4;
        for (i, skip) in [None, Some(c3), Some(c2)].into_iter().enumerate() {
            if let Some(s) = skip {
                h = add_same(h, s)?;
                tap(t, &format!("off.skip{i}"), &h);
            }
            h = relu(self.deconv_bn[i].forward(self.deconv[i].forward(h)));
            tap(t, &format!("off.up{i}"), &h);
        }
        let h = self.cb[1].forward(self.cb[0].forward(h, "off.cb1", t), "off.cb2", t);
        let [b, c, hh, ww] = h.dims();
        let rows = self.pos_encoding.dims()[0];
        if hh * ww > rows {
            return Err(TrainError::Data(format!(
                "a {hh}x{ww} map needs {} position rows, the checkpoint has {rows}",
                hh * ww
            )));
        }
        let pos = self
            .pos_encoding
            .val()
            .narrow(0, 0, hh * ww)
            .reshape([1, hh * ww, c]);
        let flat = h.reshape([b, c, hh * ww]).swap_dims(1, 2) + pos;
        tap(t, "off.tok", &flat);
        let a = self.attn.forward(flat);
        tap(t, "off.attn", &a);
        let pooled = a.mean_dim(1).reshape([b, c]);
        tap(t, "off.pool", &pooled);
        let k = self.fc_mu.weight.dims()[1] / 2;
        Ok(self.fc_mu.forward(pooled).reshape([b, k, 2]))
    }

    fn trajectory_head(&self, feat: Tensor<2>, t: &mut Tap) -> Tensor<2> {
        let tk = &self.tokens;
        let mut x = self.downproject.forward(feat) + self.token_offset();
        tap(t, "off.t0", &x);
        for (i, blk) in tk.blocks.iter().enumerate() {
            let n = format!("off.b{i}");
            let h = blk.norm1.forward(x.clone());
            tap(t, &format!("{n}.ln1"), &h);
            let p = blk.proj.forward(blk.v.forward(h));
            tap(t, &format!("{n}.proj"), &p);
            x = x + p;
            tap(t, &format!("{n}.res1"), &x);
            x = mlp_residual(x, &blk.norm2, &blk.fc1, &blk.fc2, &n, t);
        }
        let memory = tk.norm.forward(x);
        tap(t, "off.norm", &memory);
        let [b, _] = memory.dims();
        let z = Tensor::zeros([b, self.latent], &memory.device());
        let h = self.dec[0].forward(Tensor::cat(vec![z, memory], 1));
        tap(t, "off.dec0", &h);
        let h = elu(h, 1.0);
        tap(t, "off.elu", &h);
        self.dec[1].forward(h)
    }

    /// `pos_embed + time_pe[0]`, `[1, E]`: what the transformer adds to its one token.
    pub fn token_offset(&self) -> Tensor<2> {
        let tk = &self.tokens;
        let e = tk.pos_embed.dims()[2];
        tk.pos_embed.val().reshape([1, e]) + tk.time_pe.val().narrow(1, 0, 1).reshape([1, e])
    }
}

/// `a + b` when their shapes agree (the U-Net skips need a crop that is a
/// multiple of 32).
fn add_same(a: Tensor<4>, b: Tensor<4>) -> Result<Tensor<4>, TrainError> {
    if a.dims() != b.dims() {
        return Err(TrainError::Data(format!(
            "decoder skip of shape {:?} meets {:?}: the crop side must be a multiple of 32",
            a.dims(),
            b.dims()
        )));
    }
    Ok(a + b)
}

/// Checkpoint key patterns to this module's paths, applied in order.
fn remapper() -> Result<KeyRemapper, TrainError> {
    let mut pairs: Vec<(String, String)> = vec![
        // The transformer first: its `encoder.` prefix is not the backbone's.
        (r"^encoder\.pos_embed$".into(), "tokens.pos_embed".into()),
        (r"^encoder\.time_embed\.pe$".into(), "tokens.time_pe".into()),
        (r"^encoder\.norm\.".into(), "tokens.norm.".into()),
        (
            r"^encoder\.encoder_blocks\.(\d+)\.attn\.proj_v\.".into(),
            "tokens.blocks.$1.v.".into(),
        ),
        (
            r"^encoder\.encoder_blocks\.(\d+)\.attn\.proj\.".into(),
            "tokens.blocks.$1.proj.".into(),
        ),
        (
            r"^encoder\.encoder_blocks\.(\d+)\.mlp\.".into(),
            "tokens.blocks.$1.".into(),
        ),
        (
            r"^encoder\.encoder_blocks\.".into(),
            "tokens.blocks.".into(),
        ),
        (
            r"^r3m\.convnet\.conv1\.".into(),
            "backbone.stem.conv.".into(),
        ),
        (r"^r3m\.convnet\.bn1\.".into(), "backbone.stem.bn.".into()),
        (r"^self_attention\.".into(), "attn.".into()),
        (r"^hand_head\.cvae\.dec_MLP\.0\.".into(), "dec.0.".into()),
        (r"^hand_head\.cvae\.dec_MLP\.2\.".into(), "dec.1.".into()),
    ];
    for stage in 0..4 {
        for block in 0..2 {
            pairs.push((
                format!(r"^r3m\.convnet\.layer{}\.{block}\.", stage + 1),
                format!("backbone.blocks.{}.", 2 * stage + block),
            ));
        }
    }
    for (from, to) in [
        ("conv1.", "conv1.conv."),
        ("bn1.", "conv1.bn."),
        ("conv2.", "conv2.conv."),
        ("bn2.", "conv2.bn."),
        ("downsample.0.", "down.conv."),
        ("downsample.1.", "down.bn."),
    ] {
        pairs.push((
            format!(r"^(backbone\.blocks\.\d+)\.{}", regex_escape(from)),
            format!("$1.{to}"),
        ));
    }
    for i in 0..3 {
        pairs.push((format!(r"^deconv{}\.", i + 1), format!("deconv.{i}.")));
        pairs.push((format!(r"^bn{}\.", i + 1), format!("deconv_bn.{i}.")));
    }
    for i in 0..2 {
        pairs.push((format!(r"^cb{}\.conv\.", i + 1), format!("cb.{i}.conv.")));
        pairs.push((format!(r"^cb{}\.norm\.", i + 1), format!("cb.{i}.bn.")));
    }
    KeyRemapper::from_patterns(pairs)
        .map_err(|e| TrainError::Checkpoint(format!("key patterns: {e}")))
}

fn regex_escape(s: &str) -> String {
    s.replace('.', r"\.")
}

/// Loads a released-layout checkpoint (a bare `state_dict` saved by
/// `torch.save`): the sizes from its tensors, then every tensor the forward
/// uses, by burn's PyTorch reader; a missing or misshapen tensor is named.
pub fn load_checkpoint(
    path: &Path,
    device: &Device,
) -> Result<(OfficialNet, OfficialConfig), TrainError> {
    let reader = PytorchReader::new(path)
        .map_err(|e| bad(path, format!("not a PyTorch checkpoint: {e}")))?;
    let shapes: Shapes = reader
        .tensors()
        .iter()
        .map(|(k, t)| (k.clone(), t.shape().to_vec()))
        .collect();
    drop(reader);
    let cfg = OfficialConfig::from_shapes(path, &shapes)?;
    let mut net = OfficialNet::new(&cfg, device);
    let mut store = PytorchStore::from_file(path)
        .remap(remapper()?)
        .map_indices_contiguous(false)
        .allow_partial(false);
    let result = net.load_from(&mut store).map_err(|e| bad(path, e))?;
    if !result.errors.is_empty() || !result.missing.is_empty() {
        return Err(bad(
            path,
            format!(
                "tensors missing {:?}, errors {:?}",
                result.missing, result.errors
            ),
        ));
    }
    Ok((net, cfg))
}
