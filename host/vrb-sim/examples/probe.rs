//! probe
use vrb_sim::*;
fn main() {
    let mut k = Kitchen::new().unwrap();
    let mut r = Renderer::new(&k, 128, 128).unwrap();
    for (name, l) in [("all", Layers::RGBD), ("norobot", Layers{robot:false, ..Layers::RGB})] {
        r.render(&mut k, "front", l).unwrap();
        let t = std::time::Instant::now();
        for _ in 0..20 { r.render(&mut k, "front", l).unwrap(); }
        eprintln!("{name}: {:.1} ms", t.elapsed().as_secs_f64() * 50.0);
    }
    let mut r = Renderer::new(&k, 640, 480).unwrap();
    let f = r.render(&mut k, "front", Layers::ALL).unwrap();
    vrb_sim::images::save_rgb(std::path::Path::new("/tmp/fast.png"), &f).unwrap();
    vrb_sim::images::save_mask(std::path::Path::new("/tmp/fastmask.png"), &f).unwrap();
}
