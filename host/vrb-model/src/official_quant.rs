//! The released VRB network to a `.vrbq` blob the core runs.
//!
//! Uses the core's existing operators only; the algebra that makes that
//! possible is exact in f32 before quantization:
//! - batch norms after the transposed convolutions fold into them;
//! - the per-pixel attention `out_proj(W_v x + b_v)` is one linear layer;
//! - each single-token transformer block's `proj(W_v x)` is one linear layer;
//! - `pos_embed + time_pe[0]` folds into `downproject`'s bias;
//! - the CVAE decoder's zero latent drops its columns from the first layer;
//! - the demo reads waypoints with y up: the last layer's y rows are negated,
//!   so the blob's waypoints follow the core's convention (y down), as the
//!   f32 engine's do.
//!
//! Contacts come out of a linear layer as `[1, 1, 2K]` Q16 crop fractions.

use burn::module::Param;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Tensor, TensorData};
use vrb_core::model::format::InputSpec;
use vrb_core::quant::QParams;
use vrb_core::stats::median;

use crate::calib::Ranges;
use crate::official::{CROP, OfficialNet};
use crate::quantize::{COORD_SCALE, Emitter, QuantError, values};

/// A linear layer from burn-layout `[in, out]` weights and a bias.
fn linear_of(w: Tensor<2>, b: Tensor<1>, device: &Device) -> Linear {
    let [i, o] = w.dims();
    let mut l = LinearConfig::new(i, o).init(device);
    l.weight = Param::from_tensor(w);
    l.bias = Some(Param::from_tensor(b));
    l
}

fn bias_or_zeros(l: &Linear) -> Tensor<1> {
    let [_, o] = l.weight.dims();
    match &l.bias {
        Some(b) => b.val(),
        None => Tensor::zeros([o], &l.weight.device()),
    }
}

/// The f32 layers the blob is built from, each the composition of released ones.
struct Folded {
    pixel_attn: Linear,
    downproject: Linear,
    blocks: Vec<Linear>,
    dec0: Linear,
    dec1: Linear,
}

fn fold(net: &OfficialNet, device: &Device) -> Folded {
    let a = &net.attn;
    let [c3, _] = a.in_proj_weight.dims();
    let c = c3 / 3;
    let wv = a.in_proj_weight.val().narrow(0, 2 * c, c); // [out, in], PyTorch layout
    let bv = a.in_proj_bias.val().narrow(0, 2 * c, c);
    let wo = a.out_proj.weight.val(); // [in, out]
    let pixel_attn = linear_of(
        wv.transpose().matmul(wo.clone()),
        bv.reshape([1, c]).matmul(wo).reshape([c]) + bias_or_zeros(&a.out_proj),
        device,
    );
    let dp = &net.downproject;
    let e = dp.weight.dims()[1];
    let downproject = linear_of(
        dp.weight.val(),
        bias_or_zeros(dp) + net.token_offset().reshape([e]),
        device,
    );
    let blocks = net
        .tokens
        .blocks
        .iter()
        .map(|b| {
            linear_of(
                b.v.weight.val().matmul(b.proj.weight.val()),
                bias_or_zeros(&b.proj),
                device,
            )
        })
        .collect();
    let d0 = &net.dec[0];
    let [rows, _] = d0.weight.dims();
    let dec0 = linear_of(
        d0.weight.val().narrow(0, net.latent, rows - net.latent),
        bias_or_zeros(d0),
        device,
    );
    let d1 = &net.dec[1];
    let [_, outs] = d1.weight.dims();
    let flip: Vec<f32> = (0..outs)
        .map(|i| if i % 2 == 1 { -1.0 } else { 1.0 })
        .collect();
    let flip = Tensor::<1>::from_data(TensorData::new(flip, [outs]), device);
    let dec1 = linear_of(
        d1.weight.val() * flip.clone().reshape([1, outs]),
        bias_or_zeros(d1) * flip,
        device,
    );
    Folded {
        pixel_attn,
        downproject,
        blocks,
        dec0,
        dec1,
    }
}

/// Quantize the released network with `ranges` from
/// [`OfficialNet::forward_tapped`] on calibration crops.
pub fn build_official_blob(
    net: &OfficialNet,
    ranges: &Ranges,
    device: &Device,
) -> Result<Vec<u8>, QuantError> {
    let f = fold(net, device);
    let mut e = Emitter::new("official", ranges);
    let (input, lut) = e.input(CROP);
    let [_, c2, c3, c4] = e.encoder(&net.backbone, input)?;

    // Contacts.
    let mut h = c4;
    for (i, skip) in [None, Some(c3), Some(c2)].into_iter().enumerate() {
        if let Some(s) = skip {
            h = e.add(h, s, false, &format!("off.skip{i}"))?;
        }
        h = e.conv_transpose(
            &net.deconv[i],
            Some(&net.deconv_bn[i]),
            h,
            &format!("off.up{i}"),
        )?;
    }
    let h = e.conv_bn(&net.cb[0], h, "off.cb1")?;
    let h = e.conv_bn(&net.cb[1], h, "off.cb2")?;
    let d = e.dims(h);
    let rows = d.pixels();
    let pos = values(
        net.pos_encoding
            .val()
            .narrow(0, 0, rows)
            .reshape([rows, d.c as usize]),
    );
    let (lo, hi) = pos
        .iter()
        .fold((0f32, 0f32), |(a, b), &v| (a.min(v), b.max(v)));
    let pos_q = QParams::from_range(lo, hi);
    let pos_vals: Vec<i8> = pos.iter().map(|&v| pos_q.quantize(v)).collect();
    let pos_t = e.g.constant(d, pos_q, &pos_vals);
    let tok = e.add(h, pos_t, false, "off.tok")?;
    let a = e.linear(&f.pixel_attn, tok, false, "off.attn", None)?;
    let pooled = e.global_avg_pool(a, "off.pool")?;
    let coord = QParams {
        scale: COORD_SCALE,
        zero_point: 0,
    };
    let contacts = e.linear(
        &net.fc_mu,
        pooled,
        false,
        "contacts",
        Some((coord, COORD_SCALE)),
    )?;

    // Waypoints.
    let feat = e.global_avg_pool(c4, "off.feat")?;
    let mut x = e.linear(&f.downproject, feat, false, "off.t0", None)?;
    for (i, (blk, vp)) in net.tokens.blocks.iter().zip(&f.blocks).enumerate() {
        let n = format!("off.b{i}");
        let h = e.layer_norm(&blk.norm1, x, &format!("{n}.ln1"))?;
        let p = e.linear(vp, h, false, &format!("{n}.proj"), None)?;
        x = e.add(x, p, false, &format!("{n}.res1"))?;
        x = e.mlp_residual(x, &blk.norm2, &blk.fc1, &blk.fc2, &n, device)?;
    }
    let m = e.layer_norm(&net.tokens.norm, x, "off.norm")?;
    let h = e.linear(&f.dec0, m, false, "off.dec0", None)?;
    let h = e.elu(h, "off.elu")?;
    let px = QParams {
        scale: COORD_SCALE * CROP as f32,
        zero_point: 0,
    };
    let waypoints = e.linear(&f.dec1, h, false, "traj.out", Some((px, COORD_SCALE)))?;
    e.g.finish(InputSpec { tensor: input, lut }, contacts, waypoints)
        .map_err(QuantError::Write)
}

/// Calibrate on `images` (RGB8, 224 x 224 crops) and build the blob.
pub fn calibrate_and_build_official(
    net: &OfficialNet,
    images: &[Vec<u8>],
    device: &Device,
) -> Result<Vec<u8>, crate::TrainError> {
    let mut ranges = Ranges::default();
    for img in images {
        let x = crate::net::image_tensor(img, CROP, CROP, device);
        net.forward_tapped(x, &mut Some(&mut ranges))?;
    }
    build_official_blob(net, &ranges, device)
        .map_err(|e| crate::TrainError::Checkpoint(e.to_string()))
}

/// `vrb-host quantize --checkpoint`: the blob beside the f32 network on the
/// calibration images (centre squares at 224 px).
#[derive(Clone, Debug, serde::Serialize)]
#[allow(missing_docs)]
pub struct OfficialQuantReport {
    pub checkpoint: String,
    /// Blob size.
    pub blob_bytes: usize,
    /// Images calibrated on and compared.
    pub images: usize,
    /// Median over images of the worst contact distance, int8 vs f32, crop pixels.
    pub contact_px_int8_vs_f32: f32,
    /// The same for waypoints.
    pub waypoint_px_int8_vs_f32: f32,
}

impl std::fmt::Display for OfficialQuantReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} to int8 ({} bytes), calibrated on {} images",
            self.checkpoint, self.blob_bytes, self.images
        )?;
        write!(
            f,
            "  int8 vs f32 (median of the worst point per image, crop pixels): contacts {:.2} px, waypoints {:.2} px",
            self.contact_px_int8_vs_f32, self.waypoint_px_int8_vs_f32
        )
    }
}

/// Loads the checkpoint, calibrates on every image of `images` and compares.
pub fn quantize_checkpoint(
    path: &std::path::Path,
    images: &std::path::Path,
) -> Result<(Vec<u8>, OfficialQuantReport), crate::TrainError> {
    use crate::predict::{Engine, PixelBox, crop_resized, read_image};
    let device = Device::flex();
    let (net, _) = crate::official::load_checkpoint(path, &device)?;
    let files = crate::predict::image_files(images)?;
    if files.is_empty() {
        return Err(crate::TrainError::Data(format!(
            "{}: no PNG or JPEG images to calibrate on",
            images.display()
        )));
    }
    let mut crops = Vec::with_capacity(files.len());
    for f in &files {
        let img = read_image(f)?;
        let (w, h) = img.dimensions();
        let side = CROP as u32;
        let crop = crop_resized(&img, PixelBox::centre_square(w, h), side, side)
            .map_err(|e| crate::TrainError::Data(format!("{}: {e}", f.display())))?;
        crops.push(crop.into_raw());
    }
    let blob = calibrate_and_build_official(&net, &crops, &device)?;
    let engine = Engine::Official {
        net: Box::new(net),
        device,
    };
    let int8 = Engine::int8(blob.clone())?;
    let (mut dc, mut dw) = (Vec::new(), Vec::new());
    for c in &crops {
        let (a, b) = (int8.run(c)?, engine.run(c)?);
        dc.push(worst(&a.contacts, &b.contacts));
        dw.push(worst(&a.waypoints, &b.waypoints));
    }
    let report = OfficialQuantReport {
        checkpoint: path.display().to_string(),
        blob_bytes: blob.len(),
        images: crops.len(),
        contact_px_int8_vs_f32: median(&mut dc).unwrap_or(0.0),
        waypoint_px_int8_vs_f32: median(&mut dw).unwrap_or(0.0),
    };
    Ok((blob, report))
}

fn worst(p: &[[f32; 2]], q: &[[f32; 2]]) -> f32 {
    p.iter()
        .zip(q)
        .map(|(u, v)| (u[0] - v[0]).hypot(u[1] - v[1]))
        .fold(0.0, f32::max)
}
