//! The generator's speed, for `vrb-host bench sim-speed`.

use crate::{HumanVideoConfig, generate};
use vrb_sim::SimError;

/// Human-video frames (456 x 256: render, camera pipeline, detections,
/// JPEG; scene compilation included) per second, over `clips` clips.
pub fn generator_fps(clips: usize) -> Result<f64, SimError> {
    // Removed when the guard drops, whatever happens.
    let guard = tempfile::Builder::new()
        .prefix("vrb-video-bench-")
        .tempdir()
        .map_err(|e| SimError::io(&std::env::temp_dir(), e))?;
    let cfg = HumanVideoConfig {
        clips: clips.max(1),
        ..Default::default()
    };
    let s = generate(&guard.path().join("clips"), &cfg, &mut |_| {})?;
    Ok(s.frames as f64 / s.seconds)
}
