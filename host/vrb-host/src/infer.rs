//! `vrb-host infer` and `vrb-host export`: wiring around vrb-model's
//! predictor, overlay and SafeTensors export.

use anyhow::Context;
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
pub fn infer(a: InferArgs) -> anyhow::Result<()> {
    let engine = Engine::open(&a.model).and_then(|e| e.with_threads(a.threads))?;
    let (Some(image), None) = (&a.image, &a.images) else {
        return infer_folder(&engine, &a);
    };
    let img = read_image(image)?;
    let p = predict(&engine, &img, a.r#box).with_context(|| format!("{}", image.display()))?;
    if let Some(out) = &a.overlay {
        let drawn = vrb_model::overlay::draw(&img, &p);
        let tmp = out.with_extension("png.partial");
        drawn
            .save_with_format(&tmp, image::ImageFormat::Png)
            .with_context(|| format!("{}", out.display()))?;
        std::fs::rename(&tmp, out).with_context(|| format!("{}", out.display()))?;
        eprintln!("wrote {}", out.display());
    }
    if a.json {
        println!("{}", serde_json::to_string(&p)?);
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
fn infer_folder(engine: &Engine, a: &InferArgs) -> anyhow::Result<()> {
    let (Some(dir), Some(out)) = (&a.images, &a.out) else {
        return Err(anyhow::anyhow!("--images needs --out"));
    };
    let boxes = match &a.boxes {
        Some(b) => vrb_model::batch::read_boxes(b)?,
        None => Default::default(),
    };
    let bar = indicatif::ProgressBar::new(0);
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let r = vrb_model::batch::run_folder(engine, dir, &boxes, out, &progress)?;
    bar.finish_and_clear();
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!("{r}");
    }
    Ok(())
}

/// Export a run's f32 weights (or the released checkpoint's) as SafeTensors.
#[derive(Args)]
pub struct ExportArgs {
    #[command(flatten)]
    weights: crate::train::RunOrCheckpoint,
    /// Output `.safetensors`.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `export`.
pub fn export(a: ExportArgs) -> anyhow::Result<()> {
    let device = burn::tensor::Device::flex();
    let (bytes, what) = match (&a.weights.run, &a.weights.checkpoint) {
        (Some(run), _) => {
            let (net, cfg) = vrb_model::train::load_run(run, &device)?;
            let bytes = vrb_model::export::to_safetensors(&net, &cfg)?;
            (bytes, format!("{} config", cfg.name))
        }
        (None, Some(ck)) => {
            let (net, cfg) = vrb_model::official::load_checkpoint(ck, &device)?;
            let bytes = vrb_model::export::official_to_safetensors(&net, &cfg)?;
            (bytes, "the released network".to_string())
        }
        (None, None) => return Err(anyhow::anyhow!("give --run or --checkpoint")),
    };
    crate::output::write_atomic(&a.out, &bytes)?;
    eprintln!("wrote {} ({what}, {} bytes)", a.out.display(), bytes.len());
    Ok(())
}
