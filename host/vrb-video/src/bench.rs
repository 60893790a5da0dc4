//! The generator's speed, for `vrb-host bench sim-speed`.

use crate::{HumanVideoConfig, generate};
use vrb_sim::SimError;

/// Human-video frames (456 x 256: render, camera pipeline, detections,
/// JPEG; scene compilation included) per second, over `clips` clips.
pub fn generator_fps(clips: usize) -> Result<f64, SimError> {
    let dir = std::env::temp_dir().join(format!("vrb-video-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = HumanVideoConfig {
        clips: clips.max(1),
        ..Default::default()
    };
    let s = generate(&dir, &cfg, &mut |_| {});
    let _ = std::fs::remove_dir_all(&dir);
    let s = s?;
    Ok(s.frames as f64 / s.seconds)
}
