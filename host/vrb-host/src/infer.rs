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
    #[arg(long)]
    image: PathBuf,
    /// Crop box `x,y,w,h` in image pixels (default: the centred square).
    #[arg(long, value_parser = PixelBox::parse)]
    r#box: Option<PixelBox>,
    /// Draw the contact heatmap and the trajectory arrow over the image (PNG).
    #[arg(long)]
    overlay: Option<PathBuf>,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Runs `infer`.
pub fn infer(a: InferArgs) -> Result<(), String> {
    let engine = Engine::open(&a.model).map_err(|e| e.to_string())?;
    let img = read_image(&a.image).map_err(|e| e.to_string())?;
    let p = predict(&engine, &img, a.r#box).map_err(|e| format!("{}: {e}", a.image.display()))?;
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
            a.image.display(),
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

/// Export a run's f32 weights as SafeTensors.
#[derive(Args)]
pub struct ExportArgs {
    /// Run folder (its checkpoint/ is read).
    #[arg(long)]
    run: PathBuf,
    /// Output `.safetensors`.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `export`.
pub fn export(a: ExportArgs) -> Result<(), String> {
    let device = burn::tensor::Device::flex();
    let (net, cfg) = vrb_model::train::load_run(&a.run, &device).map_err(|e| e.to_string())?;
    let bytes = vrb_model::export::to_safetensors(&net, &cfg).map_err(|e| e.to_string())?;
    vrb_epic::write_atomic(&a.out, &bytes).map_err(|e| e.to_string())?;
    eprintln!(
        "wrote {} ({} config, {} bytes)",
        a.out.display(),
        cfg.name,
        bytes.len()
    );
    Ok(())
}
