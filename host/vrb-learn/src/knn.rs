//! Paradigm A's second half, k-NN: rank the collected episodes by how close
//! any of their frames comes to a goal image, and run the top K again (their
//! crop, affordance, contact and gripper rotation as recorded).
//!
//! Features ([`Features`]): a pixel baseline ([`pixel_features`]: the
//! whole image averaged down to 32x18 RGB, values in 0..1), the same cells
//! where the goal asks for change ([`change_mask`]), or the VRB encoder's
//! pooled activations of the frame's task crop (the f32 model); all
//! compared by Euclidean distance.

use std::path::Path;

use image::RgbImage;
use serde::Serialize;
use vrb_model::predict::{Engine, PixelBox};
use vrb_robot::act::{Choice, Grasps, ImageAffordance, Replay};
use vrb_robot::camera::Pixel;
use vrb_robot::primitive::PrimitiveConfig;
use vrb_sim::{SceneId, Task};

use crate::collect::{CollectError, Record, episode_seed};
use crate::episode::{EpisodeSpec, SimWorld, Source, run_source};
use crate::table::Rate;

/// Pixel-feature grid, columns x rows (the task camera's 456x256 aspect).
pub const GRID: (u32, u32) = (32, 18);

/// The image averaged over a [`GRID`] of cells, RGB in 0..1, row-major.
pub fn pixel_features(img: &RgbImage) -> Vec<f32> {
    let (w, h) = img.dimensions();
    let (gw, gh) = GRID;
    let mut out = vec![0f32; (gw * gh * 3) as usize];
    for gy in 0..gh {
        for gx in 0..gw {
            let (x0, x1) = (gx * w / gw, ((gx + 1) * w / gw).max(gx * w / gw + 1).min(w));
            let (y0, y1) = (gy * h / gh, ((gy + 1) * h / gh).max(gy * h / gh + 1).min(h));
            let mut acc = [0f64; 3];
            let mut n = 0f64;
            for y in y0..y1 {
                for x in x0..x1 {
                    let p = img.get_pixel(x, y).0;
                    for c in 0..3 {
                        acc[c] += p[c] as f64;
                    }
                    n += 1.0;
                }
            }
            for c in 0..3 {
                out[((gy * gw + gx) * 3) as usize + c] = (acc[c] / n.max(1.0) / 255.0) as f32;
            }
        }
    }
    out
}

/// What frames are compared by.
#[derive(Clone, Copy)]
pub enum Features<'a> {
    /// [`pixel_features`] of the whole frame.
    Pixels,
    /// [`pixel_features`] compared only on the [`CHANGE_FRACTION`] of cells
    /// where the goal image differs most from the collection's mean first
    /// frame ([`change_mask`]): where the task is, whatever else the frame shows.
    GoalChange,
    /// What each episode changed: its frames' [`pixel_features`] moved by
    /// its own first frame onto the collection's mean first frame
    /// ([`rebase_to_mean_start`]: how its trial was lit and exposed cancels),
    /// compared on the [`EPISODE_CHANGE_FRACTION`] of cells where the goal
    /// differs most from that mean.
    EpisodeChange,
    /// The VRB encoder's pooled features of the frame's task crop (an f32 model).
    Encoder(&'a Engine),
}

impl Features<'_> {
    /// A name for tables and logs.
    pub fn name(&self) -> &'static str {
        match self {
            Features::Pixels => "pixels (32x18 RGB means)",
            Features::GoalChange => {
                "pixels where the goal differs from the start (32x18 RGB means)"
            }
            Features::EpisodeChange => {
                "each episode's change where the goal differs from the start (32x18 RGB means)"
            }
            Features::Encoder(_) => "VRB encoder (pooled, f32, task crop)",
        }
    }

    /// The features of `img` whose task crop is `crop`.
    pub fn of(&self, img: &RgbImage, crop: PixelBox) -> Result<Vec<f32>, String> {
        match self {
            Features::Pixels | Features::GoalChange | Features::EpisodeChange => {
                Ok(pixel_features(img))
            }
            Features::Encoder(e) => e.crop_features(img, crop).map_err(|e| e.to_string()),
        }
    }
}

/// Euclidean distance of two feature vectors (infinite when they differ in length).
pub fn distance(a: &[f32], b: &[f32]) -> f64 {
    masked_distance(a, b, None)
}

/// [`distance`] over the elements where `mask` is true (all without one;
/// infinite when the lengths differ).
pub fn masked_distance(a: &[f32], b: &[f32], mask: Option<&[bool]>) -> f64 {
    if a.len() != b.len() || mask.is_some_and(|m| m.len() != a.len()) {
        return f64::INFINITY;
    }
    let on = |i: usize| mask.is_none_or(|m| m[i]);
    a.iter()
        .zip(b)
        .enumerate()
        .filter(|(i, _)| on(*i))
        .map(|(_, (x, y))| ((x - y) as f64).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// The share of [`GRID`] cells [`Features::GoalChange`] compares (12 of 576).
pub const CHANGE_FRACTION: f64 = 0.02;

/// The share of [`GRID`] cells [`Features::EpisodeChange`] compares (6 of 576).
pub const EPISODE_CHANGE_FRACTION: f64 = 0.01;

/// Over [`pixel_features`]: the RGB values of the `fraction` of cells
/// (at least one) where `goal` differs most from the mean of `firsts`,
/// the collection's first frames, before any action moved anything.
pub fn change_mask(goal: &[f32], firsts: &[&[f32]], fraction: f64) -> Vec<bool> {
    let n = goal.len();
    let mean = mean_frame(firsts, n);
    let cells = n / 3;
    let diff = |c: usize| -> f64 {
        (0..3)
            .map(|k| (goal[3 * c + k] as f64 - mean[3 * c + k]).powi(2))
            .sum()
    };
    let mut order: Vec<usize> = (0..cells).collect();
    order.sort_by(|&a, &b| diff(b).total_cmp(&diff(a)).then(a.cmp(&b)));
    let keep = ((cells as f64 * fraction).round() as usize).clamp(1.min(cells), cells);
    let mut mask = vec![false; n];
    for &c in &order[..keep] {
        mask[3 * c..3 * c + 3].fill(true);
    }
    mask
}

/// An episode's index and the features of each of its stored frames.
pub type EpisodeFrames = (u64, Vec<Vec<f32>>);

/// One ranked episode.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Ranked {
    /// Its index in the collection.
    pub index: u64,
    /// Min over its frames of the distance to the goal.
    pub distance: f64,
}

/// Ranks `frames` (per episode, the features of each stored frame) by the
/// smallest distance of any frame to `goal` (over `mask`'s elements, when
/// given); nearest first, ties by index.
pub fn rank(goal: &[f32], frames: &[EpisodeFrames], mask: Option<&[bool]>) -> Vec<Ranked> {
    let mut r: Vec<Ranked> = frames
        .iter()
        .map(|(i, fs)| Ranked {
            index: *i,
            distance: fs
                .iter()
                .map(|f| masked_distance(goal, f, mask))
                .fold(f64::INFINITY, f64::min),
        })
        .collect();
    r.sort_by(|a, b| {
        a.distance
            .total_cmp(&b.distance)
            .then(a.index.cmp(&b.index))
    });
    r
}

/// Reads the stored frames of `records` (in `dir`) as `features` (each
/// with its record's crop): the first frame, then the last where there is one.
pub fn record_features(
    dir: &Path,
    records: &[Record],
    features: Features,
) -> Result<Vec<EpisodeFrames>, CollectError> {
    records
        .iter()
        .map(|r| {
            let mut fs = Vec::new();
            for rel in std::iter::once(&r.first).chain(r.last.as_ref()) {
                let p = dir.join(rel);
                let bad = |err: String| CollectError::Io {
                    path: p.clone(),
                    err,
                };
                let img = image::open(&p).map_err(|e| bad(e.to_string()))?.to_rgb8();
                fs.push(features.of(&img, r.crop_box()).map_err(bad)?);
            }
            Ok((r.index, fs))
        })
        .collect()
}

/// The goal image's features (its crop: the task box, else the first record's).
pub fn goal_features(
    world: &mut SimWorld,
    task: Task,
    scene: SceneId,
    features: Features,
    records: &[Record],
) -> Result<Vec<f32>, CollectError> {
    let (img, task_box) = world.view(task, scene, crate::episode::GOAL_SEED, true)?;
    let crop = task_box
        .or(records.first().map(Record::crop_box))
        .unwrap_or(PixelBox::centre_square(img.width(), img.height()));
    features.of(&img, crop).map_err(|e| CollectError::Bad {
        path: "goal image".into(),
        why: e,
    })
}

/// Ranks `records` (stored in `dir`) against the task's goal image; also
/// gives each episode's frame features, in `records`' order.
pub fn rank_records(
    dir: &Path,
    world: &mut SimWorld,
    records: &[Record],
    task: Task,
    scene: SceneId,
    features: Features,
) -> Result<(Vec<Ranked>, Vec<EpisodeFrames>), CollectError> {
    let goal = goal_features(world, task, scene, features, records)?;
    let frames = record_features(dir, records, features)?;
    let fraction = match features {
        Features::GoalChange => Some(CHANGE_FRACTION),
        Features::EpisodeChange => Some(EPISODE_CHANGE_FRACTION),
        Features::Pixels | Features::Encoder(_) => None,
    };
    let mask = fraction.map(|f| change_mask(&goal, &first_frames(&frames), f));
    let ranked = if matches!(features, Features::EpisodeChange) {
        let mut moved = frames.clone();
        rebase_to_mean_start(&mut moved);
        rank(&goal, &moved, mask.as_deref())
    } else {
        rank(&goal, &frames, mask.as_deref())
    };
    Ok((ranked, frames))
}

/// Each episode's first frame (those that have one).
fn first_frames(frames: &[EpisodeFrames]) -> Vec<&[f32]> {
    frames
        .iter()
        .filter_map(|(_, f)| f.first())
        .map(Vec::as_slice)
        .collect()
}

/// The element-wise mean of the `frames` of length `n` (zeros without any).
fn mean_frame(frames: &[&[f32]], n: usize) -> Vec<f64> {
    let same: Vec<&[f32]> = frames.iter().copied().filter(|f| f.len() == n).collect();
    let mut mean = vec![0f64; n];
    for f in &same {
        for (m, &x) in mean.iter_mut().zip(*f) {
            *m += x as f64 / same.len() as f64;
        }
    }
    mean
}

/// Moves every episode's frames by the difference between the mean first
/// frame (over episodes) and its own first frame: each then starts where
/// the average trial does, and differs from it only by what it changed.
pub fn rebase_to_mean_start(frames: &mut [EpisodeFrames]) {
    let firsts = first_frames(frames);
    let Some(n) = firsts.first().map(|f| f.len()) else {
        return;
    };
    let mean = mean_frame(&firsts, n);
    for (_, fs) in frames.iter_mut() {
        let Some(first) = fs.first().filter(|f| f.len() == n).cloned() else {
            continue;
        };
        for f in fs.iter_mut().filter(|f| f.len() == n) {
            for ((x, &s), &m) in f.iter_mut().zip(&first).zip(&mean) {
                *x += (m - s as f64) as f32;
            }
        }
    }
}

/// How stored actions are executed again: with which grasps, and the
/// seed their trials derive from (never a collected episode's own: a
/// re-run is a new trial, with new sensor noise, lighting and small scene
/// perturbations; the stored pixels are lifted by its depth).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReRuns {
    /// The grasps (those of the collection).
    pub grasps: Grasps,
    /// Seed of the re-runs' trials.
    pub seed: u64,
}

impl ReRuns {
    /// The trial seed of the `n`-th re-run of a collection's episode `index`.
    pub fn trial_seed(&self, index: u64, n: u64) -> u64 {
        episode_seed(
            self.seed ^ 0x7265_7275_6e00_0000,
            index.wrapping_mul(1_000).wrapping_add(n),
        )
    }
}

/// What re-running the top K did.
#[derive(Clone, Debug, Serialize)]
pub struct KnnRun {
    /// Every collected episode, nearest to the goal first.
    pub all: Vec<Ranked>,
    /// The episodes re-run, nearest first.
    pub ranked: Vec<Ranked>,
    /// Success of each re-run, in that order.
    pub success: Vec<bool>,
}

/// One re-run of a collected episode.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReRunEpisode {
    /// The collected episode's index.
    pub index: u64,
    /// Its feature distance to the goal.
    pub distance: f64,
    /// Whether the collected episode succeeded.
    pub collected: bool,
    /// Whether the re-run (a new trial) succeeded.
    pub success: bool,
}

/// What limits the k-NN rate: whether the ranking found the collected
/// successes, and whether a stored success succeeds again as a new trial.
#[derive(Clone, Debug, Serialize)]
pub struct ReRunSplit {
    /// Re-run episodes whose collection succeeded, of the K re-run.
    pub ranked_successes: Rate,
    /// Re-runs of collected successes that succeeded again.
    pub of_successes: Rate,
    /// Re-runs of collected failures that succeeded.
    pub of_failures: Rate,
    /// Each re-run, nearest first.
    pub episodes: Vec<ReRunEpisode>,
}

impl KnnRun {
    /// The re-runs next to their collected episodes (`records`, by index).
    pub fn split(&self, records: &[Record]) -> ReRunSplit {
        let episodes: Vec<ReRunEpisode> = self
            .ranked
            .iter()
            .zip(&self.success)
            .map(|(r, &success)| ReRunEpisode {
                index: r.index,
                distance: r.distance,
                collected: records.iter().any(|x| x.index == r.index && x.success),
                success,
            })
            .collect();
        let n = episodes.len() as u32;
        let count =
            |f: &dyn Fn(&ReRunEpisode) -> bool| episodes.iter().filter(|e| f(e)).count() as u32;
        let wins = count(&|e| e.collected);
        ReRunSplit {
            ranked_successes: Rate::new(wins, n),
            of_successes: Rate::new(count(&|e| e.collected && e.success), wins),
            of_failures: Rate::new(count(&|e| !e.collected && e.success), n - wins),
            episodes,
        }
    }
}

/// Ranks `records` against the task's goal image and runs the top `k`
/// again (their stored crop and affordance, a fresh episode each).
#[allow(clippy::too_many_arguments)]
pub fn knn(
    dir: &Path,
    world: &mut SimWorld,
    records: &[Record],
    task: Task,
    scene: SceneId,
    k: usize,
    features: Features,
    reruns: &ReRuns,
) -> Result<KnnRun, CollectError> {
    let (all, _) = rank_records(dir, world, records, task, scene, features)?;
    let ranked: Vec<Ranked> = all.iter().take(k).cloned().collect();
    let cfg = PrimitiveConfig::default();
    let mut success = Vec::new();
    for r in &ranked {
        let rec = &records[r.index as usize];
        // The recorded contact, rotation and plane, when the episode had a plan.
        let choice = Choice {
            only: rec
                .contact_index
                .zip(rec.rotation.clone())
                .map(|(contact, rotation)| Replay {
                    contact,
                    rotation,
                    plane: rec.plane,
                }),
            ..Choice::handles_with(reruns.grasps)
        };
        let px = |v: &[[f64; 2]]| v.iter().map(|p| Pixel { u: p[0], v: p[1] }).collect();
        let source = Source::Fixed {
            crop: rec.crop_box(),
            affordance: ImageAffordance {
                contacts: px(&rec.contacts),
                waypoints: px(&rec.waypoints),
            },
        };
        let spec = EpisodeSpec::trial(task, scene, reruns.trial_seed(rec.index, 0), 0.0);
        let ep = run_source(world, &source, &spec, &cfg, &choice, true)?;
        success.push(ep.success);
    }
    Ok(KnnRun {
        all,
        ranked,
        success,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranking_takes_the_nearest_frame_of_each_episode() {
        let goal = vec![1.0, 1.0];
        let frames = vec![
            (0, vec![vec![0.0, 0.0], vec![0.9, 1.0]]), // its last frame is near
            (1, vec![vec![1.0, 0.0]]),
            (2, vec![vec![5.0, 5.0], vec![0.0, 1.0]]),
            (3, vec![vec![1.0, 1.0]]), // exactly the goal
        ];
        let r = rank(&goal, &frames, None);
        let order: Vec<u64> = r.iter().map(|x| x.index).collect();
        assert_eq!(order, [3, 0, 1, 2]);
        assert!((r[1].distance - 0.1).abs() < 1e-6);
        // Ties go by index.
        let tie = rank(
            &goal,
            &[(5, vec![vec![0.0, 1.0]]), (4, vec![vec![1.0, 0.0]])],
            None,
        );
        assert_eq!(tie[0].index, 4);
    }

    #[test]
    fn the_change_mask_keeps_the_cells_where_the_goal_differs_from_the_start() {
        // Four cells; the goal differs from the mean first frame most in cell 2, then 0.
        let goal = [0.5, 0.5, 0.5, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.2, 0.2, 0.2];
        let a = [0.3, 0.3, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.2, 0.2, 0.2];
        let b = [0.3, 0.3, 0.3, 0.0, 0.0, 0.0, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2];
        let short = [1.0; 3]; // not a frame of this size: left out of the mean
        let m = change_mask(&goal, &[&a, &b, &short], 0.5);
        let on: Vec<bool> = m.chunks(3).map(|c| c.iter().all(|&x| x)).collect();
        assert_eq!(on, [true, false, true, false]);
        assert!(m.chunks(3).all(|c| c.iter().all(|&x| x == c[0])));
        // At least one cell, at most all.
        assert_eq!(
            change_mask(&goal, &[&a], 0.0)
                .iter()
                .filter(|&&x| x)
                .count(),
            3
        );
        assert!(change_mask(&goal, &[&a], 5.0).iter().all(|&x| x));
        // The masked distance sees only those cells: a frame that differs
        // from the goal elsewhere is at distance 0.
        let elsewhere = [0.5, 0.5, 0.5, 9.0, 9.0, 9.0, 1.0, 1.0, 1.0, 9.0, 9.0, 9.0];
        assert_eq!(masked_distance(&goal, &elsewhere, Some(&m)), 0.0);
        assert!(distance(&goal, &elsewhere) > 10.0);
        assert!(masked_distance(&goal, &elsewhere, Some(&m[..3])).is_infinite());
    }

    #[test]
    fn ranking_by_episode_change_ignores_how_bright_a_trial_was() {
        // Two cells of one value; the goal changes cell 0 by 0.5 from the start.
        let (start, goal) = ([0.2, 0.2], vec![0.7, 0.2]);
        let plus = |d: f32, f: [f32; 2]| vec![f[0] + d, f[1] + d];
        let frames = vec![
            // A darker trial that made the goal's change.
            (0, vec![plus(-0.6, start), plus(-0.6, [0.7, 0.2])]),
            // Trials that changed nothing, one lit as the start, one brighter.
            (1, vec![plus(0.0, start), plus(0.0, start)]),
            (2, vec![plus(0.6, start), plus(0.6, start)]),
        ];
        let mask = [true, false];
        // On the frames as seen, the brighter unchanged trial is nearest the goal...
        assert_eq!(rank(&goal, &frames, Some(&mask))[0].index, 2);
        // ...on what each trial changed, the one that made the change.
        let mut moved = frames.clone();
        rebase_to_mean_start(&mut moved);
        let r = rank(&goal, &moved, Some(&mask));
        assert_eq!(r[0].index, 0);
        assert!(r[0].distance < 1e-6, "{r:?}");
        // Each first frame now is the mean start.
        assert!(moved.iter().all(|(_, f)| (f[0][0] - 0.2).abs() < 1e-6));
    }

    #[test]
    fn the_rerun_split_counts_collected_successes_and_their_reruns() {
        let ranked = |index| Ranked {
            index,
            distance: index as f64,
        };
        let run = KnnRun {
            all: vec![],
            ranked: vec![ranked(2), ranked(0), ranked(1)],
            success: vec![true, false, true],
        };
        let rec = |index: u64, success: bool| -> Record {
            serde_json::from_str(&format!(
                r#"{{"index": {index}, "seed": 0, "crop": [0, 0, 150, 150],
                "contacts": [], "waypoints": [], "success": {success},
                "distance_before": 1, "distance_after": 1, "failure": null,
                "first": "f.png", "last": null, "seconds": 1}}"#
            ))
            .unwrap()
        };
        let split = run.split(&[rec(0, true), rec(1, false), rec(2, true)]);
        assert_eq!(split.ranked_successes, Rate::new(2, 3));
        assert_eq!(split.of_successes, Rate::new(1, 2));
        assert_eq!(split.of_failures, Rate::new(1, 1));
        let e = &split.episodes[0];
        assert!(e.index == 2 && e.collected && e.success);
    }

    #[test]
    fn pixel_features_average_cells() {
        let img = RgbImage::from_fn(64, 36, |x, _| {
            if x < 32 {
                image::Rgb([255, 0, 0])
            } else {
                image::Rgb([0, 0, 255])
            }
        });
        let f = pixel_features(&img);
        assert_eq!(f.len(), 32 * 18 * 3);
        assert_eq!(&f[..3], &[1.0, 0.0, 0.0]);
        assert_eq!(&f[f.len() - 3..], &[0.0, 0.0, 1.0]);
        assert!(distance(&f, &f) == 0.0 && distance(&f, &f[1..]).is_infinite());
    }
}
