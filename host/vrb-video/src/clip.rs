//! Renders one clip in a compiled scene: frames (post-processed, JPEG),
//! detections, and the segment's annotation and ground truth.

use std::path::Path;

use image::codecs::jpeg::JpegEncoder;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vrb_epic::annotations::{Annotation, timestamp};
use vrb_epic::detections::{Detections, HandState};
use vrb_epic::layout::VideoId;
use vrb_epic::truth::{SegmentTruth, TRUTH_VERSION};
use vrb_epic::{FRAME_HEIGHT, FRAME_WIDTH};
use vrb_sim::detect::{body_points, pixel_box};
use vrb_sim::render::data_camera_info;
use vrb_sim::{CameraInfo, Layers, Renderer, Rendering, SimError};

use crate::detector::{TrueHand, detect, gauss};
use crate::hand::{Grip, Hand, hand_rotation, rgba};
use crate::motion::{Look, Outcome, Script, head_pose, in_view, min_jerk, shoulder, stance};
use crate::scene::Scene;
use crate::truth::{OBJECT_MARGIN_PX, boundary_in_box, grow, homography, pose7};
use vrb_extract::homography::apply_rows;

/// The geometry of a clip, fixed at its start.
struct Staging {
    eye: Point3<f64>,
    gaze: Point3<f64>,
    approach: Vector3<f64>,
    rot: UnitQuaternion<f64>,
    grip0: Point3<f64>,
    start: Isometry3<f64>,
    pre: Isometry3<f64>,
    /// Where the reach ends: at the contact, or short of it for a miss.
    reach_end: Isometry3<f64>,
    grip: Grip,
}

/// Fingertips stop this short of the grip point (a handle's radius), metres.
const PAD: f64 = 0.02;

fn outward(scene: &Scene, target: usize) -> Vector3<f64> {
    let root = scene.parts[target].bodies[0];
    let r = nalgebra::Matrix3::from_row_slice(&scene.data.xmat()[root]);
    r * -Vector3::y()
}

/// The pose before the final approach and the reach's end, `short_of`
/// metres farther back than a contact.
fn reach_poses(
    grip0: &Point3<f64>,
    approach: &Vector3<f64>,
    rot: UnitQuaternion<f64>,
    short_of: f64,
) -> (Isometry3<f64>, Isometry3<f64>) {
    let contact = grip0 - approach * (PAD + short_of);
    let pre = contact - approach * 0.14 + Vector3::new(0.0, 0.0, 0.03);
    let at = |x: Point3<f64>| Isometry3::from_parts(Translation3::from(x.coords), rot);
    (at(pre), at(contact))
}

fn stage(scene: &Scene, target: usize, p: &Script) -> Staging {
    let grip0 = scene.grip_point(target);
    let (eye, gaze) = stance(p, &grip0, &outward(scene, target), scene.stand_line);
    let mut approach = grip0 - eye;
    approach.z *= 0.5;
    let approach = approach.try_normalize(1e-9).unwrap_or(Vector3::y());
    let grip = scene.parts[target].part.grip;
    let rot = hand_rotation(grip, p.side, &approach);
    let (pre, reach_end) = reach_poses(&grip0, &approach, rot, p.short_of);
    let head0 = head_pose(p, &eye, &gaze, 0.0);
    let local = if p.hand_in_view_at_start {
        Vector3::new(0.12 * p.side.sign(), 0.12, 0.45)
    } else {
        Vector3::new(0.35 * p.side.sign(), 0.75, 0.25)
    };
    let start = Isometry3::from_parts(Translation3::from(in_view(&head0, local).coords), rot);
    Staging {
        eye,
        gaze,
        approach,
        rot,
        grip0,
        start,
        pre,
        reach_end,
        grip,
    }
}

fn lerp(a: &Isometry3<f64>, b: &Isometry3<f64>, k: f64) -> Isometry3<f64> {
    let ta = a.translation.vector;
    Isometry3::from_parts(
        Translation3::from(ta + (b.translation.vector - ta) * k),
        a.rotation.slerp(&b.rotation, k),
    )
}

/// Fingers of a missed reach close this far (of a grip) as the hand nears.
const MISS_CLOSURE: f64 = 0.3;

/// A missed reach hovers this long (s) before the hand withdraws.
const MISS_HOVER: f64 = 0.3;

/// The acting hand's pose and finger closure at `t`, and the part's motion
/// fraction. Idle hands stay where they started; a missed reach ends short
/// of the part, hovers, and withdraws over the time a grip would have
/// moved the part.
fn hand_at(p: &Script, s: &Staging, grip_now: &Point3<f64>, t: f64) -> (Isometry3<f64>, f64, f64) {
    let tc = p.t_contact();
    let full = match p.outcome {
        Outcome::Contact => 1.0,
        Outcome::Missed => MISS_CLOSURE,
        Outcome::Idle => return (s.start, 0.0, 0.0),
    };
    if t >= tc {
        if p.outcome == Outcome::Missed {
            let k = min_jerk((t - tc - MISS_HOVER) / p.t_manip);
            return (lerp(&s.reach_end, &s.start, k), full * (1.0 - k), 0.0);
        }
        let pose = Isometry3::from_parts(
            Translation3::from((grip_now - s.approach * PAD).coords),
            s.rot,
        );
        return (pose, 1.0, min_jerk((t - tc) / p.t_manip));
    }
    if t < p.t_idle {
        return (s.start, 0.0, 0.0);
    }
    let u = (t - p.t_idle) / p.t_reach;
    if u < 0.75 {
        (lerp(&s.start, &s.pre, min_jerk(u / 0.75)), 0.0, 0.0)
    } else {
        let k = min_jerk((u - 0.75) / 0.25);
        (lerp(&s.pre, &s.reach_end, k), full * k, 0.0)
    }
}

/// Per-frame records of a rendered clip.
#[derive(Default)]
struct Frames {
    dets: Vec<Detections>,
    cams: Vec<CameraInfo>,
    hand_visible: Vec<bool>,
    hand_centres: Vec<Option<[f64; 2]>>,
    tips_at_contact: Vec<Point3<f64>>,
    region_at_contact: Vec<[f64; 2]>,
}

/// The camera pipeline: exposure, tone curve, blur, noise.
pub fn develop(frame: &Rendering, look: &Look, r: &mut ChaCha8Rng) -> Vec<u8> {
    let mut img = image::RgbImage::from_raw(frame.width, frame.height, frame.rgb.clone())
        .unwrap_or_else(|| image::RgbImage::new(frame.width, frame.height));
    if look.blur > 0.0 {
        img = imageproc::filter::gaussian_blur_f32(&img, look.blur);
    }
    let lut: Vec<i16> = (0..256)
        .map(|v| {
            (255.0 * ((v as f64 / 255.0 * look.exposure).min(1.0)).powf(look.gamma)).round() as i16
        })
        .collect();
    // Noise from a table of normal samples, indexed by a xorshift stream:
    // a draw per byte from the table costs a shift, not a logarithm.
    let table: Vec<i16> = (0..NOISE_TABLE)
        .map(|_| gauss(r, look.noise).round() as i16)
        .collect();
    let mut x: u64 = r.random::<u64>() | 1;
    img.into_raw()
        .into_iter()
        .map(|v| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let n = table[(x >> (64 - NOISE_BITS)) as usize];
            (lut[v as usize] + n).clamp(0, 255) as u8
        })
        .collect()
}

const NOISE_BITS: u32 = 12;
const NOISE_TABLE: usize = 1 << NOISE_BITS;

fn write_jpeg(path: &Path, rgb: &[u8], w: u32, h: u32, q: u8) -> Result<(), SimError> {
    let mut buf = Vec::with_capacity(40_000);
    JpegEncoder::new_with_quality(&mut buf, q)
        .encode(rgb, w, h, image::ExtendedColorType::Rgb8)
        .map_err(|e| SimError::Input(format!("{}: JPEG encoding: {e}", path.display())))?;
    std::fs::write(path, &buf).map_err(|source| SimError::io(path, source))
}

/// Everything a clip needs besides the scene: its plan, target and folders.
#[allow(missing_docs)]
pub struct ClipJob<'a> {
    /// The clip's video id.
    pub video: VideoId,
    pub plan: &'a Script,
    /// Index of the target part in the scene.
    pub target: usize,
    /// Frames per second.
    pub fps: f64,
    /// Where the frames go (a `.partial` folder, renamed when complete).
    pub frames_dir: &'a Path,
}

/// Colours the hands and scales the lights for a clip.
pub fn dress(scene: &mut Scene, p: &Script) {
    let (skin, sleeve, gain) = (rgba(p.skin), rgba(p.sleeve), p.light_gain as f32);
    scene.start_clip(&|m, hands| {
        for h in hands {
            h.set_colours(m, skin, sleeve);
        }
        for d in m.light_diffuse_mut() {
            for c in d.iter_mut() {
                *c *= gain;
            }
        }
    });
}

/// Sets the scene at time `t`: the part's motion, the head, the acting
/// hand (pose, closure) and the other hand (resting in view, or hidden).
fn pose_person(
    scene: &mut Scene,
    p: &Script,
    s: &Staging,
    hand: &Hand,
    other: &Hand,
    target: usize,
    t: f64,
) {
    let grip_now = scene.grip_point(target);
    let (pose, closure, s_part) = hand_at(p, s, &grip_now, t);
    scene.set_part(target, p.phase(s_part));
    scene.forward();
    let grip_now = scene.grip_point(target);
    let pose = if p.outcome == Outcome::Contact && t >= p.t_contact() {
        Isometry3::from_parts(
            Translation3::from((grip_now - s.approach * PAD).coords),
            s.rot,
        )
    } else {
        pose
    };
    let head = head_pose(p, &s.eye, &s.gaze, t);
    scene.set_head(&head);
    hand.place(&mut scene.data, &pose, &shoulder(&head, p.side));
    hand.set_closure(&mut scene.data, s.grip, closure);
    match p.other_hand {
        Some((a, b)) if (a..b).contains(&t) => {
            let at = in_view(&head, Vector3::new(-0.22 * p.side.sign(), 0.28, 0.5));
            let rot = hand_rotation(Grip::Knob, p.side.other(), &(at - s.eye).normalize());
            let pose = Isometry3::from_parts(Translation3::from(at.coords), rot);
            other.place(&mut scene.data, &pose, &shoulder(&head, p.side.other()));
            other.set_closure(&mut scene.data, Grip::Knob, 0.3);
        }
        _ => other.hide(&mut scene.data),
    }
    scene.forward();
}

/// The true hands of a frame for the detector: the acting one (in contact
/// or not) and the other, when their boxes are in view.
fn true_hands(
    p: &Script,
    hb: Option<[f64; 4]>,
    contact: Option<HandState>,
    other: Option<[f64; 4]>,
) -> Vec<TrueHand> {
    let mut truths = Vec::new();
    if let Some(b) = hb {
        truths.push(TrueHand {
            bbox: b,
            side: p.side,
            contact,
        });
    }
    if let Some(b) = other {
        truths.push(TrueHand {
            bbox: b,
            side: p.side.other(),
            contact: None,
        });
    }
    truths
}

fn render_frames(
    scene: &mut Scene,
    r: &mut Renderer,
    job: &ClipJob,
    s: &Staging,
) -> Result<Frames, SimError> {
    let p = job.plan;
    let n = (p.duration() * job.fps).ceil().max(2.0) as u32;
    let contact_frame = (p.t_contact() * job.fps).ceil() as u32 + 1;
    let mut noise = ChaCha8Rng::seed_from_u64(p.noise_seed);
    let mut pixels = ChaCha8Rng::seed_from_u64(p.noise_seed ^ 0x5eed);
    let hand: Hand = scene.hands[usize::from(p.side == crate::hand::Side::Left)].clone();
    let other: Hand = scene.hands[usize::from(p.side != crate::hand::Side::Left)].clone();
    let bodies = scene.parts[job.target].bodies.clone();
    let contact_state = if scene.parts[job.target].part.portable() {
        HandState::PortableObject
    } else {
        HandState::StationaryObject
    };
    let mut out = Frames::default();
    for f in 1..=n {
        let t = (f - 1) as f64 / job.fps;
        pose_person(scene, p, s, &hand, &other, job.target, t);
        let cam = data_camera_info(&scene.data, "ego", FRAME_WIDTH, FRAME_HEIGHT)?;
        let hb = pixel_box(&cam, &hand.points(&scene.data));
        let ob =
            pixel_box(&cam, &body_points(&scene.data, &bodies)).map(|b| grow(b, OBJECT_MARGIN_PX));
        let touching = p.outcome == Outcome::Contact;
        let at_contact = touching && f == contact_frame;
        if at_contact {
            out.tips_at_contact = hand.fingertips(&scene.data);
        }
        let other_box = pixel_box(&cam, &other.points(&scene.data));
        let contact = (touching && f >= contact_frame).then_some(contact_state);
        let truths = true_hands(p, hb, contact, other_box);
        out.dets
            .push(detect(&mut noise, &job.video, f, &truths, ob));
        out.hand_visible.push(hb.is_some() || other_box.is_some());
        out.hand_centres
            .push(hb.map(|b| [0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])]));
        let layers = Layers {
            depth: false,
            robot_mask: false,
            hand_mask: at_contact,
            robot: false,
            hand: true,
        };
        let frame = r.render_data(&mut scene.data, "ego", layers)?;
        if let (true, Some(mask), Some(ob)) = (at_contact, frame.hand_mask.as_ref(), ob) {
            out.region_at_contact = boundary_in_box(mask, frame.width, frame.height, ob);
        }
        let rgb = develop(&frame, &p.look, &mut pixels);
        let path = job.frames_dir.join(vrb_epic::layout::frame_name(f));
        write_jpeg(&path, &rgb, frame.width, frame.height, p.look.jpeg_quality)?;
        out.cams.push(frame.camera);
    }
    Ok(out)
}

/// What a rendered clip gives back.
pub struct Rendered {
    /// Its detections, one per frame.
    pub detections: Vec<Detections>,
    /// Its annotation row.
    pub annotation: Annotation,
    /// Its ground truth.
    pub truth: SegmentTruth,
}

/// Renders a clip's frames into `job.frames_dir` and returns its records.
pub fn render_clip(
    scene: &mut Scene,
    r: &mut Renderer,
    job: &ClipJob,
    scene_seed: u64,
) -> Result<Rendered, SimError> {
    let p = job.plan;
    dress(scene, p);
    scene.set_part(job.target, p.phase(0.0));
    scene.forward();
    let s = stage(scene, job.target, p);
    let fr = render_frames(scene, r, job, &s)?;
    let n = fr.cams.len() as u32;
    let contact_frame = (p.t_contact() * job.fps).ceil() as u32 + 1;
    let part = &scene.parts[job.target].part;
    let truth = truth(&fr, job, &s, contact_frame, part.kind, scene_seed);
    let verb = match p.reversed {
        true => part.reverse_verb().unwrap_or(part.verb),
        false => part.verb,
    };
    let annotation = annotation(&job.video, verb, part.noun, p, job.fps, n);
    Ok(Rendered {
        detections: fr.dets,
        annotation,
        truth,
    })
}

fn truth(
    fr: &Frames,
    job: &ClipJob,
    s: &Staging,
    contact_frame: u32,
    kind: &str,
    seed: u64,
) -> SegmentTruth {
    // The reference frame: the last hand-free frame before contact (before
    // the reach's end, when there is no contact).
    let human_free = (1..contact_frame)
        .rev()
        .find(|f| !fr.hand_visible[(*f - 1) as usize]);
    let reference = human_free.unwrap_or(1);
    let ref_cam = fr.cams[(reference - 1) as usize];
    let kmat = ref_cam.intrinsics.matrix();
    let homographies: Vec<[f64; 9]> = fr
        .cams
        .iter()
        .map(|c| {
            homography(
                &kmat,
                &c.world_from_camera,
                &ref_cam.world_from_camera,
                &(-s.approach),
                &s.grip0,
            )
        })
        .collect();
    let finite = |p: [f64; 2]| p.iter().all(|x| x.is_finite());
    let contact_points = fr
        .tips_at_contact
        .iter()
        .filter_map(|w| ref_cam.project(w).map(|(u, v, _)| [u, v]))
        .collect();
    let h_contact = &homographies[(contact_frame - 1) as usize];
    let contact_region = fr
        .region_at_contact
        .iter()
        .map(|p| apply_rows(h_contact, *p))
        .filter(|p| finite(*p))
        .collect();
    let touching = job.plan.outcome == Outcome::Contact;
    let from = if touching {
        (contact_frame - 1) as usize
    } else {
        fr.hand_centres.len()
    };
    let hand_trajectory = fr.hand_centres[from..]
        .iter()
        .zip(&homographies[from..])
        .map(|(c, h)| c.map(|c| apply_rows(h, c)).filter(|p| finite(*p)))
        .collect();
    let k = ref_cam.intrinsics;
    SegmentTruth {
        version: TRUTH_VERSION,
        narration_id: format!("{}_0", job.video),
        video_id: job.video.to_string(),
        task: kind.into(),
        scene_seed: seed,
        human_free_frame: human_free,
        outcome: job.plan.outcome,
        contact_frame: touching.then_some(contact_frame),
        hand_side: job.plan.side.name().into(),
        contact_points,
        contact_region,
        hand_trajectory,
        homographies_to_reference: homographies,
        reference_frame: reference,
        fps: job.fps,
        intrinsics: [k.fx, k.fy, k.cx, k.cy],
        camera_poses: fr
            .cams
            .iter()
            .map(|c| pose7(&c.world_from_camera))
            .collect(),
        contact_points_world: fr.tips_at_contact.iter().map(|p| [p.x, p.y, p.z]).collect(),
    }
}

fn annotation(video: &VideoId, verb: &str, noun: &str, p: &Script, fps: f64, n: u32) -> Annotation {
    let ts = |f: u32| timestamp((f - 1) as f64 / fps);
    let start_frame = ((p.t_idle * fps) as u32 + 1).min(n);
    let (vc, nc) = epic_classes(verb, noun);
    Annotation {
        narration_id: format!("{video}_0"),
        participant_id: video.participant(),
        video_id: video.to_string(),
        narration_timestamp: ts(start_frame),
        start_timestamp: ts(start_frame),
        stop_timestamp: ts(n),
        start_frame,
        stop_frame: n,
        narration: format!("{verb} {noun}"),
        verb: verb.into(),
        verb_class: vc,
        noun: noun.into(),
        noun_class: nc,
        all_nouns: format!("['{noun}']"),
        all_noun_classes: format!("[{nc}]"),
    }
}

/// Verb and noun class indices. The pairs this project checked against
/// EPIC-KITCHENS-100's class tables keep their index (take 0, open 3,
/// turn-on 6, cupboard 3); the others get ids past the tables' ends (97
/// verbs, 300 nouns), so they never alias a real class.
fn epic_classes(verb: &str, noun: &str) -> (u32, u32) {
    const VERBS: [&str; 8] = [
        "press", "pull", "close", "turn", "push", "lift", "put", "turn-off",
    ];
    const NOUNS: [&str; 12] = [
        "microwave",
        "kettle",
        "light",
        "drawer",
        "tap",
        "window",
        "lever",
        "handle",
        "button",
        "coffee-machine",
        "laptop",
        "lock",
    ];
    const MORE: [&str; 3] = ["lid", "switch", "pan"];
    let v = match verb {
        "take" => 0,
        "open" => 3,
        "turn-on" => 6,
        _ => {
            97 + VERBS
                .iter()
                .position(|x| *x == verb)
                .map_or(VERBS.len(), |i| i) as u32
        }
    };
    let n = match noun {
        "cupboard" => 3,
        _ => {
            let all: Vec<&str> = NOUNS.iter().chain(&MORE).copied().collect();
            300 + all.iter().position(|x| *x == noun).map_or(all.len(), |i| i) as u32
        }
    };
    (v, n)
}

/// Draws a target among the parts `allowed` accepts (`None` when none
/// does): a category first, uniformly among the scene's, then one of its
/// parts, so the common furniture does not crowd out the rarer things.
pub fn draw_target(
    scene: &Scene,
    r: &mut ChaCha8Rng,
    allowed: &dyn Fn(&str) -> bool,
) -> Option<usize> {
    let mut kinds: Vec<&str> = scene
        .parts
        .iter()
        .map(|p| p.part.kind)
        .filter(|k| allowed(k))
        .collect();
    kinds.sort_unstable();
    kinds.dedup();
    if kinds.is_empty() {
        return None;
    }
    let kind = kinds[r.random_range(0..kinds.len())];
    let ok: Vec<usize> = (0..scene.parts.len())
        .filter(|i| scene.parts[*i].part.kind == kind)
        .collect();
    Some(ok[r.random_range(0..ok.len())])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A script with `outcome` (short_of drawn as the generator does) and a
    /// staging in front of a grip point, without a scene.
    fn setup(seed: u64, outcome: Outcome) -> (Script, Staging) {
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        let mut p = crate::motion::draw(&mut r);
        while p.outcome != outcome {
            p = crate::motion::draw(&mut r);
            if outcome != Outcome::Contact {
                crate::motion::draw_outcome(&mut r, 1.0, &mut p);
            }
        }
        let grip0 = Point3::new(0.1, 0.7, 0.9);
        let eye = Point3::new(0.0, 0.0, 1.5);
        let approach = (grip0 - eye).normalize();
        let rot = UnitQuaternion::identity();
        let (pre, reach_end) = reach_poses(&grip0, &approach, rot, p.short_of);
        let start = Isometry3::from_parts(Translation3::new(0.3, 0.2, 1.0), rot);
        let s = Staging {
            eye,
            gaze: grip0,
            approach,
            rot,
            grip0,
            start,
            pre,
            reach_end,
            grip: Grip::VerticalBar,
        };
        (p, s)
    }

    fn times(p: &Script) -> impl Iterator<Item = f64> + use<> {
        let end = p.duration();
        (0..=400).map(move |i| end * f64::from(i) / 400.0)
    }

    #[test]
    fn a_missed_reach_never_comes_closer_than_its_shortfall() {
        for seed in 0..8 {
            let (p, s) = setup(seed, Outcome::Missed);
            assert!((0.06..0.18).contains(&p.short_of), "{}", p.short_of);
            let mut closest = f64::INFINITY;
            for t in times(&p) {
                let (pose, closure, moved) = hand_at(&p, &s, &s.grip0, t);
                let d = (pose.translation.vector - s.grip0.coords).norm();
                closest = closest.min(d);
                assert!(closure <= MISS_CLOSURE + 1e-12 && moved == 0.0, "t {t}");
            }
            // It does reach: the closest approach is the shortfall itself.
            assert!((closest - (PAD + p.short_of)).abs() < 1e-9, "{closest}");
            let (last, _, _) = hand_at(&p, &s, &s.grip0, p.duration());
            let d_end = (last.translation.vector - s.grip0.coords).norm();
            assert!(d_end > closest + 0.01, "the hand did not withdraw");
        }
    }

    #[test]
    fn idle_hands_stay_where_they_started() {
        for seed in 0..4 {
            let (p, s) = setup(seed, Outcome::Idle);
            for t in times(&p) {
                assert_eq!(hand_at(&p, &s, &s.grip0, t), (s.start, 0.0, 0.0));
            }
        }
    }

    #[test]
    fn a_contact_reaches_the_grip_and_moves_the_part() {
        let (p, s) = setup(0, Outcome::Contact);
        let (pose, closure, _) = hand_at(&p, &s, &s.grip0, p.t_contact());
        let d = (pose.translation.vector - s.grip0.coords).norm();
        assert!((d - PAD).abs() < 1e-9 && closure == 1.0, "{d} {closure}");
        let (_, _, moved) = hand_at(&p, &s, &s.grip0, p.duration());
        assert_eq!(moved, 1.0);
    }
}
