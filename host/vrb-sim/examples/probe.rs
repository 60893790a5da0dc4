//! probe
use vrb_sim::*;
fn main() {
    let t = std::time::Instant::now();
    let mut k = Kitchen::new().unwrap();
    eprintln!("load {:?}", t.elapsed());
    let t = std::time::Instant::now();
    let mut r = Renderer::new(&k, 456, 256).unwrap();
    eprintln!("renderer {:?}", t.elapsed());
    let q0: Vec<f64> = k.qpos()[..7].to_vec();
    let t = std::time::Instant::now();
    let out = k.run_for(2.0).unwrap();
    eprintln!("2 s sim {:?} mode {:?} faults {:?}", t.elapsed(), out.mode, out.faults);
    let q1: Vec<f64> = k.qpos()[..7].to_vec();
    eprintln!("drift {:?}", q0.iter().zip(&q1).map(|(a,b)| a-b).collect::<Vec<_>>());
    let fk = k.tool_base();
    let tw = k.tool_world();
    let wb = k.world_from_base();
    let fkw = wb * nalgebra::Isometry3::<f64>::from_parts(nalgebra::Translation3::new(fk.translation.x as f64, fk.translation.y as f64, fk.translation.z as f64), nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(fk.rotation.w as f64, fk.rotation.i as f64, fk.rotation.j as f64, fk.rotation.k as f64)));
    eprintln!("fk world {:?}\nmj world {:?}", fkw, tw);
    for cam in ["front", "left_cap", "right_cap", "ego"] {
        let t = std::time::Instant::now();
        let f = r.render(&mut k, cam, Layers::ALL).unwrap();
        eprintln!("{cam} render {:?} robot px {}", t.elapsed(), f.robot_mask.as_ref().unwrap().iter().filter(|x| **x).count());
        image::save_buffer(format!("/tmp/{cam}.png"), &f.rgb, f.width, f.height, image::ExtendedColorType::Rgb8).unwrap();
    }
    let t = std::time::Instant::now();
    for _ in 0..20 { r.render(&mut k, "front", Layers::RGB).unwrap(); }
    eprintln!("20 renders {:?}", t.elapsed());
}
