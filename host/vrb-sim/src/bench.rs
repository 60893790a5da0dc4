//! The simulator's speed: physics alone, and environment steps with a render.

use serde::Serialize;

use crate::SimError;
use crate::kitchen::{Kitchen, TIMESTEP};
use crate::render::{Layers, Renderer};

/// Control cycles per environment step: the shipped env's 80 ms action
/// period (40 steps of 2 ms) at this crate's 1 kHz.
pub const CYCLES_PER_ENV_STEP: u32 = 80;

/// What `bench sim-speed` measures.
#[derive(Clone, Debug, Serialize)]
pub struct SimSpeed {
    /// MuJoCo steps per second of the whole kitchen (fixed torques).
    pub physics_steps_per_s: f64,
    /// Physics plus vrb-core's control law, per second.
    pub control_steps_per_s: f64,
    /// Environment steps ([`CYCLES_PER_ENV_STEP`] control cycles and one
    /// 128 x 128 RGB-D render) per second.
    pub env_steps_per_s: f64,
    /// One 128 x 128 RGB-D render, milliseconds.
    pub render_128_ms: f64,
    /// Simulated seconds per wall-clock second, physics alone.
    pub physics_realtime_factor: f64,
}

/// Runs the two measurements; `scale` multiplies their lengths (1.0: a few seconds each).
pub fn sim_speed(scale: f64, progress: &dyn Fn(&str)) -> Result<SimSpeed, SimError> {
    let scale = scale.clamp(0.05, 100.0);
    let mut k = Kitchen::new()?;
    progress("physics");
    let n = (20_000.0 * scale) as u32;
    let t = std::time::Instant::now();
    for _ in 0..n {
        k.physics_step();
    }
    let physics = n as f64 / t.elapsed().as_secs_f64();
    k.reset(crate::SceneId::Default);
    progress("physics + control");
    let t = std::time::Instant::now();
    for _ in 0..n {
        k.step();
    }
    let control = n as f64 / t.elapsed().as_secs_f64();
    progress("environment steps");
    let mut r = Renderer::new(&k, 128, 128)?;
    r.render(&mut k, "front", Layers::RGBD)?;
    let steps = (60.0 * scale).max(5.0) as u32;
    let mut render_s = 0.0;
    let t = std::time::Instant::now();
    for _ in 0..steps {
        for _ in 0..CYCLES_PER_ENV_STEP {
            k.step();
        }
        let tr = std::time::Instant::now();
        r.render(&mut k, "front", Layers::RGBD)?;
        render_s += tr.elapsed().as_secs_f64();
    }
    let env = steps as f64 / t.elapsed().as_secs_f64();
    Ok(SimSpeed {
        physics_steps_per_s: physics,
        control_steps_per_s: control,
        env_steps_per_s: env,
        render_128_ms: 1e3 * render_s / steps as f64,
        physics_realtime_factor: physics * TIMESTEP,
    })
}
