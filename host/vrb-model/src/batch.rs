//! A model over a folder of people's own images: `vrb-host infer --images`.
//!
//! Boxes come from a JSON object of COCO-style `[x, y, w, h]` per file name
//! (a missing or `null` entry: the centred square). Results go to
//! `OUT/predictions.jsonl`, one line per image appended and synced as it is
//! done, and overlays to `OUT/overlays/`; a re-run skips the images already in
//! the file, so an interrupted run resumes. A file that cannot be read or
//! run is named in the report and skipped.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::TrainError;
use crate::predict::{Engine, PixelBox, Prediction, predict, read_image};

/// Boxes per image file name.
pub type Boxes = BTreeMap<String, PixelBox>;

/// Parses a boxes file: `{"img.jpg": [x, y, w, h], "other.png": null, ...}`.
pub fn read_boxes(path: &Path) -> Result<Boxes, TrainError> {
    let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
    let bad = |what: String| TrainError::Input(format!("{}: {what}", path.display()));
    let v: serde_json::Value =
        serde_json::from_slice(&bytes).map_err(|e| bad(format!("not JSON: {e}")))?;
    let obj = v
        .as_object()
        .ok_or_else(|| bad("expected an object of file name -> [x, y, w, h]".into()))?;
    let mut boxes = Boxes::new();
    for (name, b) in obj {
        if b.is_null() {
            continue;
        }
        let nums: Option<Vec<f64>> = b
            .as_array()
            .map(|a| a.iter().map(serde_json::Value::as_f64).collect())
            .and_then(|v: Option<Vec<f64>>| v);
        let px =
            |x: f64| (x.is_finite() && x >= 0.0 && x < u32::MAX as f64).then(|| x.round() as u32);
        let parsed = match nums.as_deref() {
            Some(&[x, y, w, h]) => px(x).zip(px(y)).zip(px(w).zip(px(h))),
            _ => None,
        };
        let ((x, y), (w, h)) = parsed.ok_or_else(|| {
            bad(format!(
                "`{name}`: {b} is not [x, y, w, h] in non-negative pixels"
            ))
        })?;
        boxes.insert(name.clone(), PixelBox { x, y, w, h });
    }
    Ok(boxes)
}

/// One line of `predictions.jsonl`.
#[derive(Serialize, serde::Deserialize)]
struct Line {
    image: String,
    #[serde(flatten)]
    prediction: serde_json::Value,
}

/// A file that was not run, and why.
#[derive(Clone, Debug, Serialize)]
#[allow(missing_docs)]
pub struct Skipped {
    pub file: String,
    pub error: String,
}

/// What a batch did.
#[derive(Clone, Debug, Serialize)]
pub struct BatchReport {
    /// Image files found.
    pub images: usize,
    /// Run now.
    pub done: usize,
    /// Already in `predictions.jsonl` from an earlier run.
    pub resumed: usize,
    /// Not run.
    pub skipped: Vec<Skipped>,
    /// `predictions.jsonl`.
    pub predictions: PathBuf,
}

impl std::fmt::Display for BatchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} images: {} run, {} from an earlier run, {} skipped -> {}",
            self.images,
            self.done,
            self.resumed,
            self.skipped.len(),
            self.predictions.display()
        )?;
        for s in &self.skipped {
            write!(f, "\n  skipped {}: {}", s.file, s.error)?;
        }
        Ok(())
    }
}

/// Names already in `predictions.jsonl` (a torn last line is ignored).
fn done_names(path: &Path) -> Result<HashSet<String>, TrainError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(HashSet::new()),
        Err(e) => return Err(TrainError::io(path, e)),
    };
    let (lines, _) = vrb_durable::complete_lines(&text);
    lines
        .iter()
        .map(|(n, l)| {
            serde_json::from_str::<Line>(l)
                .map(|line| line.image)
                .map_err(|e| TrainError::Input(format!("{}:{n}: {e}", path.display())))
        })
        .collect()
}

/// Runs `engine` on every image of `dir` into `out`, calling `progress`
/// with (done so far, total) after each.
pub fn run_folder(
    engine: &Engine,
    dir: &Path,
    boxes: &Boxes,
    out: &Path,
    progress: &dyn Fn(usize, usize),
) -> Result<BatchReport, TrainError> {
    let files = crate::predict::image_files(dir)?;
    let overlays = out.join("overlays");
    std::fs::create_dir_all(&overlays).map_err(|e| TrainError::io(&overlays, e))?;
    let jsonl = out.join("predictions.jsonl");
    let already = done_names(&jsonl)?;
    let mut report = BatchReport {
        images: files.len(),
        done: 0,
        resumed: 0,
        skipped: Vec::new(),
        predictions: jsonl.clone(),
    };
    for (i, f) in files.iter().enumerate() {
        let name = f
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default()
            .to_string();
        if already.contains(&name) {
            report.resumed += 1;
        } else {
            match run_one(engine, f, boxes.get(&name).copied(), &overlays) {
                Ok(p) => {
                    let line = Line {
                        image: name,
                        prediction: serde_json::to_value(&p)
                            .map_err(|e| TrainError::Data(e.to_string()))?,
                    };
                    let text = serde_json::to_string(&line)
                        .map_err(|e| TrainError::Data(e.to_string()))?;
                    vrb_durable::append_line(&jsonl, &text)
                        .map_err(|e| TrainError::io(&jsonl, e))?;
                    report.done += 1;
                }
                Err(e) => report.skipped.push(Skipped {
                    file: f.display().to_string(),
                    error: e.to_string(),
                }),
            }
        }
        progress(i + 1, files.len());
    }
    Ok(report)
}

fn run_one(
    engine: &Engine,
    file: &Path,
    bbox: Option<PixelBox>,
    overlays: &Path,
) -> Result<Prediction, TrainError> {
    let img = read_image(file)?;
    let p = predict(engine, &img, bbox)?;
    let stem = file.file_stem().and_then(|s| s.to_str()).unwrap_or("image");
    let path = overlays.join(format!("{stem}.png"));
    let mut png = Vec::new();
    crate::overlay::draw(&img, &p)
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| TrainError::Data(format!("{}: {e}", path.display())))?;
    vrb_durable::write_atomic(&path, &png).map_err(|e| TrainError::io(&path, e))?;
    Ok(p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::NetConfig;
    use crate::net::AffordanceNet;
    use burn::tensor::Device;

    fn engine() -> Engine {
        let device = Device::flex();
        let cfg = NetConfig::tiny();
        Engine::F32 {
            net: Box::new(AffordanceNet::new(&cfg, &device)),
            cfg,
            device,
        }
    }

    #[test]
    fn boxes_parse_and_bad_entries_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("boxes.json");
        std::fs::write(&p, r#"{"a.png": [1, 2.4, 30, 40], "b.png": null}"#).unwrap();
        let b = read_boxes(&p).unwrap();
        assert_eq!(
            b["a.png"],
            PixelBox {
                x: 1,
                y: 2,
                w: 30,
                h: 40
            }
        );
        assert!(!b.contains_key("b.png"));
        std::fs::write(&p, r#"{"c.png": [1, -2, 30, 40]}"#).unwrap();
        let e = read_boxes(&p).unwrap_err().to_string();
        assert!(e.contains("boxes.json") && e.contains("`c.png`"), "{e}");
        std::fs::write(&p, r#"[1, 2]"#).unwrap();
        assert!(
            read_boxes(&p)
                .unwrap_err()
                .to_string()
                .contains("expected an object")
        );
    }

    #[test]
    fn a_folder_runs_skips_bad_files_and_resumes() {
        let dir = tempfile::tempdir().unwrap();
        let (imgs, out) = (dir.path().join("in"), dir.path().join("out"));
        std::fs::create_dir_all(&imgs).unwrap();
        for i in 0..3u8 {
            image::RgbImage::from_fn(120, 100, |x, y| image::Rgb([x as u8, y as u8, 40 * i]))
                .save(imgs.join(format!("{i}.png")))
                .unwrap();
        }
        std::fs::write(imgs.join("bad.jpg"), b"not a jpeg").unwrap();
        let boxes = Boxes::from([(
            "1.png".to_string(),
            PixelBox {
                x: 10,
                y: 5,
                w: 60,
                h: 60,
            },
        )]);
        let e = engine();
        let r = run_folder(&e, &imgs, &boxes, &out, &|_, _| {}).unwrap();
        assert_eq!((r.images, r.done, r.resumed), (4, 3, 0));
        assert_eq!(r.skipped.len(), 1);
        assert!(r.skipped[0].file.ends_with("bad.jpg"), "{:?}", r.skipped);
        let text = std::fs::read_to_string(&r.predictions).unwrap();
        assert_eq!(text.lines().count(), 3);
        assert!(
            text.contains(r#""crop_box":{"h":60,"w":60,"x":10,"y":5}"#),
            "{text}"
        );
        assert!(out.join("overlays/2.png").exists());
        // A torn last line (a kill mid-write) is dropped and that image redone.
        let cut = text.len() - 10;
        std::fs::write(&r.predictions, &text[..cut]).unwrap();
        let r = run_folder(&e, &imgs, &boxes, &out, &|_, _| {}).unwrap();
        assert_eq!((r.done, r.resumed), (1, 2));
        let text = std::fs::read_to_string(&r.predictions).unwrap();
        assert_eq!(text.lines().count(), 3);
        for l in text.lines() {
            serde_json::from_str::<serde_json::Value>(l).unwrap();
        }
    }
}
