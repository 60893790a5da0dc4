//! The released network's loader against PyTorch: the committed fixture
//! (scripts/official_fixture.py: the released module layout at reduced widths,
//! random weights, saved by torch.save) and PyTorch's outputs on its images.

use std::path::PathBuf;

use burn::tensor::Device;
use vrb_model::net::image_tensor;
use vrb_model::official::{CROP, load_checkpoint};
use vrb_model::quantize::values;

/// The committed fixture, or the folder in `VRB_OFFICIAL_FIXTURE` (e.g. one
/// written by `scripts/official_fixture.py --full`, the released sizes).
fn fixture(rel: &str) -> PathBuf {
    match std::env::var_os("VRB_OFFICIAL_FIXTURE") {
        Some(dir) => PathBuf::from(dir).join(rel),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../../fixtures/official")
            .join(rel),
    }
}

#[derive(serde::Deserialize)]
struct Case {
    image: String,
    contacts: Vec<[f32; 2]>,
    waypoints: Vec<[f32; 2]>,
}

#[derive(serde::Deserialize)]
struct Expected {
    cases: Vec<Case>,
}

#[test]
fn the_fixture_matches_pytorch_to_1e_4() {
    let device = Device::flex();
    let (net, cfg) = load_checkpoint(&fixture("model.pth.tar"), &device).unwrap();
    if std::env::var_os("VRB_OFFICIAL_FIXTURE").is_none() {
        assert_eq!(cfg.widths, [8, 16, 32, 64]);
        assert_eq!((cfg.embed, cfg.depth, cfg.latent), (16, 2, 4));
    }
    let expected: Expected =
        serde_json::from_slice(&std::fs::read(fixture("expected.json")).unwrap()).unwrap();
    assert_eq!(expected.cases.len(), 3);
    for case in &expected.cases {
        let img = image::open(fixture(&case.image)).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (CROP as u32, CROP as u32));
        let out = net
            .forward(image_tensor(img.as_raw(), CROP, CROP, &device))
            .unwrap();
        let got = [values(out.contacts), values(out.waypoints)];
        let want = [case.contacts.concat(), case.waypoints.concat()];
        for (g, w) in got.iter().zip(&want) {
            assert_eq!(g.len(), w.len());
            let worst = g
                .iter()
                .zip(w)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            assert!(
                worst < 1e-4,
                "{}: max |rust - torch| = {worst:e}",
                case.image
            );
        }
    }
}

#[test]
fn a_damaged_checkpoint_names_its_missing_and_misshapen_tensors() {
    let device = Device::flex();
    let path = fixture("partial.pth.tar");
    let e = load_checkpoint(&path, &device).unwrap_err().to_string();
    assert!(e.contains("partial.pth.tar"), "{e}");
    assert!(
        e.contains("fc_mu.weight"),
        "misshapen tensor not named: {e}"
    );
    assert!(e.contains("deconv.0.bias"), "missing tensor not named: {e}");
    // Not a checkpoint at all.
    let e = load_checkpoint(&fixture("expected.json"), &device)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("expected.json") && e.contains("not a PyTorch checkpoint"),
        "{e}"
    );
}

#[test]
fn the_int8_blob_of_the_fixture_runs_in_the_core_near_the_f32_network() {
    use vrb_model::predict::Engine;
    let device = Device::flex();
    let (net, _) = load_checkpoint(&fixture("model.pth.tar"), &device).unwrap();
    let images: Vec<Vec<u8>> = (0..3)
        .map(|i| {
            image::open(fixture(&format!("images/{i}.png")))
                .unwrap()
                .to_rgb8()
                .into_raw()
        })
        .collect();
    let blob =
        vrb_model::official_quant::calibrate_and_build_official(&net, &images, &device).unwrap();
    let model = vrb_core::model::Model::load(&blob).expect("the blob loads in the core");
    assert_eq!(model.input_size(), (CROP, CROP));
    let int8 = Engine::int8(blob).unwrap();
    let f32 = Engine::Official {
        net: Box::new(net),
        device,
    };
    for img in &images {
        let (a, b) = (int8.run(img).unwrap(), f32.run(img).unwrap());
        assert_eq!((a.contacts.len(), a.waypoints.len()), (5, 5));
        let dist = |p: &[[f32; 2]], q: &[[f32; 2]]| {
            p.iter()
                .zip(q)
                .map(|(u, v)| (u[0] - v[0]).hypot(u[1] - v[1]))
                .fold(0.0, f32::max)
        };
        // Random weights put the outputs far outside the crop (thousands of
        // pixels): bound the error relative to their size.
        let size = |p: &[[f32; 2]]| p.iter().map(|u| u[0].hypot(u[1])).fold(0.0, f32::max);
        let rc = dist(&a.contacts, &b.contacts) / size(&b.contacts);
        let rw = dist(&a.waypoints, &b.waypoints) / size(&b.waypoints);
        assert!(
            rc < 0.05 && rw < 0.05,
            "int8 vs f32 relative: contacts {rc}, waypoints {rw}"
        );
    }
}

#[test]
fn the_safetensors_export_runs_like_the_checkpoint() {
    use vrb_model::predict::Engine;
    let device = Device::flex();
    let (net, cfg) = load_checkpoint(&fixture("model.pth.tar"), &device).unwrap();
    let bytes = vrb_model::export::official_to_safetensors(&net, &cfg).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("official.safetensors");
    std::fs::write(&path, bytes).unwrap();
    let (a, b) = (
        Engine::open(&fixture("model.pth.tar")).unwrap(),
        Engine::open(&path).unwrap(),
    );
    assert_eq!(b.kind(), "f32-official");
    let img = image::open(fixture("images/1.png")).unwrap().to_rgb8();
    assert_eq!(a.run(img.as_raw()).unwrap(), b.run(img.as_raw()).unwrap());
    // Ours-only paths refuse it by name.
    let e = vrb_model::export::load_safetensors(&path, &device)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("official.safetensors") && e.contains("released"),
        "{e}"
    );
}
