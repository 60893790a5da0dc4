//! The int8 blob built from the burn network computes what the network computes.

use burn::tensor::Device;
use vrb_core::affordance::Affordance;
use vrb_core::model::Model;
use vrb_core::nn::Isa;
use vrb_model::config::NetConfig;
use vrb_model::net::{AffordanceNet, image_tensor};
use vrb_model::quantize::{calibrate_and_build, values};

/// A smooth synthetic image (gradients and a bright blob), seeded.
fn image(crop: usize, seed: u32) -> Vec<u8> {
    let mut v = Vec::with_capacity(crop * crop * 3);
    let (cx, cy) = (
        (seed * 37 % crop as u32) as f32,
        (seed * 61 % crop as u32) as f32,
    );
    for y in 0..crop {
        for x in 0..crop {
            let d = ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)).sqrt();
            let blob = (255.0 * (-d / 12.0).exp()) as u32;
            v.push(((x * 255 / crop) as u32 / 2 + blob / 2) as u8);
            v.push(((y * 255 / crop) as u32 / 2 + (seed * 40 % 128)) as u8);
            v.push((blob.min(255)) as u8);
        }
    }
    v
}

#[test]
fn tiny_int8_tracks_f32() {
    let device = Device::flex();
    device.seed(7);
    let cfg = NetConfig::tiny();
    let net = AffordanceNet::new(&cfg, &device);
    let calib: Vec<Vec<u8>> = (0..8).map(|s| image(cfg.crop, s)).collect();
    let blob = calibrate_and_build(&net, &cfg, &calib, &device).unwrap();
    let model = Model::load(&blob).unwrap();
    assert!(
        model.data_bytes() <= 1 << 20,
        "tiny weights {} B",
        model.data_bytes()
    );
    assert!(
        model.arena_bytes() <= 256 << 10,
        "tiny arena {} B",
        model.arena_bytes()
    );
    let mut arena = vec![0u32; model.arena_bytes() / 4];
    let crop = cfg.crop as f32;
    let (mut worst_c, mut worst_w) = (0f32, 0f32);
    for s in 20..24 {
        let img = image(cfg.crop, s);
        let raw = model
            .run(Isa::detect(), &img, bytemuck::cast_slice_mut(&mut arena))
            .unwrap();
        let scalar = model
            .run(Isa::Scalar, &img, bytemuck::cast_slice_mut(&mut arena))
            .unwrap();
        assert_eq!(raw, scalar, "fast path differs from scalar");
        let aff = Affordance::decode(&raw, crop, crop);
        let out = net.forward(image_tensor(&img, cfg.crop, cfg.crop, &device));
        let c = values(out.contacts);
        let w = values(out.waypoints);
        for (k, p) in aff.contacts.iter().enumerate() {
            worst_c = worst_c
                .max((p.x - c[2 * k] * crop).abs())
                .max((p.y - c[2 * k + 1] * crop).abs());
        }
        for (k, p) in aff.waypoints.iter().enumerate() {
            worst_w = worst_w
                .max((p.dx - w[2 * k] * crop).abs())
                .max((p.dy - w[2 * k + 1] * crop).abs());
        }
    }
    eprintln!("worst contact error {worst_c:.3} px, worst waypoint error {worst_w:.3} px");
    assert!(worst_c < 3.0, "contact error {worst_c} px");
    assert!(worst_w < 3.0, "waypoint error {worst_w} px");
}

/// The committed trained model: its int8 blob (made by `vrb-host quantize`)
/// tracks its f32 weights (made by `vrb-host export` from the same run) on
/// crops of the committed human-video frames and on synthetic images.
/// Bounds: the 1.5 px (contacts) and 2 px (waypoints) at 150 px
/// crops, scaled to the tiny model's 96 px.
#[test]
fn trained_int8_tracks_f32() {
    use vrb_model::predict::{Engine, PixelBox, predict, read_image};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let models = root.join("fixtures/models/tiny");
    let int8 = Engine::open(&models.join("model.vrbq")).unwrap();
    let f32 = Engine::open(&models.join("model.safetensors")).unwrap();
    assert_eq!(int8.input_size(), f32.input_size());
    let frames = root.join("fixtures/human-videos/EPIC-KITCHENS/P01/rgb_frames");
    let mut images: Vec<std::path::PathBuf> = std::fs::read_dir(&frames)
        .unwrap()
        .flat_map(|v| std::fs::read_dir(v.unwrap().path()).unwrap())
        .map(|f| f.unwrap().path())
        .collect();
    images.sort();
    let (mut dc, mut dw) = (vec![], vec![]);
    let d = |a: &[f32; 2], b: &[f32; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    for path in images.iter().step_by(4) {
        let img = read_image(path).unwrap();
        // Centre square and a 150 px box at the left third (the kitchen's handles).
        for b in [
            None,
            Some(PixelBox {
                x: 60,
                y: 40,
                w: 150,
                h: 150,
            }),
        ] {
            let p8 = predict(&int8, &img, b).unwrap();
            let p32 = predict(&f32, &img, b).unwrap();
            // Back to crop pixels: the box side over the model's input.
            let s = p8.crop_box.w as f32 / int8.input_size().0 as f32;
            dc.extend(
                p8.contacts
                    .iter()
                    .zip(&p32.contacts)
                    .map(|(a, b)| d(a, b) / s),
            );
            dw.extend(
                p8.waypoints
                    .iter()
                    .zip(&p32.waypoints)
                    .map(|(a, b)| d(a, b) / s),
            );
        }
    }
    let crop = int8.input_size().0;
    for s in 30..34 {
        let img = image(crop, s);
        let a = int8.run(&img).unwrap();
        let b = f32.run(&img).unwrap();
        dc.extend(a.contacts.iter().zip(&b.contacts).map(|(x, y)| d(x, y)));
        dw.extend(a.waypoints.iter().zip(&b.waypoints).map(|(x, y)| d(x, y)));
    }
    let median = |mut v: Vec<f32>| {
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    let (mc, mw) = (median(dc), median(dw));
    let scale = crop as f32 / 150.0;
    eprintln!("trained tiny, int8 vs f32 (medians, crop px): contacts {mc:.3}, waypoints {mw:.3}");
    assert!(mc <= 1.5 * scale, "contacts {mc} px");
    assert!(mw <= 2.0 * scale, "waypoints {mw} px");
}
