//! Training for real on tiny data: the loss falls, resume is exact.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vrb_model::config::NetConfig;
use vrb_model::train::data::{Example, SubCrop};
use vrb_model::train::{TrainConfig, train};

/// Examples whose contacts sit on bright blobs drawn into noise.
fn examples(n: usize, crop: usize) -> Vec<Example> {
    let mut r = ChaCha8Rng::seed_from_u64(4);
    (0..n)
        .map(|i| {
            let mut rgb: Vec<u8> = (0..crop * crop * 3)
                .map(|_| r.random_range(0..80))
                .collect();
            let contacts: Vec<[f32; 2]> = (0..5)
                .map(|_| [r.random_range(0.15..0.85), r.random_range(0.15..0.85)])
                .collect();
            for c in &contacts {
                let (cx, cy) = ((c[0] * crop as f32) as i64, (c[1] * crop as f32) as i64);
                for y in (cy - 3).max(0)..(cy + 3).min(crop as i64) {
                    for x in (cx - 3).max(0)..(cx + 3).min(crop as i64) {
                        let o = (y as usize * crop + x as usize) * 3;
                        rgb[o..o + 3].copy_from_slice(&[250, 200, 160]);
                    }
                }
            }
            let waypoints = (0..5)
                .map(|k| [0.05 * k as f32, -0.03 * k as f32])
                .collect();
            Example {
                rgb,
                contacts,
                waypoints,
                segment: format!("P01_01_{i}"),
                source: None,
            }
        })
        .collect()
}

/// Trainings in one process share burn's autodiff and backend state: two at
/// once are not bit-reproducible (seen here), so these tests take turns.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn cfg(epochs: usize) -> TrainConfig {
    let mut c = TrainConfig::new(NetConfig::tiny());
    c.epochs = epochs;
    c.batch = 4;
    // A handful of samples: a larger step than the paper's 1e-4 to overfit quickly.
    c.lr = 2e-3;
    c.heldout = 0.0;
    c.augment = false;
    c
}

#[test]
fn a_tiny_model_overfits_a_handful_of_samples() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let run_guard = tempfile::tempdir().unwrap();
    let run = run_guard.path().join("run");
    let ex = examples(4, NetConfig::tiny().crop);
    let m = train(ex, &run, &cfg(40), false, &mut |_| {}).unwrap();
    let (first, last) = (m[0].train_loss, m[m.len() - 1].train_loss);
    eprintln!("loss {first:.4} -> {last:.4} over {} epochs", m.len());
    // Stated factor: at least 4x lower after 40 steps.
    assert!(last * 4.0 < first, "loss {first} -> {last}");
    let lines = std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .count();
    assert_eq!(lines, 40);
    let plot = image::open(run.join("loss.png")).unwrap();
    assert_eq!((plot.width(), plot.height()), (800, 500));
}

#[test]
fn a_run_resumed_after_a_kill_mid_save_takes_the_same_steps_as_an_uninterrupted_one() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let ex = examples(4, NetConfig::tiny().crop);
    let a_guard = tempfile::tempdir().unwrap();
    let a = a_guard.path().join("a");
    let b_guard = tempfile::tempdir().unwrap();
    let b = b_guard.path().join("b");
    for d in [&a, &b] {
        let _ = std::fs::remove_dir_all(d);
    }
    let mut c = cfg(3);
    c.augment = true;
    // Uninterrupted: 3 epochs. Interrupted after 2, resumed to 3 (weights from the checkpoint).
    let full = train(ex.clone(), &a, &c, false, &mut |_| {}).unwrap();
    let mut c2 = c.clone();
    c2.stop_after = Some(2);
    train(ex.clone(), &b, &c2, false, &mut |_| {}).unwrap();
    // A kill between a save's two renames (only `checkpoint.old` left) and
    // in the middle of a metrics line.
    std::fs::rename(b.join("checkpoint"), b.join("checkpoint.old")).unwrap();
    use std::io::Write;
    std::fs::OpenOptions::new()
        .append(true)
        .open(b.join("metrics.jsonl"))
        .unwrap()
        .write_all(b"{\"epoch\":3,\"st")
        .unwrap();
    assert_eq!(vrb_model::train::plot::read_metrics(&b).unwrap().len(), 2);
    // The uninterrupted run's epoch-3 loss must come out of the resumed run too.
    let ex_again = ex.clone();
    let resumed = train(ex, &b, &c, true, &mut |_| {}).unwrap();
    assert_eq!(resumed.len(), 1);
    let (x, y) = (full[2].train_loss, resumed[0].train_loss);
    assert!((x - y).abs() <= 1e-6 * x.abs().max(1.0), "{x} vs {y}");
    let epochs: Vec<usize> = vrb_model::train::plot::read_metrics(&b)
        .unwrap()
        .iter()
        .map(|m| m.epoch)
        .collect();
    assert_eq!(epochs, [1, 2, 3]);
    assert!(b.join("checkpoint").is_dir() && !b.join("checkpoint.old").exists());
    // A checkpoint of another configuration is refused by name.
    let mut other = c.clone();
    other.net = NetConfig::paper();
    let e = train(examples(2, 150), &b, &other, true, &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("tiny") && e.contains("paper"), "{e}");
    // Resuming with another recipe or seed is refused, naming the flag.
    let mut rule = c.clone();
    rule.sub_crop = SubCrop::KeepContacts;
    let mut seed = c.clone();
    seed.seed += 1;
    let mut mirrored = c.clone();
    mirrored.mirror = !c.mirror;
    let mut modes = c.clone();
    modes.net.traj_modes = 3;
    let mut weight = c.clone();
    weight.mode_weight = 0.5;
    for (other, flag) in [
        (rule, "--sub-crop"),
        (seed, "--seed"),
        (mirrored, "--mirror"),
        (modes, "--traj-modes 1"),
        (weight, "--mode-weight"),
    ] {
        let e = train(ex_again.clone(), &b, &other, true, &mut |_| {})
            .unwrap_err()
            .to_string();
        assert!(e.contains(flag), "{e}");
    }
    // A new run into a folder that holds one is refused, and leaves it whole.
    let before = std::fs::read(b.join("metrics.jsonl")).unwrap();
    let e = train(examples(2, 150), &b, &c, false, &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("--resume") && e.contains(&*b.to_string_lossy()),
        "{e}"
    );
    assert_eq!(std::fs::read(b.join("metrics.jsonl")).unwrap(), before);
    for d in [a, b] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn two_hypotheses_learn_a_motion_that_goes_either_way_instead_of_its_mean() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let crop = NetConfig::tiny().crop;
    // The same image moves right in half the examples, left in the other
    // half: the L2 mean of the two is no motion at all.
    let mut ex = examples(8, crop);
    let (rgb, contacts) = (ex[0].rgb.clone(), ex[0].contacts.clone());
    for (i, e) in ex.iter_mut().enumerate() {
        let s = if i % 2 == 0 { 1.0 } else { -1.0 };
        e.waypoints = (0..5).map(|k| [s * 0.05 * k as f32, 0.0]).collect();
        (e.rgb, e.contacts) = (rgb.clone(), contacts.clone());
    }
    let run_guard = tempfile::tempdir().unwrap();
    let run = run_guard.path().join("run");
    let mut c = cfg(60);
    c.net.traj_modes = 2;
    train(ex.clone(), &run, &c, false, &mut |_| {}).unwrap();
    let device = burn::tensor::Device::flex();
    let (net, back) = vrb_model::train::load_run(&run, &device).unwrap();
    assert_eq!(back.traj_modes, 2);
    let mut apart = 0;
    for e in &ex[..2] {
        let o = net.forward(vrb_model::net::image_tensor(&e.rgb, crop, crop, &device));
        let w = vrb_model::quantize::values(o.waypoints);
        let p = vrb_model::quantize::values(o.mode_logits.expect("two hypotheses have scores"));
        assert_eq!((w.len(), p.len()), (20, 2));
        // The last waypoint's dx of each hypothesis: one goes right, one left.
        let (a, b) = (w[8], w[18]);
        eprintln!("last dx {a:.3} / {b:.3}, logits {:.2} / {:.2}", p[0], p[1]);
        // The label's last dx is +-0.2; their mean 0.
        if a.max(b) > 0.12 && a.min(b) < -0.12 {
            apart += 1;
        }
    }
    assert_eq!(apart, 2, "both ways kept apart");
}

/// Data parallel: two shards of one example each give the gradient of the
/// two-example batch when the examples are equal (then even batch norm's
/// statistics agree), and a two-worker run learns.
#[test]
fn data_parallel_steps_average_the_shards() {
    use burn::tensor::Device;
    use vrb_model::net::AffordanceNet;
    use vrb_model::quantize::values;
    use vrb_model::train::parallel::step_grads;
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let crop = NetConfig::tiny().crop;
    let e = examples(1, crop).remove(0);
    let batch = vec![e.clone(), e];
    let device = Device::flex().autodiff();
    device.seed(3);
    let model = AffordanceNet::new(&NetConfig::tiny(), &device);
    let one = step_grads(&model, &batch, crop, 0.1, std::slice::from_ref(&device)).unwrap();
    let two = step_grads(&model, &batch, crop, 0.1, &[device.clone(), device.clone()]).unwrap();
    assert!((one.loss - two.loss).abs() < 1e-5 * one.loss.abs().max(1.0));
    let id = model.heat.weight.id;
    let (a, b) = (
        values(one.grads.get::<4>(id).unwrap()),
        values(two.grads.get::<4>(id).unwrap()),
    );
    let scale = a.iter().fold(0f32, |m, v| m.max(v.abs()));
    assert!(scale > 0.0);
    let worst = a
        .iter()
        .zip(&b)
        .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
    assert!(worst <= 1e-4 * scale, "worst {worst}, scale {scale}");
    let id = model.encoder.stem.conv.weight.id;
    let (a, b) = (
        values(one.grads.get::<4>(id).unwrap()),
        values(two.grads.get::<4>(id).unwrap()),
    );
    let scale = a.iter().fold(0f32, |m, v| m.max(v.abs()));
    let worst = a
        .iter()
        .zip(&b)
        .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
    assert!(worst <= 1e-3 * scale, "stem: worst {worst}, scale {scale}");

    let run_guard = tempfile::tempdir().unwrap();
    let run = run_guard.path().join("run");
    let mut c = cfg(20);
    c.devices = vec![Device::flex(), Device::flex()];
    let m = train(examples(4, crop), &run, &c, false, &mut |_| {}).unwrap();
    let (first, last) = (m[0].train_loss, m[m.len() - 1].train_loss);
    eprintln!("two workers: loss {first:.4} -> {last:.4}");
    assert!(last * 2.0 < first, "loss {first} -> {last}");
}
