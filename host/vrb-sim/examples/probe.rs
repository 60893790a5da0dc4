//! probe
fn main() {
    let cfg = vrb_sim::human::HumanVideoConfig { clips: 5, seed: 1, fps: 50.0, jpeg_quality: 90 };
    let s = vrb_sim::human::generate(std::path::Path::new("/tmp/hv"), &cfg, &mut |p| eprintln!("{p:?}")).unwrap();
    eprintln!("{s:?} fps {}", s.frames as f64 / s.seconds);
}
