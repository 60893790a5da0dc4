//! `vrb-host demo-blob` and `expect`: random-weight blobs and the firmware
//! self-test's expectation.

use crate::output::write_atomic;
use anyhow::Context;
use clap::Args;
use std::path::PathBuf;

/// Arguments of `demo-blob`.
#[derive(Args)]
pub(crate) struct DemoBlobArgs {
    /// Network configuration.
    #[arg(long, value_enum, default_value = "tiny")]
    config: crate::train::ConfigChoice,
    /// Output `.vrbq` file.
    #[arg(long)]
    out: PathBuf,
    /// Weight seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Also write a demo input crop and the int8 engine's output digest
    /// for it (what the firmware self-test compares against).
    #[arg(long)]
    expect: Option<PathBuf>,
}

/// Arguments of `expect`.
#[derive(Args)]
pub(crate) struct ExpectArgs {
    /// The `.vrbq` the firmware embeds.
    #[arg(long)]
    blob: PathBuf,
    /// Output file (crop bytes, then the digest, little-endian).
    #[arg(long)]
    out: PathBuf,
}

pub(crate) fn demo_blob(a: DemoBlobArgs) -> anyhow::Result<()> {
    let cfg = a.config.net();
    let device = burn::tensor::Device::flex();
    device.seed(a.seed);
    let net = vrb_model::net::AffordanceNet::new(&cfg, &device);
    let calib: Vec<Vec<u8>> = (0..4)
        .map(|s| vrb_model::bench::demo_image(cfg.crop, s))
        .collect();
    let blob = vrb_model::quantize::calibrate_and_build(&net, &cfg, &calib, &device)?;
    write_atomic(&a.out, &blob)?;
    eprintln!("wrote {} ({} bytes)", a.out.display(), blob.len());
    match a.expect {
        Some(path) => write_expect(&blob, &path),
        None => Ok(()),
    }
}

pub(crate) fn expect(a: ExpectArgs) -> anyhow::Result<()> {
    let bytes = std::fs::read(&a.blob).with_context(|| format!("{}", a.blob.display()))?;
    write_expect(&bytes, &a.out).with_context(|| a.blob.display().to_string())
}

/// Writes the firmware self-test's expectation for a blob
/// ([`vrb_robot::firmware::expectation`]).
fn write_expect(blob: &[u8], path: &std::path::Path) -> anyhow::Result<()> {
    let (bytes, digest) = vrb_robot::firmware::expectation(blob)?;
    write_atomic(path, &bytes)?;
    eprintln!(
        "wrote {} (input crop + output digest {digest:08x})",
        path.display()
    );
    Ok(())
}
