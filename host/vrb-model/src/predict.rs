//! Running a model on a whole image: crop a box (or the centred square),
//! resize it to the network's input, run the int8 core or the f32 twin, and
//! map the affordance back to the image's pixels.
//!
//! The network predicts waypoints as offsets from the first one; in image
//! pixels the trajectory is anchored at the mean of the contact points (the
//! labels' first waypoint is the hand at contact, which the contacts surround).

use std::path::Path;

use burn::tensor::Device;
use image::RgbImage;
use image::imageops::FilterType;
use serde::Serialize;
use vrb_core::affordance::Affordance;

use crate::TrainError;
use crate::config::NetConfig;
use crate::export::Exported;
use crate::int8::Int8Engine;
use crate::net::{AffordanceNet, image_tensor};
use crate::official::{CROP as OFFICIAL_CROP, OfficialNet};
use crate::quantize::values;

/// Smallest box side accepted, pixels.
pub const MIN_BOX: u32 = 8;

/// A rectangle in image pixels (top-left corner, size).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct PixelBox {
    /// Left column.
    pub x: u32,
    /// Top row.
    pub y: u32,
    /// Width.
    pub w: u32,
    /// Height.
    pub h: u32,
}

impl PixelBox {
    /// The largest centred square of a `width x height` image.
    pub fn centre_square(width: u32, height: u32) -> Self {
        let s = width.min(height);
        Self {
            x: (width - s) / 2,
            y: (height - s) / 2,
            w: s,
            h: s,
        }
    }

    /// Parses `x,y,w,h` (pixels).
    pub fn parse(s: &str) -> Result<Self, vrb_choice::InvalidValue> {
        let bad = |why: String| vrb_choice::InvalidValue::new("--box", s, why);
        let v: Vec<u32> = s
            .split(',')
            .map(|p| p.trim().parse::<u32>())
            .collect::<Result<_, _>>()
            .map_err(|e| bad(format!("{e}; expected x,y,w,h in pixels")))?;
        match v[..] {
            [x, y, w, h] => Ok(Self { x, y, w, h }),
            _ => Err(bad(format!("{} numbers, expected 4 (x,y,w,h)", v.len()))),
        }
    }

    /// Checks the box lies inside a `width x height` image and is not too small.
    pub fn check(&self, width: u32, height: u32) -> Result<(), String> {
        let inside = self.x.checked_add(self.w).is_some_and(|r| r <= width)
            && self.y.checked_add(self.h).is_some_and(|b| b <= height);
        if !inside {
            return Err(format!(
                "box {},{},{},{} leaves the {width}x{height} image",
                self.x, self.y, self.w, self.h
            ));
        }
        if self.w < MIN_BOX || self.h < MIN_BOX {
            return Err(format!(
                "box {},{},{},{} is smaller than {MIN_BOX} px",
                self.x, self.y, self.w, self.h
            ));
        }
        Ok(())
    }
}

/// An affordance in the pixels of the crop the network saw.
#[derive(Clone, Debug, PartialEq)]
pub struct CropAffordance {
    /// Contact points, crop pixels.
    pub contacts: Vec<[f32; 2]>,
    /// Waypoint offsets from the first, crop pixels (the most probable
    /// hypothesis when there are several).
    pub waypoints: Vec<[f32; 2]>,
    /// Every trajectory hypothesis with its probability, when the network
    /// predicts more than one; empty otherwise.
    pub modes: Vec<TrajectoryMode>,
}

/// One trajectory hypothesis and the probability its score gives it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrajectoryMode {
    /// Softmax of the hypotheses' scores.
    pub probability: f32,
    /// Waypoints: offsets in a [`CropAffordance`], image pixels in a [`Prediction`].
    pub waypoints: Vec<[f32; 2]>,
}

/// The hypotheses of one sample's `waypoints` (M 2N values, crop
/// fractions) scaled by `s`, with their scores' softmax.
fn modes_of(waypoints: &[f32], logits: &[f32], s: f32) -> Vec<TrajectoryMode> {
    let m = logits.len().max(1);
    let top = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f32> = logits.iter().map(|l| (l - top).exp()).collect();
    let z: f32 = e.iter().sum();
    waypoints
        .chunks_exact(waypoints.len() / m)
        .zip(e)
        .map(|(w, e)| TrajectoryMode {
            probability: e / z,
            waypoints: w.chunks_exact(2).map(|c| [c[0] * s, c[1] * s]).collect(),
        })
        .collect()
}

/// An affordance in the pixels of the whole image.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Prediction {
    /// Contact points `[x, y]`, image pixels.
    pub contacts: Vec<[f32; 2]>,
    /// Waypoints `[x, y]`, image pixels, the first at the contacts' mean
    /// (the most probable hypothesis when there are several).
    pub waypoints: Vec<[f32; 2]>,
    /// Every trajectory hypothesis in image pixels, when the network
    /// predicts more than one.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub modes: Vec<TrajectoryMode>,
    /// `[width, height]` of the image.
    pub image_size: [u32; 2],
    /// The box that was cropped.
    pub crop_box: PixelBox,
    /// `int8` or `f32`.
    pub engine: &'static str,
}

/// A loaded model: the int8 blob the core runs, or exported f32 weights.
pub enum Engine {
    /// A `.vrbq` blob, checked and loaded once, run by vrb-core.
    Int8(Box<Int8Engine>),
    /// Exported SafeTensors weights, run by burn.
    F32 {
        /// The network.
        net: Box<AffordanceNet>,
        /// Its configuration.
        cfg: NetConfig,
        /// Where it runs.
        device: Device,
    },
    /// The released VRB network from its PyTorch checkpoint, run by burn.
    Official {
        /// The network.
        net: Box<OfficialNet>,
        /// Where it runs.
        device: Device,
    },
}

/// Whether `path` names a PyTorch checkpoint (`.pth`, `.pt`, `.pth.tar`).
pub fn is_pytorch(path: &Path) -> bool {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    [".pth", ".pt", ".pth.tar"]
        .iter()
        .any(|e| name.ends_with(e))
}

fn model_err(path: &Path, what: String) -> TrainError {
    TrainError::Checkpoint(format!("{}: {what}", path.display()))
}

impl Engine {
    /// Opens a model by its extension: `.vrbq` (int8), `.safetensors` (f32)
    /// or a released VRB PyTorch checkpoint (`.pth`, `.pth.tar`).
    pub fn open(path: &Path) -> Result<Self, TrainError> {
        if is_pytorch(path) {
            let device = Device::flex();
            let (net, _) = crate::official::load_checkpoint(path, &device)?;
            return Ok(Engine::Official {
                net: Box::new(net),
                device,
            });
        }
        match path.extension().and_then(|e| e.to_str()) {
            Some("vrbq") => {
                let blob = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
                let e = Int8Engine::new(blob)
                    .map_err(|e| model_err(path, format!("not a loadable .vrbq blob: {e:?}")))?;
                Ok(Engine::Int8(Box::new(e)))
            }
            Some("safetensors") => {
                let device = Device::flex();
                Ok(match crate::export::load_exported(path, &device)? {
                    Exported::Affordance(net, cfg) => Engine::F32 { net, cfg, device },
                    Exported::Official(net, _) => Engine::Official { net, device },
                })
            }
            _ => Err(model_err(
                path,
                "unknown model kind: expected a .vrbq, .safetensors or .pth(.tar) file".into(),
            )),
        }
    }

    /// The int8 engine of a blob in memory (checked and loaded here).
    pub fn int8(blob: Vec<u8>) -> Result<Self, TrainError> {
        let e = Int8Engine::new(blob).map_err(|e| TrainError::Checkpoint(format!("{e:?}")))?;
        Ok(Engine::Int8(Box::new(e)))
    }

    /// The int8 engine split over `n` threads; the f32 engines run on
    /// burn's one thread and refuse `n > 1`.
    pub fn with_threads(self, n: usize) -> Result<Self, TrainError> {
        match self {
            Engine::Int8(e) => Ok(Engine::Int8(Box::new(e.with_threads(n)?))),
            other if n == 1 => Ok(other),
            _ => Err(TrainError::Input(format!(
                "--threads {n}: only the int8 engine (a .vrbq blob) runs on several threads"
            ))),
        }
    }

    /// Input `(width, height)` in pixels.
    pub fn input_size(&self) -> (usize, usize) {
        match self {
            Engine::Int8(e) => e.input_size(),
            Engine::F32 { cfg, .. } => (cfg.crop, cfg.crop),
            Engine::Official { .. } => (OFFICIAL_CROP, OFFICIAL_CROP),
        }
    }

    /// `int8` or `f32`.
    pub fn kind(&self) -> &'static str {
        match self {
            Engine::Int8(_) => "int8",
            Engine::F32 { .. } => "f32",
            Engine::Official { .. } => "f32-official",
        }
    }

    /// Whether [`Engine::pooled_features`] works (the f32 networks).
    pub fn has_features(&self) -> bool {
        !matches!(self, Engine::Int8(_))
    }

    /// The input size, when `rgb` is an RGB8 crop of it.
    fn checked_input(&self, rgb: &[u8]) -> Result<(usize, usize), TrainError> {
        let (w, h) = self.input_size();
        if rgb.len() != w * h * 3 {
            return Err(TrainError::Data(format!(
                "crop of {} bytes, the model takes {w}x{h} RGB",
                rgb.len()
            )));
        }
        Ok((w, h))
    }

    /// Runs on an RGB8 crop of exactly [`Engine::input_size`].
    pub fn run(&self, rgb: &[u8]) -> Result<CropAffordance, TrainError> {
        let (w, h) = self.checked_input(rgb)?;
        match self {
            Engine::Int8(e) => {
                let raw = e
                    .run(rgb)
                    .map_err(|e| TrainError::Checkpoint(format!("int8 run: {e:?}")))?;
                let a = Affordance::decode(&raw, w as f32, h as f32);
                Ok(CropAffordance {
                    contacts: a.contacts.iter().map(|p| [p.x, p.y]).collect(),
                    waypoints: a.waypoints.iter().map(|p| [p.dx, p.dy]).collect(),
                    modes: Vec::new(),
                })
            }
            Engine::F32 { net, cfg, device } => {
                let o = net.forward(image_tensor(rgb, w, h, device));
                let s = cfg.crop as f32;
                let px = |v: Vec<f32>| v.chunks_exact(2).map(|c| [c[0] * s, c[1] * s]).collect();
                let contacts = px(values(o.contacts));
                let Some(logits) = o.mode_logits else {
                    return Ok(CropAffordance {
                        contacts,
                        waypoints: px(values(o.waypoints)),
                        modes: Vec::new(),
                    });
                };
                let modes = modes_of(&values(o.waypoints), &values(logits), s);
                let best = modes
                    .iter()
                    .max_by(|a, b| a.probability.total_cmp(&b.probability))
                    .map(|m| m.waypoints.clone())
                    .unwrap_or_default();
                Ok(CropAffordance {
                    contacts,
                    waypoints: best,
                    modes,
                })
            }
            Engine::Official { net, device } => {
                let (c, wp) = net.fractions(image_tensor(rgb, w, h, device))?;
                let s = OFFICIAL_CROP as f32;
                let px = |v: Vec<f32>| v.chunks_exact(2).map(|c| [c[0] * s, c[1] * s]).collect();
                Ok(CropAffordance {
                    contacts: px(c),
                    waypoints: px(wp),
                    modes: Vec::new(),
                })
            }
        }
    }
}

impl Engine {
    /// The encoder's pooled features of an RGB8 crop of exactly
    /// [`Engine::input_size`]. Only the f32 model has them: the int8 engine
    /// runs the network end to end in the core without exposing its layers.
    pub fn pooled_features(&self, rgb: &[u8]) -> Result<Vec<f32>, TrainError> {
        let (w, h) = self.checked_input(rgb)?;
        match self {
            Engine::Int8(_) => Err(TrainError::Data(
                "encoder features need the f32 model (.safetensors), not the int8 blob".into(),
            )),
            Engine::F32 { net, device, .. } => {
                Ok(values(net.pooled(image_tensor(rgb, w, h, device))))
            }
            Engine::Official { net, device } => {
                let [.., c4] = net
                    .backbone
                    .stages(image_tensor(rgb, w, h, device), &mut None);
                Ok(values(c4.mean_dim(3).mean_dim(2)))
            }
        }
    }

    /// [`Engine::pooled_features`] of `bbox` in `image`, resized to the input.
    pub fn crop_features(&self, image: &RgbImage, bbox: PixelBox) -> Result<Vec<f32>, TrainError> {
        self.pooled_features(self.input_crop(image, bbox)?.as_raw())
    }

    /// `bbox` of `image` (checked) resized to the model's input.
    fn input_crop(&self, image: &RgbImage, bbox: PixelBox) -> Result<RgbImage, TrainError> {
        let (w, h) = self.input_size();
        crop_resized(image, bbox, w as u32, h as u32)
    }
}

/// `bbox` of `image` (checked) resized to `w x h` (triangle filter).
pub fn crop_resized(
    image: &RgbImage,
    bbox: PixelBox,
    w: u32,
    h: u32,
) -> Result<RgbImage, TrainError> {
    let (iw, ih) = image.dimensions();
    bbox.check(iw, ih).map_err(TrainError::Input)?;
    let sub = image::imageops::crop_imm(image, bbox.x, bbox.y, bbox.w, bbox.h).to_image();
    Ok(image::imageops::resize(&sub, w, h, FilterType::Triangle))
}

/// The image files of `dir` (PNG, JPEG), sorted.
pub fn image_files(dir: &Path) -> Result<Vec<std::path::PathBuf>, TrainError> {
    let entries = std::fs::read_dir(dir).map_err(|e| TrainError::io(dir, e))?;
    let mut files: Vec<_> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
            ["png", "jpg", "jpeg"].contains(&ext.to_ascii_lowercase().as_str())
        })
        .collect();
    files.sort();
    Ok(files)
}

/// Decodes an image file to RGB8; the error names the file.
pub fn read_image(path: &Path) -> Result<RgbImage, TrainError> {
    let img = image::open(path)
        .map_err(|e| TrainError::Input(format!("{}: cannot decode image: {e}", path.display())))?;
    Ok(img.to_rgb8())
}

/// Crops `bbox` (default: the centred square), resizes, runs, maps back.
pub fn predict(
    engine: &Engine,
    image: &RgbImage,
    bbox: Option<PixelBox>,
) -> Result<Prediction, TrainError> {
    let (iw, ih) = image.dimensions();
    let b = bbox.unwrap_or_else(|| PixelBox::centre_square(iw, ih));
    let (w, h) = engine.input_size();
    let a = engine.run(engine.input_crop(image, b)?.as_raw())?;
    let (sx, sy) = (b.w as f32 / w as f32, b.h as f32 / h as f32);
    let contacts: Vec<[f32; 2]> = a
        .contacts
        .iter()
        .map(|p| [b.x as f32 + p[0] * sx, b.y as f32 + p[1] * sy])
        .collect();
    let n = contacts.len().max(1) as f32;
    let anchor = contacts
        .iter()
        .fold([0.0, 0.0], |s, p| [s[0] + p[0] / n, s[1] + p[1] / n]);
    let to_image = |w: &[[f32; 2]]| -> Vec<[f32; 2]> {
        w.iter()
            .map(|d| [anchor[0] + d[0] * sx, anchor[1] + d[1] * sy])
            .collect()
    };
    let modes = a
        .modes
        .iter()
        .map(|m| TrajectoryMode {
            probability: m.probability,
            waypoints: to_image(&m.waypoints),
        })
        .collect();
    Ok(Prediction {
        contacts,
        waypoints: to_image(&a.waypoints),
        modes,
        image_size: [iw, ih],
        crop_box: b,
        engine: engine.kind(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_parse_and_check() {
        assert_eq!(
            PixelBox::parse("10, 20,30,40").unwrap(),
            PixelBox {
                x: 10,
                y: 20,
                w: 30,
                h: 40
            }
        );
        assert!(
            PixelBox::parse("1,2,3")
                .unwrap_err()
                .why
                .contains("3 numbers")
        );
        assert!(
            PixelBox::parse("1,2,x,4")
                .unwrap_err()
                .to_string()
                .contains("`1,2,x,4`")
        );
        assert!(
            PixelBox::parse("0,0,100,10")
                .unwrap()
                .check(99, 99)
                .is_err()
        );
        assert!(PixelBox::parse("0,0,4,40").unwrap().check(99, 99).is_err());
        assert!(
            PixelBox::parse("4294967295,0,9,9")
                .unwrap()
                .check(99, 99)
                .is_err()
        );
        assert_eq!(
            PixelBox::centre_square(456, 256),
            PixelBox {
                x: 100,
                y: 0,
                w: 256,
                h: 256
            }
        );
    }

    #[test]
    fn predictions_map_back_to_the_image() {
        // The f32 engine on a box at (40, 10): contacts land inside the box
        // and equal the crop's prediction scaled and shifted.
        let device = Device::flex();
        let cfg = NetConfig::tiny();
        let net = AffordanceNet::new(&cfg, &device);
        let engine = Engine::F32 {
            net: Box::new(net),
            cfg: cfg.clone(),
            device,
        };
        let img = RgbImage::from_fn(300, 210, |x, y| image::Rgb([x as u8, y as u8, 90]));
        let b = PixelBox {
            x: 40,
            y: 10,
            w: 192,
            h: 192,
        };
        let p = predict(&engine, &img, Some(b)).unwrap();
        assert_eq!(p.image_size, [300, 210]);
        assert_eq!(p.contacts.len(), 5);
        assert_eq!(p.waypoints.len(), 5);
        let sub = image::imageops::crop_imm(&img, 40, 10, 192, 192).to_image();
        let crop = image::imageops::resize(&sub, 96, 96, FilterType::Triangle);
        let a = engine.run(crop.as_raw()).unwrap();
        for (q, c) in p.contacts.iter().zip(&a.contacts) {
            assert!((q[0] - (40.0 + 2.0 * c[0])).abs() < 1e-3);
            assert!((q[1] - (10.0 + 2.0 * c[1])).abs() < 1e-3);
            assert!(q[0] >= 40.0 && q[0] <= 232.0 && q[1] >= 10.0 && q[1] <= 202.0);
        }
        let e = predict(&engine, &img, Some(PixelBox { x: 200, ..b })).unwrap_err();
        assert!(e.to_string().contains("leaves the 300x210 image"), "{e}");
    }
}
