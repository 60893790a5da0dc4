//! `vrb-host infer` and `vrb-host export`: wiring around vrb-model's
//! predictor, overlay and SafeTensors export.

use std::path::PathBuf;

use clap::Args;
use vrb_model::predict::{Engine, PixelBox, predict, read_image};

/// Run a model on one image.
#[derive(Args)]
pub struct InferArgs {
    /// `.vrbq` (int8, the core), `.safetensors` (f32, burn) or the released
    /// VRB checkpoint `model_checkpoint_1249.pth.tar` (f32, burn).
    #[arg(long)]
    model: PathBuf,
    /// Image (PNG or JPEG).
    #[arg(long, required_unless_present = "images", conflicts_with = "images")]
    image: Option<PathBuf>,
    /// A folder of images instead (with --out): results to OUT/predictions.jsonl
    /// and OUT/overlays/; a re-run resumes where the last one stopped.
    #[arg(long, requires = "out")]
    images: Option<PathBuf>,
    /// With --images: JSON object of file name -> COCO-style `[x, y, w, h]`
    /// (missing or null: the centred square).
    #[arg(long, requires = "images")]
    boxes: Option<PathBuf>,
    /// With --images: the output folder.
    #[arg(long, requires = "images")]
    out: Option<PathBuf>,
    /// Crop box `x,y,w,h` in image pixels (default: the centred square).
    #[arg(long, value_parser = PixelBox::parse, conflicts_with = "images")]
    r#box: Option<PixelBox>,
    /// Draw the contact heatmap and the trajectory arrow over the image (PNG).
    #[arg(long)]
    overlay: Option<PathBuf>,
    /// Threads the int8 engine splits each operator over.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Runs `infer`.
pub fn infer(a: InferArgs) -> Result<(), String> {
    let engine = Engine::open(&a.model)
        .and_then(|e| e.with_threads(a.threads))
        .map_err(|e| e.to_string())?;
    let (Some(image), None) = (&a.image, &a.images) else {
        return infer_folder(&engine, &a);
    };
    let img = read_image(image).map_err(|e| e.to_string())?;
    let p = predict(&engine, &img, a.r#box).map_err(|e| format!("{}: {e}", image.display()))?;
    if let Some(out) = &a.overlay {
        let drawn = vrb_model::overlay::draw(&img, &p);
        let tmp = out.with_extension("png.partial");
        drawn
            .save_with_format(&tmp, image::ImageFormat::Png)
            .map_err(|e| format!("{}: {e}", out.display()))?;
        std::fs::rename(&tmp, out).map_err(|e| format!("{}: {e}", out.display()))?;
        eprintln!("wrote {}", out.display());
    }
    if a.json {
        println!("{}", serde_json::to_string(&p).map_err(|e| e.to_string())?);
    } else {
        let b = p.crop_box;
        println!(
            "{} ({}x{}), box {},{},{},{}, {} model {}",
            image.display(),
            p.image_size[0],
            p.image_size[1],
            b.x,
            b.y,
            b.w,
            b.h,
            p.engine,
            a.model.display()
        );
        let fmt = |v: &[[f32; 2]]| {
            v.iter()
                .map(|q| format!("({:.1}, {:.1})", q[0], q[1]))
                .collect::<Vec<_>>()
                .join(" ")
        };
        println!("  contacts   {}", fmt(&p.contacts));
        println!("  waypoints  {}", fmt(&p.waypoints));
    }
    Ok(())
}

/// `infer --images DIR --out DIR [--boxes boxes.json]`.
fn infer_folder(engine: &Engine, a: &InferArgs) -> Result<(), String> {
    let (Some(dir), Some(out)) = (&a.images, &a.out) else {
        return Err("--images needs --out".into());
    };
    let boxes = match &a.boxes {
        Some(b) => vrb_model::batch::read_boxes(b).map_err(|e| e.to_string())?,
        None => Default::default(),
    };
    let bar = indicatif::ProgressBar::new(0);
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let r = vrb_model::batch::run_folder(engine, dir, &boxes, out, &progress)
        .map_err(|e| e.to_string())?;
    bar.finish_and_clear();
    if a.json {
        println!("{}", serde_json::to_string(&r).map_err(|e| e.to_string())?);
    } else {
        println!("{r}");
    }
    Ok(())
}

/// Export a run's f32 weights (or the released checkpoint's) as SafeTensors.
#[derive(Args)]
pub struct ExportArgs {
    /// Run folder (its checkpoint/ is read).
    #[arg(
        long,
        required_unless_present = "checkpoint",
        conflicts_with = "checkpoint"
    )]
    run: Option<PathBuf>,
    /// The released VRB checkpoint (`.pth.tar`) instead of a run.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Output `.safetensors`.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `export`.
pub fn export(a: ExportArgs) -> Result<(), String> {
    let device = burn::tensor::Device::flex();
    let (bytes, what) = match (&a.run, &a.checkpoint) {
        (Some(run), _) => {
            let (net, cfg) = vrb_model::train::load_run(run, &device).map_err(|e| e.to_string())?;
            let bytes = vrb_model::export::to_safetensors(&net, &cfg).map_err(|e| e.to_string())?;
            (bytes, format!("{} config", cfg.name))
        }
        (None, Some(ck)) => {
            let (net, cfg) =
                vrb_model::official::load_checkpoint(ck, &device).map_err(|e| e.to_string())?;
            let bytes = vrb_model::export::official_to_safetensors(&net, &cfg)
                .map_err(|e| e.to_string())?;
            (bytes, "the released network".to_string())
        }
        (None, None) => return Err("give --run or --checkpoint".into()),
    };
    crate::write_atomic(&a.out, &bytes)?;
    eprintln!("wrote {} ({what}, {} bytes)", a.out.display(), bytes.len());
    Ok(())
}
