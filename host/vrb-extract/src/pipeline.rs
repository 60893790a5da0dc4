//! The extraction, one video at a time: contact from the detections, the
//! hand-free frame, skin-boundary contact points (GMM means), the hand's
//! trajectory, the homography chain back to the labelled frame, crops.
//!
//! Output in `OUT/`: `videos/PXX_YY.jsonl` and `videos/PXX_YY.summary.json`
//! per finished video (temporary files renamed; the summary last, so its
//! presence marks the video done and a rerun skips it), `crops/*.jpg`, and
//! per run `labels.jsonl` + `summary.json` (or, for a shard,
//! `labels.shard-II-of-NN.jsonl` + `summary.shard-II-of-NN.json`; `merge`
//! joins them).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use image::{GrayImage, RgbImage};
use nalgebra::Matrix3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use vrb_epic::annotations::{Annotation, parse_timestamp};
use vrb_epic::detections::{BBox, Detections, HandSide};
use vrb_epic::layout::VideoId;

use crate::contact::{ContactParams, best_hand, first_contact, valid_box};
use crate::homography::{self, Features};
use crate::labels::{CONTACTS, ChainQuality, Crop, LABELS_VERSION, Sample, WAYPOINTS};
use crate::{ExtractError, gmm, skin};

/// Everything the extraction needs.
#[derive(Clone, Debug)]
pub struct Config {
    /// EPIC frames root (`PXX/rgb_frames/PXX_YY/frame_%010d.jpg`).
    pub frames_root: PathBuf,
    /// Detections root (`PXX/PXX_YY.pkl`).
    pub detections_root: PathBuf,
    /// The annotations CSV.
    pub annotations: PathBuf,
    /// Output folder.
    pub out: PathBuf,
    /// Which videos.
    pub shard: crate::shard::Shard,
    /// Worker threads (one video each at a time).
    pub workers: usize,
    /// Detection and contact thresholds.
    pub contact: ContactParams,
    /// Feature matching and RANSAC.
    pub homography: homography::Params,
    /// Seconds after contact the waypoints span.
    pub horizon_s: f64,
    /// How far before contact the hand-free frame may lie, seconds (bounds
    /// the frames decoded per segment however long the video).
    pub lookback_s: f64,
    /// Frame rate when the annotations do not tell (EPIC-KITCHENS-100: 50).
    pub default_fps: f64,
    /// Crops per sample.
    pub crops: usize,
    /// Crop side, pixels.
    pub crop_size: u32,
    /// Fewest skin-boundary points inside the object box to fit the GMM
    /// (default 5, the number of means: below it the segment is dropped as
    /// `too_few_skin_points`; with 5..10 points the means sit on the points).
    pub min_skin_points: usize,
    /// Seed of the GMM, RANSAC and crops.
    pub seed: u64,
}

impl Config {
    /// The defaults for a frames root, detections root, CSV and output folder.
    pub fn new(
        frames_root: PathBuf,
        detections_root: PathBuf,
        annotations: PathBuf,
        out: PathBuf,
    ) -> Self {
        Self {
            frames_root,
            detections_root,
            annotations,
            out,
            shard: crate::shard::Shard::ALL,
            workers: 2,
            contact: ContactParams::default(),
            homography: homography::Params::default(),
            horizon_s: 1.0,
            lookback_s: 4.0,
            default_fps: 50.0,
            crops: 3,
            crop_size: 150,
            min_skin_points: CONTACTS,
            seed: 0,
        }
    }
}

/// Why a segment gave no sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DropReason {
    /// The segment's frames run past the video.
    PastVideoEnd,
    /// No smoothed contact above the threshold in the segment.
    NoContact,
    /// No object detection to match the contacting hand to.
    NoContactedObject,
    /// No hand-free frame before contact, and none with the hand clear of the object.
    NoHumanFreeFrame,
    /// A frame could not be read or decoded.
    FrameUnreadable,
    /// A consecutive-frame homography could not be fitted.
    HomographyFailed,
    /// Too few skin-boundary points inside the object box.
    TooFewSkinPoints,
    /// Fewer than half of the post-contact frames have the hand.
    TrajectoryTooShort,
    /// A contact point or waypoint falls outside the labelled frame.
    LeftTheFrame,
}

impl DropReason {
    /// The name in `summary.json`.
    pub fn name(self) -> &'static str {
        match self {
            DropReason::PastVideoEnd => "past_video_end",
            DropReason::NoContact => "no_contact",
            DropReason::NoContactedObject => "no_contacted_object",
            DropReason::NoHumanFreeFrame => "no_human_free_frame",
            DropReason::FrameUnreadable => "frame_unreadable",
            DropReason::HomographyFailed => "homography_failed",
            DropReason::TooFewSkinPoints => "too_few_skin_points",
            DropReason::TrajectoryTooShort => "trajectory_too_short",
            DropReason::LeftTheFrame => "left_the_frame",
        }
    }

    /// Whether this reason is bad input (listed with its file), not a data outcome.
    pub fn is_bad_input(self) -> bool {
        matches!(self, DropReason::PastVideoEnd | DropReason::FrameUnreadable)
    }
}

/// A video or segment that failed on bad input, with the file at fault.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct Failure {
    pub video_id: String,
    /// The segment, when only it failed.
    pub segment_id: Option<String>,
    /// What was wrong.
    pub reason: String,
    pub file: String,
}

/// Counts and timings of a run (or one video, or a merge of shards).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Videos processed (finished, with or without samples).
    pub videos: u64,
    /// Videos that could not be processed at all (see `failures`).
    pub videos_failed: u64,
    /// Action segments seen.
    pub segments: u64,
    /// Samples written.
    pub kept: u64,
    /// Segments dropped, by reason.
    pub dropped: BTreeMap<String, u64>,
    /// Bad input: the video or segment and the file.
    pub failures: Vec<Failure>,
    /// Seconds per stage, summed over workers.
    pub stage_s: BTreeMap<String, f64>,
    /// JPEG frames decoded.
    pub frames_decoded: u64,
    /// Consecutive-frame homographies fitted.
    pub homography_pairs: u64,
}

impl Summary {
    /// Adds another summary's counts into this one.
    pub fn add(&mut self, o: &Summary) {
        self.videos += o.videos;
        self.videos_failed += o.videos_failed;
        self.segments += o.segments;
        self.kept += o.kept;
        for (k, v) in &o.dropped {
            *self.dropped.entry(k.clone()).or_default() += v;
        }
        self.failures.extend(o.failures.iter().cloned());
        for (k, v) in &o.stage_s {
            *self.stage_s.entry(k.clone()).or_default() += v;
        }
        self.frames_decoded += o.frames_decoded;
        self.homography_pairs += o.homography_pairs;
    }

    fn time(&mut self, stage: &str, t: Instant) {
        *self.stage_s.entry(stage.to_string()).or_default() += t.elapsed().as_secs_f64();
    }

    fn drop(&mut self, r: DropReason) {
        *self.dropped.entry(r.name().to_string()).or_default() += 1;
    }
}

/// Progress of a run.
#[derive(Clone, Copy, Debug)]
pub struct Progress {
    /// Videos finished (this run or before).
    pub done: usize,
    /// Videos in the shard.
    pub total: usize,
    /// Samples kept so far this run.
    pub kept: u64,
}

fn px(b: &BBox, w: u32, h: u32) -> [f64; 4] {
    b.to_pixels(w, h).map(|v| v as f64)
}

fn overlaps(a: &[f64; 4], b: &[f64; 4]) -> bool {
    a[0] < b[2] && b[0] < a[2] && a[1] < b[3] && b[1] < a[3]
}

/// A box `[x0, y0, x1, y1]` grown by `m` on every side (not clipped).
pub fn grow(b: [f64; 4], m: f64) -> [f64; 4] {
    [b[0] - m, b[1] - m, b[2] + m, b[3] + m]
}

/// Frames per second from the annotation's frames and timestamps (rounded),
/// else the default.
pub fn fps_of(row: &Annotation, default: f64) -> f64 {
    let (Some(a), Some(b)) = (
        parse_timestamp(&row.start_timestamp),
        parse_timestamp(&row.stop_timestamp),
    ) else {
        return default;
    };
    let frames = row.stop_frame as f64 - row.start_frame as f64;
    if b - a < 0.5 || frames <= 0.0 {
        return default;
    }
    let fps = (frames / (b - a)).round();
    if (1.0..=240.0).contains(&fps) {
        fps
    } else {
        default
    }
}

/// One video's inputs, checked.
struct Video {
    id: VideoId,
    dets: Vec<Detections>,
    frames: u32,
}

fn count_frames(dir: &Path) -> Result<u32, std::io::Error> {
    let mut n = 0;
    for e in std::fs::read_dir(dir)? {
        let name = e?.file_name();
        let name = name.to_string_lossy();
        if name.starts_with("frame_") && name.ends_with(".jpg") {
            n += 1;
        }
    }
    Ok(n)
}

struct Ctx<'a> {
    cfg: &'a Config,
    pairs: Vec<imageproc::binary_descriptors::brief::TestPair>,
}

fn load(path: &Path) -> Option<RgbImage> {
    image::open(path).ok().map(|i| i.to_rgb8())
}

fn gray(img: &RgbImage) -> GrayImage {
    image::imageops::grayscale(img)
}

/// Boxes to keep features out of in a frame: every hand, and after contact
/// every object (the contacted one moves).
fn masks(d: &Detections, after_contact: bool, w: u32, h: u32) -> Vec<[f64; 4]> {
    let mut m: Vec<[f64; 4]> = d
        .hands
        .iter()
        .filter_map(|x| {
            x.bbox
                .filter(|b| valid_box(*b))
                .map(|b| grow(px(&b, w, h), 6.0))
        })
        .collect();
    if after_contact {
        m.extend(d.objects.iter().filter_map(|o| {
            o.bbox
                .filter(|b| valid_box(*b))
                .map(|b| grow(px(&b, w, h), 6.0))
        }));
    }
    m
}

fn any_hand(d: &Detections, min_score: f32) -> bool {
    d.hands
        .iter()
        .any(|h| h.score >= min_score && h.bbox.is_some_and(valid_box))
}

type Dropped = (DropReason, Option<PathBuf>);

/// Savitzky-Golay smoothing of the box centres (window 7, order 2): the
/// detector's box jitter is frame-to-frame noise, the hand's path is smooth.
fn smooth_track(track: Vec<(f64, [f64; 2])>) -> Vec<(f64, [f64; 2])> {
    let xs: Vec<f64> = track.iter().map(|t| t.1[0]).collect();
    let ys: Vec<f64> = track.iter().map(|t| t.1[1]).collect();
    let (xs, ys) = (
        crate::savgol::smooth(&xs, 7, 2),
        crate::savgol::smooth(&ys, 7, 2),
    );
    track
        .iter()
        .enumerate()
        .map(|(i, t)| (t.0, [xs[i], ys[i]]))
        .collect()
}

/// Linear resampling of (time, point) at `times`, holding the ends.
fn resample(track: &[(f64, [f64; 2])], times: &[f64]) -> Vec<[f64; 2]> {
    times
        .iter()
        .map(|t| {
            let i = track.partition_point(|(s, _)| s <= t);
            if i == 0 {
                track[0].1
            } else if i >= track.len() {
                track[track.len() - 1].1
            } else {
                let (t0, a) = track[i - 1];
                let (t1, b) = track[i];
                let f = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
                [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f]
            }
        })
        .collect()
}

/// The contact of one segment: its frame, the active hand and the contacted
/// object's box, both in pixels.
struct Contact {
    frame: u32,
    side: HandSide,
    hand_box: [f64; 4],
    object_box: [f64; 4],
}

/// The homography chain from every frame of `reference..=end` to the
/// labelled frame, its fit quality, and the two frames the labels need.
struct Chain {
    reference: u32,
    to_reference: Vec<Matrix3<f64>>,
    min_inliers: u32,
    rms_sum: f64,
    reference_img: RgbImage,
    contact_img: RgbImage,
}

impl Chain {
    fn at(&self, f: u32) -> Matrix3<f64> {
        self.to_reference[(f - self.reference) as usize]
    }

    fn quality(&self, contact: u32) -> ChainQuality {
        let pairs = self.to_reference.len() as u32 - 1;
        let m = self.at(contact);
        ChainQuality {
            pairs,
            min_inliers: if pairs == 0 { 0 } else { self.min_inliers },
            mean_rms_px: if pairs == 0 {
                0.0
            } else {
                self.rms_sum / pairs as f64
            },
            contact_to_frame: [
                m[(0, 0)],
                m[(0, 1)],
                m[(0, 2)],
                m[(1, 0)],
                m[(1, 1)],
                m[(1, 2)],
                m[(2, 0)],
                m[(2, 1)],
                m[(2, 2)],
            ],
        }
    }
}

fn segment(ctx: &Ctx, v: &Video, row: &Annotation, sum: &mut Summary) -> Result<Sample, Dropped> {
    let cfg = ctx.cfg;
    let (w, h) = (vrb_epic::FRAME_WIDTH, vrb_epic::FRAME_HEIGHT);
    if row.stop_frame > v.frames || row.stop_frame as usize > v.dets.len() {
        return Err((DropReason::PastVideoEnd, Some(cfg.annotations.clone())));
    }
    let fps = fps_of(row, cfg.default_fps);
    let t = Instant::now();
    let found = find_contact(&cfg.contact, v, row);
    sum.time("contact", t);
    let c = found?;
    let (reference, hand_free, ref_hand) = labelled_frame(cfg, v, &c, fps)?;
    let hframes = (cfg.horizon_s * fps).round().max(1.0) as u32;
    // The contact frame may sit up to 2 frames past the segment (see find_contact): keep it.
    let end = (c.frame + hframes)
        .min(row.stop_frame.max(c.frame))
        .min(v.frames);
    let chain = homography_chain(ctx, v, (reference, c.frame, end), sum)?;
    let contacts = contact_points(cfg, &chain, &c, sum)?;
    let (waypoints, times) = waypoints(&cfg.contact, v, &chain, &c, (end, fps))?;
    let inside_img = |q: &[f64; 2]| {
        q.iter().all(|x| x.is_finite())
            && q[0] >= 0.0
            && q[1] >= 0.0
            && q[0] < w as f64
            && q[1] < h as f64
    };
    if !contacts.iter().chain(&waypoints).all(inside_img) {
        return Err((DropReason::LeftTheFrame, None));
    }
    // Crops around the contacts, avoiding the hand when the frame has one.
    let t = Instant::now();
    let rimg = &chain.reference_img;
    let crops = make_crops(cfg, row, rimg, &contacts, &waypoints, ref_hand.as_ref())
        .map_err(|e| (DropReason::FrameUnreadable, Some(e)))?;
    sum.time("crops", t);
    Ok(Sample {
        version: LABELS_VERSION,
        video_id: v.id.to_string(),
        segment_id: row.narration_id.clone(),
        frame: reference,
        image: v
            .id
            .frame_path(Path::new(""), reference)
            .to_string_lossy()
            .into_owned(),
        image_size: [w, h],
        hand_free,
        hand_box: ref_hand,
        contact_frame: c.frame,
        hand_side: if c.side == HandSide::Left {
            "left"
        } else {
            "right"
        }
        .into(),
        contacts,
        waypoints,
        waypoint_frames: times.iter().map(|t| c.frame as f64 + t * fps).collect(),
        chain: chain.quality(c.frame),
        crops,
    })
}

/// The first contact of the segment and the object the active hand holds.
fn find_contact(p: &ContactParams, v: &Video, row: &Annotation) -> Result<Contact, Dropped> {
    let (w, h) = (vrb_epic::FRAME_WIDTH, vrb_epic::FRAME_HEIGHT);
    let found = first_contact(&v.dets, row.start_frame, row.stop_frame, p);
    // The contact frame must hold the active hand itself; the nearest such frame within 2.
    let found = found.and_then(|(f, side)| {
        (0..=2u32)
            .flat_map(|d| [f + d, f.saturating_sub(d)])
            .find_map(|g| {
                let d = v.dets.get(g.checked_sub(1)? as usize)?;
                best_hand(d, side, p.hand_score).map(|hd| (g, side, hd.clone()))
            })
    });
    let (frame, side, hand) = found.ok_or((DropReason::NoContact, None))?;
    let cd = &v.dets[frame as usize - 1];
    let objects: Vec<_> = cd
        .objects
        .iter()
        .filter(|o| o.bbox.is_some_and(valid_box))
        .cloned()
        .collect();
    let obj = hand
        .matched_object(&objects, p.object_score)
        .ok_or((DropReason::NoContactedObject, None))?;
    Ok(Contact {
        frame,
        side,
        hand_box: px(&hand.bbox.unwrap_or_default(), w, h),
        object_box: px(&obj.bbox.unwrap_or_default(), w, h),
    })
}

/// The labelled frame: the latest with no hand in it or its neighbours (one
/// missed detection does not make a frame hand-free); else the latest whose
/// hands are clear of the object, with their union box (the crops avoid it).
fn labelled_frame(
    cfg: &Config,
    v: &Video,
    c: &Contact,
    fps: f64,
) -> Result<(u32, bool, Option<[f64; 4]>), Dropped> {
    let (w, h) = (vrb_epic::FRAME_WIDTH, vrb_epic::FRAME_HEIGHT);
    let score = cfg.contact.hand_score;
    let contact = c.frame;
    let no_hand = |f: u32| {
        (f.saturating_sub(1).max(1)..=(f + 1).min(contact - 1))
            .all(|g| !any_hand(&v.dets[g as usize - 1], score))
    };
    let earliest = contact
        .saturating_sub((cfg.lookback_s * fps).round() as u32)
        .max(1);
    if let Some(f) = (earliest..contact).rev().find(|f| no_hand(*f)) {
        return Ok((f, true, None));
    }
    let clear = (earliest..contact).rev().find_map(|f| {
        let d = &v.dets[f as usize - 1];
        let boxes: Vec<[f64; 4]> = d
            .hands
            .iter()
            .filter_map(|x| x.bbox.filter(|b| valid_box(*b)))
            .map(|b| px(&b, w, h))
            .collect();
        if boxes
            .iter()
            .any(|b| overlaps(&grow(*b, 10.0), &c.object_box))
        {
            return None;
        }
        let u = boxes.iter().copied().reduce(|a, b| {
            [
                a[0].min(b[0]),
                a[1].min(b[1]),
                a[2].max(b[2]),
                a[3].max(b[3]),
            ]
        });
        Some((f, false, u))
    });
    clear.ok_or((DropReason::NoHumanFreeFrame, None))
}

/// The homography chain back to the labelled frame over `(reference,
/// contact, end)`, one frame decoded at a time.
fn homography_chain(
    ctx: &Ctx,
    v: &Video,
    (reference, contact, end): (u32, u32, u32),
    sum: &mut Summary,
) -> Result<Chain, Dropped> {
    let cfg = ctx.cfg;
    let (w, h) = (vrb_epic::FRAME_WIDTH, vrb_epic::FRAME_HEIGHT);
    let mut chain: Vec<Matrix3<f64>> = Vec::with_capacity((end - reference + 1) as usize);
    let (mut prev, mut ref_feats): (Option<Features>, Option<Features>) = (None, None);
    let (mut ref_img, mut contact_img) = (None, None);
    let (mut min_inliers, mut rms_sum) = (u32::MAX, 0.0);
    for f in reference..=end {
        let path = v.id.frame_path(&cfg.frames_root, f);
        let t = Instant::now();
        let img = load(&path).ok_or((DropReason::FrameUnreadable, Some(path.clone())))?;
        sum.frames_decoded += 1;
        sum.time("decode", t);
        if img.dimensions() != (w, h) {
            return Err((DropReason::FrameUnreadable, Some(path)));
        }
        let t = Instant::now();
        let mask = masks(&v.dets[f as usize - 1], f >= contact, w, h);
        let feats = homography::features(&gray(&img), &mask, &ctx.pairs, &cfg.homography);
        sum.time("features", t);
        let t = Instant::now();
        let hf = match &prev {
            None => Matrix3::identity(),
            Some(pf) => {
                let fit = homography::estimate(&feats, pf, &cfg.homography, cfg.seed ^ f as u64)
                    .ok_or((DropReason::HomographyFailed, Some(path.clone())))?;
                sum.homography_pairs += 1;
                min_inliers = min_inliers.min(fit.inliers as u32);
                rms_sum += fit.rms_px;
                let prior = chain[chain.len() - 1] * fit.h;
                // Straight to the labelled frame, with the chain as the prior.
                match &ref_feats {
                    Some(rf) => {
                        homography::refine(&feats, rf, &prior, &cfg.homography).unwrap_or(prior)
                    }
                    None => prior,
                }
            }
        };
        sum.time("homography", t);
        chain.push(hf);
        if f == reference {
            ref_feats = Some(feats.clone());
            ref_img = Some(img.clone());
        }
        prev = Some(feats);
        if f == contact {
            contact_img = Some(img);
        }
    }
    let missing = || (DropReason::FrameUnreadable, None);
    Ok(Chain {
        reference,
        to_reference: chain,
        min_inliers,
        rms_sum,
        reference_img: ref_img.ok_or_else(missing)?,
        contact_img: contact_img.ok_or_else(missing)?,
    })
}

/// Contact points: the skin boundary inside the object box, 5 GMM means,
/// in the labelled frame.
fn contact_points(
    cfg: &Config,
    chain: &Chain,
    c: &Contact,
    sum: &mut Summary,
) -> Result<Vec<[f64; 2]>, Dropped> {
    let t = Instant::now();
    let ob = c.object_box;
    let (boundary, _) = skin::hand_boundary(&chain.contact_img, c.hand_box);
    let inside: Vec<[f64; 2]> = boundary
        .into_iter()
        .filter(|q| q[0] >= ob[0] && q[0] <= ob[2] && q[1] >= ob[1] && q[1] <= ob[3])
        .collect();
    sum.time("skin", t);
    if inside.len() < cfg.min_skin_points.max(CONTACTS) {
        return Err((DropReason::TooFewSkinPoints, None));
    }
    let t = Instant::now();
    let g = gmm::fit(&inside, CONTACTS, cfg.seed).ok_or((DropReason::TooFewSkinPoints, None))?;
    sum.time("gmm", t);
    let hc = chain.at(c.frame);
    Ok(g.means.iter().map(|m| homography::apply(&hc, *m)).collect())
}

/// Waypoints: the hand's box centre after contact, in the labelled frame,
/// resampled at `WAYPOINTS` times over `(end, fps)`; with those times (s).
fn waypoints(
    p: &ContactParams,
    v: &Video,
    chain: &Chain,
    c: &Contact,
    (end, fps): (u32, f64),
) -> Result<(Vec<[f64; 2]>, Vec<f64>), Dropped> {
    let (w, h) = (vrb_epic::FRAME_WIDTH as f64, vrb_epic::FRAME_HEIGHT as f64);
    let contact = c.frame;
    let track: Vec<(f64, [f64; 2])> = (contact..=end)
        .filter_map(|f| {
            let hd = best_hand(&v.dets[f as usize - 1], c.side, p.hand_score)?;
            let (cx, cy) = hd.bbox?.centre();
            let q = homography::apply(&chain.at(f), [cx as f64 * w, cy as f64 * h]);
            Some(((f - contact) as f64 / fps, q))
        })
        .collect();
    if track.is_empty() || track.len() * 2 < (end - contact + 1) as usize {
        return Err((DropReason::TrajectoryTooShort, None));
    }
    let track = smooth_track(track);
    let span = (end - contact) as f64 / fps;
    let times: Vec<f64> = (0..WAYPOINTS)
        .map(|k| span * k as f64 / (WAYPOINTS - 1) as f64)
        .collect();
    Ok((resample(&track, &times), times))
}

/// Crop origins: random, all contacts inside with an 8 px margin when they
/// fit, within the image, clear of the hand box if there is one.
fn make_crops(
    cfg: &Config,
    row: &Annotation,
    img: &RgbImage,
    contacts: &[[f64; 2]],
    waypoints: &[[f64; 2]],
    hand: Option<&[f64; 4]>,
) -> Result<Vec<Crop>, PathBuf> {
    let (w, h) = img.dimensions();
    let s = cfg.crop_size.min(w).min(h);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x63726f70);
    rng.set_stream(
        row.narration_id
            .bytes()
            .fold(0u64, |a, b| a.wrapping_mul(31).wrapping_add(b as u64)),
    );
    let lo = |k: usize| contacts.iter().map(|c| c[k]).fold(f64::INFINITY, f64::min);
    let hi = |k: usize| {
        contacts
            .iter()
            .map(|c| c[k])
            .fold(f64::NEG_INFINITY, f64::max)
    };
    let range = |k: usize, size: u32| -> (u32, u32) {
        let max_origin = size.saturating_sub(s);
        let a = (hi(k) + 8.0 - s as f64)
            .ceil()
            .clamp(0.0, max_origin as f64) as u32;
        let b = (lo(k) - 8.0).floor().clamp(0.0, max_origin as f64) as u32;
        if a <= b {
            (a, b)
        } else {
            let c = (0.5 * (lo(k) + hi(k)) - 0.5 * s as f64)
                .round()
                .clamp(0.0, max_origin as f64) as u32;
            (c, c)
        }
    };
    let (rx, ry) = (range(0, w), range(1, h));
    let mut out = Vec::new();
    let dir = cfg.out.join("crops");
    for i in 0..cfg.crops {
        let mut pick = None;
        for _ in 0..20 {
            let o = [rng.random_range(rx.0..=rx.1), rng.random_range(ry.0..=ry.1)];
            let b = [
                o[0] as f64,
                o[1] as f64,
                (o[0] + s) as f64,
                (o[1] + s) as f64,
            ];
            if hand.is_none_or(|hb| !overlaps(&b, hb)) {
                pick = Some(o);
                break;
            }
        }
        let Some(o) = pick else { continue };
        let crop = image::imageops::crop_imm(img, o[0], o[1], s, s).to_image();
        let file = format!("crops/{}_{i}.jpg", row.narration_id);
        let path = cfg.out.join(&file);
        let mut buf = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, 92)
            .encode(crop.as_raw(), s, s, image::ExtendedColorType::Rgb8)
            .map_err(|_| path.clone())?;
        std::fs::create_dir_all(&dir).map_err(|_| dir.clone())?;
        vrb_epic::write_atomic(&path, &buf).map_err(|_| path.clone())?;
        let rel = |q: &[f64; 2]| [q[0] - o[0] as f64, q[1] - o[1] as f64];
        out.push(Crop {
            file,
            origin: o,
            size: s,
            contacts: contacts.iter().map(rel).collect(),
            waypoints: waypoints.iter().map(rel).collect(),
        });
    }
    Ok(out)
}

fn video_files(out: &Path, id: &str) -> (PathBuf, PathBuf) {
    let d = out.join("videos");
    (
        d.join(format!("{id}.jsonl")),
        d.join(format!("{id}.summary.json")),
    )
}

/// Processes one video: its samples and its summary.
fn process_video(ctx: &Ctx, id: &VideoId, rows: &[&Annotation]) -> (Vec<Sample>, Summary) {
    let cfg = ctx.cfg;
    let mut sum = Summary {
        videos: 1,
        segments: rows.len() as u64,
        ..Default::default()
    };
    let fail = |sum: &mut Summary, reason: String, file: &Path| {
        sum.videos_failed += 1;
        sum.failures.push(Failure {
            video_id: id.to_string(),
            segment_id: None,
            reason,
            file: file.display().to_string(),
        });
    };
    let t = Instant::now();
    let pkl = id.detections_path(&cfg.detections_root);
    let dets = match vrb_epic::detections::read_pickle(&pkl) {
        Ok(d) => d,
        Err(e) => {
            fail(&mut sum, format!("detections unreadable: {e}"), &pkl);
            return (Vec::new(), sum);
        }
    };
    let dir = id.frames_dir(&cfg.frames_root);
    let frames = match count_frames(&dir) {
        Ok(n) => n,
        Err(e) => {
            fail(&mut sum, format!("frames folder unreadable: {e}"), &dir);
            return (Vec::new(), sum);
        }
    };
    sum.time("read", t);
    if frames as usize != dets.len() {
        fail(
            &mut sum,
            format!("{frames} frames but {} detection entries", dets.len()),
            &pkl,
        );
        return (Vec::new(), sum);
    }
    let v = Video {
        id: id.clone(),
        dets,
        frames,
    };
    let mut samples = Vec::new();
    for row in rows {
        match segment(ctx, &v, row, &mut sum) {
            Ok(s) => {
                sum.kept += 1;
                samples.push(s);
            }
            Err((r, file)) => {
                sum.drop(r);
                if r.is_bad_input() {
                    sum.failures.push(Failure {
                        video_id: id.to_string(),
                        segment_id: Some(row.narration_id.clone()),
                        reason: r.name().into(),
                        file: file.map(|f| f.display().to_string()).unwrap_or_default(),
                    });
                }
            }
        }
    }
    (samples, sum)
}

fn write_json<T: Serialize>(path: &Path, v: &T) -> Result<(), ExtractError> {
    let text =
        serde_json::to_string_pretty(v).map_err(|e| ExtractError::format(path, e.to_string()))?;
    vrb_epic::write_atomic(path, text.as_bytes()).map_err(ExtractError::Epic)
}

/// The shard's videos with their segments, in id order, and the rows whose
/// video id does not parse.
#[allow(clippy::type_complexity)]
fn shard_videos<'a>(
    cfg: &Config,
    rows: &'a [Annotation],
) -> (Vec<(VideoId, Vec<&'a Annotation>)>, Vec<Failure>) {
    let mut by_video: BTreeMap<VideoId, Vec<&Annotation>> = BTreeMap::new();
    let mut bad_ids = Vec::new();
    for r in rows {
        match r.video_id.parse::<VideoId>() {
            Ok(v) if cfg.shard.contains(&v.to_string()) => by_video.entry(v).or_default().push(r),
            Ok(_) => {}
            Err(e) => bad_ids.push(Failure {
                video_id: r.video_id.clone(),
                segment_id: Some(r.narration_id.clone()),
                reason: e.to_string(),
                file: cfg.annotations.display().to_string(),
            }),
        }
    }
    (by_video.into_iter().collect(), bad_ids)
}

/// One video's summary: read back when a previous run finished it cleanly,
/// else extracted and written (labels, then the summary that marks it done).
fn video_summary(ctx: &Ctx, id: &VideoId, rows: &[&Annotation]) -> Result<Summary, ExtractError> {
    let (lpath, spath) = video_files(&ctx.cfg.out, &id.to_string());
    let finished = std::fs::read_to_string(&spath)
        .ok()
        .and_then(|t| serde_json::from_str::<Summary>(&t).ok());
    match finished {
        // A video that met bad input is tried again (the input may be fixed).
        Some(s) if lpath.exists() && s.failures.is_empty() => Ok(s),
        _ => {
            let (samples, sum) = process_video(ctx, id, rows);
            vrb_epic::write_atomic(&lpath, crate::labels::to_jsonl(&samples).as_bytes())
                .map_err(ExtractError::Epic)?;
            write_json(&spath, &sum)?;
            Ok(sum)
        }
    }
}

/// Runs the extraction over the shard's videos (skipping finished ones) and
/// writes the shard's labels and summary.
pub fn run(cfg: &Config, progress: &(dyn Fn(Progress) + Sync)) -> Result<Summary, ExtractError> {
    let rows = vrb_epic::annotations::read_csv(&cfg.annotations).map_err(ExtractError::Epic)?;
    let (videos, bad_ids) = shard_videos(cfg, &rows);
    std::fs::create_dir_all(cfg.out.join("videos"))
        .map_err(|e| ExtractError::io(&cfg.out.join("videos"), e))?;
    let ctx = Ctx {
        cfg,
        pairs: homography::test_pairs(),
    };
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let total = Mutex::new(Summary::default());
    let error: Mutex<Option<ExtractError>> = Mutex::new(None);
    let t0 = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..cfg.workers.max(1) {
            s.spawn(|| {
                while let Some((id, rows)) = videos.get(next.fetch_add(1, Ordering::Relaxed)) {
                    let sum = match video_summary(&ctx, id, rows) {
                        Ok(sum) => sum,
                        Err(e) => {
                            *error.lock().unwrap_or_else(|p| p.into_inner()) = Some(e);
                            break;
                        }
                    };
                    let kept = {
                        let mut t = total.lock().unwrap_or_else(|p| p.into_inner());
                        t.add(&sum);
                        t.kept
                    };
                    progress(Progress {
                        done: done.fetch_add(1, Ordering::Relaxed) + 1,
                        total: videos.len(),
                        kept,
                    });
                }
            });
        }
    });
    if let Some(e) = error.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    let mut sum = total.into_inner().unwrap_or_else(|p| p.into_inner());
    sum.failures.extend(bad_ids);
    *sum.stage_s.entry("wall".into()).or_default() = t0.elapsed().as_secs_f64();
    let ids: Vec<String> = videos.iter().map(|(v, _)| v.to_string()).collect();
    let (labels, summary) = if cfg.shard.count == 1 {
        (cfg.out.join("labels.jsonl"), cfg.out.join("summary.json"))
    } else {
        let tag = cfg.shard.tag();
        (
            cfg.out.join(format!("labels.{tag}.jsonl")),
            cfg.out.join(format!("summary.{tag}.json")),
        )
    };
    concat_labels(&cfg.out, &ids, &labels)?;
    write_json(&summary, &sum)?;
    Ok(sum)
}

fn concat_labels(out: &Path, ids: &[String], dest: &Path) -> Result<(), ExtractError> {
    let mut all = String::new();
    for id in ids {
        let (l, _) = video_files(out, id);
        if let Ok(t) = std::fs::read_to_string(&l) {
            all.push_str(&t);
        }
    }
    vrb_epic::write_atomic(dest, all.as_bytes()).map_err(ExtractError::Epic)
}

/// Joins every finished video in `out/videos/` into `labels.jsonl` and
/// `summary.json` (after the shards of an array job have all finished).
pub fn merge(out: &Path) -> Result<Summary, ExtractError> {
    let dir = out.join("videos");
    let mut ids = Vec::new();
    for e in std::fs::read_dir(&dir).map_err(|e| ExtractError::io(&dir, e))? {
        let name = e
            .map_err(|e| ExtractError::io(&dir, e))?
            .file_name()
            .to_string_lossy()
            .into_owned();
        if let Some(id) = name.strip_suffix(".summary.json") {
            ids.push(id.to_string());
        }
    }
    ids.sort();
    let mut sum = Summary::default();
    for id in &ids {
        let (_, s) = video_files(out, id);
        let text = std::fs::read_to_string(&s).map_err(|e| ExtractError::io(&s, e))?;
        let v: Summary =
            serde_json::from_str(&text).map_err(|e| ExtractError::format(&s, e.to_string()))?;
        sum.add(&v);
    }
    concat_labels(out, &ids, &out.join("labels.jsonl"))?;
    write_json(&out.join("summary.json"), &sum)?;
    Ok(sum)
}
