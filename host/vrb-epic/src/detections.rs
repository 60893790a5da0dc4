//! The 100DOH hand-object detections: the messages of
//! `proto/detections.proto` (prost, hand-derived so no `protoc` is needed)
//! and the per-video pickle, a Python list whose entry i holds the serialized
//! `Detections` of frame i + 1.

use std::path::Path;

use prost::Message;
use serde_pickle::{DeOptions, SerOptions, Value};

use crate::{EpicError, FRAME_HEIGHT, FRAME_WIDTH, write_atomic};

/// The deepest container nesting a detections pickle may have: it is one
/// list of bytes (protocol 2 wraps each bytes object in a tuple, one more
/// level). Deeper files are refused before serde-pickle, which recurses.
pub const MAX_NESTING: usize = 8;

/// A box, normalised by the frame size (x by 456, y by 256).
#[derive(Clone, Copy, PartialEq, Message)]
pub struct BBox {
    /// Left edge.
    #[prost(float, tag = "1")]
    pub left: f32,
    /// Top edge.
    #[prost(float, tag = "2")]
    pub top: f32,
    /// Right edge.
    #[prost(float, tag = "3")]
    pub right: f32,
    /// Bottom edge.
    #[prost(float, tag = "4")]
    pub bottom: f32,
}

/// A 2D vector, normalised like [`BBox`].
#[derive(Clone, Copy, PartialEq, Message)]
pub struct FloatVector {
    /// x.
    #[prost(float, tag = "1")]
    pub x: f32,
    /// y.
    #[prost(float, tag = "2")]
    pub y: f32,
}

/// Which hand.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, prost::Enumeration)]
#[repr(i32)]
pub enum HandSide {
    /// Left hand.
    Left = 0,
    /// Right hand.
    Right = 1,
}

/// What the hand touches.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, prost::Enumeration)]
#[repr(i32)]
pub enum HandState {
    /// Touches nothing.
    NoContact = 0,
    /// Touches the person's own body.
    SelfContact = 1,
    /// Touches another person.
    AnotherPerson = 2,
    /// Holds a portable object.
    PortableObject = 3,
    /// Touches a stationary object (a door, a switch).
    StationaryObject = 4,
}

/// One detected hand.
#[derive(Clone, PartialEq, Message)]
pub struct HandDetection {
    /// Its box.
    #[prost(message, optional, tag = "1")]
    pub bbox: Option<BBox>,
    /// Detector confidence.
    #[prost(float, tag = "2")]
    pub score: f32,
    /// Contact state.
    #[prost(enumeration = "HandState", tag = "3")]
    pub state: i32,
    /// From the hand box centre to the centre of the object it touches.
    #[prost(message, optional, tag = "4")]
    pub object_offset: Option<FloatVector>,
    /// Which hand.
    #[prost(enumeration = "HandSide", tag = "5")]
    pub side: i32,
}

/// One detected object.
#[derive(Clone, PartialEq, Message)]
pub struct ObjectDetection {
    /// Its box.
    #[prost(message, optional, tag = "1")]
    pub bbox: Option<BBox>,
    /// Detector confidence.
    #[prost(float, tag = "2")]
    pub score: f32,
}

/// The detections of one frame.
#[derive(Clone, PartialEq, Message)]
pub struct Detections {
    /// The video, `PXX_YY`.
    #[prost(string, tag = "1")]
    pub video_id: String,
    /// The frame, 1-indexed.
    #[prost(int32, tag = "2")]
    pub frame_number: i32,
    /// Hands found.
    #[prost(message, repeated, tag = "3")]
    pub hands: Vec<HandDetection>,
    /// Objects found.
    #[prost(message, repeated, tag = "4")]
    pub objects: Vec<ObjectDetection>,
}

impl BBox {
    /// A box from pixel edges of a 456 x 256 frame.
    pub fn from_pixels(left: f32, top: f32, right: f32, bottom: f32) -> Self {
        let (w, h) = (FRAME_WIDTH as f32, FRAME_HEIGHT as f32);
        Self {
            left: left / w,
            top: top / h,
            right: right / w,
            bottom: bottom / h,
        }
    }

    /// Edges in pixels of a `width` x `height` frame: (left, top, right, bottom).
    pub fn to_pixels(&self, width: u32, height: u32) -> [f32; 4] {
        let (w, h) = (width as f32, height as f32);
        [self.left * w, self.top * h, self.right * w, self.bottom * h]
    }

    /// Centre, normalised.
    pub fn centre(&self) -> (f32, f32) {
        (
            0.5 * (self.left + self.right),
            0.5 * (self.top + self.bottom),
        )
    }
}

impl HandDetection {
    /// The hand's side, if the stored value is a known one.
    pub fn hand_side(&self) -> Option<HandSide> {
        HandSide::try_from(self.side).ok()
    }

    /// The contact state, if the stored value is a known one.
    pub fn hand_state(&self) -> Option<HandState> {
        HandState::try_from(self.state).ok()
    }

    /// The object this hand touches: the one whose centre is nearest to the
    /// hand centre plus its offset (100DOH's matching rule), above `min_score`.
    pub fn matched_object<'a>(
        &self,
        objects: &'a [ObjectDetection],
        min_score: f32,
    ) -> Option<&'a ObjectDetection> {
        let (hx, hy) = self.bbox?.centre();
        let off = self.object_offset.unwrap_or_default();
        let (tx, ty) = (hx + off.x, hy + off.y);
        objects
            .iter()
            .filter(|o| o.score >= min_score && o.bbox.is_some())
            .map(|o| {
                let (cx, cy) = o.bbox.unwrap_or_default().centre();
                ((cx - tx).powi(2) + (cy - ty).powi(2), o)
            })
            .filter(|(d, _)| d.is_finite())
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, o)| o)
    }
}

/// Writes a video's detections as the EPIC pickle (protocol 3, a list of
/// bytes), atomically. Entry i must be frame i + 1.
pub fn write_pickle(path: &Path, frames: &[Detections]) -> Result<(), EpicError> {
    for (i, d) in frames.iter().enumerate() {
        check_frame_number(path, i, d)?;
    }
    let list = Value::List(
        frames
            .iter()
            .map(|d| Value::Bytes(d.encode_to_vec()))
            .collect(),
    );
    let bytes = serde_pickle::value_to_vec(&list, SerOptions::new())
        .map_err(|e| EpicError::format(path, format!("pickling: {e}")))?;
    write_atomic(path, &bytes)
}

/// Entry `i` of a detections pickle must be frame `i + 1`.
fn check_frame_number(path: &Path, i: usize, d: &Detections) -> Result<(), EpicError> {
    if d.frame_number == i as i32 + 1 {
        return Ok(());
    }
    Err(EpicError::format(
        path,
        format!(
            "entry {i}: frame_number {} (expected {})",
            d.frame_number,
            i + 1
        ),
    ))
}

/// Reads a video's detections pickle (any pickle protocol), checking that
/// entry i is frame i + 1.
pub fn read_pickle(path: &Path) -> Result<Vec<Detections>, EpicError> {
    let bytes = std::fs::read(path).map_err(|e| EpicError::io(path, e))?;
    parse_pickle(path, &bytes)
}

/// [`read_pickle`] on bytes already read; `path` names them in errors.
pub fn parse_pickle(path: &Path, bytes: &[u8]) -> Result<Vec<Detections>, EpicError> {
    let depth = crate::nesting::max_depth(bytes);
    if depth > MAX_NESTING {
        return Err(EpicError::format(
            path,
            format!(
                "containers nested {depth} deep (at most {MAX_NESTING}: a detections pickle is a list of bytes)"
            ),
        ));
    }
    let value = serde_pickle::value_from_slice(bytes, DeOptions::new())
        .map_err(|e| EpicError::format(path, format!("not a pickle: {e}")))?;
    let items = match value {
        Value::List(v) | Value::Tuple(v) => v,
        other => {
            return Err(EpicError::format(
                path,
                format!("expected a list of bytes, found {}", kind(&other)),
            ));
        }
    };
    items
        .into_iter()
        .enumerate()
        .map(|(i, item)| {
            let Value::Bytes(b) = item else {
                return Err(EpicError::format(
                    path,
                    format!("entry {i}: expected bytes, found {}", kind(&item)),
                ));
            };
            let d = Detections::decode(b.as_slice()).map_err(|e| {
                EpicError::format(path, format!("entry {i}: not a Detections message: {e}"))
            })?;
            check_frame_number(path, i, &d)?;
            Ok(d)
        })
        .collect()
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::None => "None",
        Value::Bool(_) => "a bool",
        Value::I64(_) | Value::Int(_) => "an int",
        Value::F64(_) => "a float",
        Value::Bytes(_) => "bytes",
        Value::String(_) => "a str",
        Value::List(_) => "a list",
        Value::Tuple(_) => "a tuple",
        Value::Set(_) | Value::FrozenSet(_) => "a set",
        Value::Dict(_) => "a dict",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(n: i32) -> Detections {
        Detections {
            video_id: "P01_01".into(),
            frame_number: n,
            hands: vec![HandDetection {
                bbox: Some(BBox::from_pixels(100.0, 50.0, 160.0, 120.0)),
                score: 0.93,
                state: HandState::StationaryObject as i32,
                object_offset: Some(FloatVector { x: 0.05, y: -0.02 }),
                side: HandSide::Right as i32,
            }],
            objects: vec![ObjectDetection {
                bbox: Some(BBox::from_pixels(140.0, 20.0, 260.0, 110.0)),
                score: 0.8,
            }],
        }
    }

    #[test]
    fn a_pickle_round_trips() {
        let dir_guard = tempfile::tempdir().unwrap();
        let dir = dir_guard.path().join("dir");
        let p = dir.join("P01/P01_01.pkl");
        let frames: Vec<_> = (1..=4).map(sample).collect();
        write_pickle(&p, &frames).unwrap();
        assert_eq!(read_pickle(&p).unwrap(), frames);
    }

    #[test]
    fn bad_pickles_name_the_file_and_the_entry() {
        let dir_guard = tempfile::tempdir().unwrap();
        let dir = dir_guard.path().to_path_buf();
        let p = dir.join("x.pkl");
        std::fs::write(&p, b"not a pickle").unwrap();
        assert!(read_pickle(&p).unwrap_err().to_string().contains("x.pkl"));
        let list = Value::List(vec![
            Value::Bytes(sample(1).encode_to_vec()),
            Value::String("no".into()),
        ]);
        std::fs::write(
            &p,
            serde_pickle::value_to_vec(&list, SerOptions::new()).unwrap(),
        )
        .unwrap();
        let e = read_pickle(&p).unwrap_err().to_string();
        assert!(e.contains("entry 1") && e.contains("bytes"), "{e}");
        // Frames out of order.
        let list = Value::List(vec![Value::Bytes(sample(2).encode_to_vec())]);
        std::fs::write(
            &p,
            serde_pickle::value_to_vec(&list, SerOptions::new()).unwrap(),
        )
        .unwrap();
        assert!(
            read_pickle(&p)
                .unwrap_err()
                .to_string()
                .contains("frame_number 2")
        );
        assert!(write_pickle(&p, &[sample(3)]).is_err());
    }

    #[test]
    fn deeply_nested_pickles_are_refused_not_a_stack_overflow() {
        let mut b = vec![0x80, 2, b']'];
        b.extend(std::iter::repeat_n(0x85u8, 200_000));
        b.push(b'.');
        let e = parse_pickle(Path::new("deep.pkl"), &b)
            .unwrap_err()
            .to_string();
        assert!(e.contains("deep.pkl") && e.contains("200001 deep"), "{e}");
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(512))]
        #[test]
        fn arbitrary_or_damaged_pickles_are_errors_not_panics(
            cut in 0usize..400,
            flips in proptest::collection::vec((0usize..400, proptest::prelude::any::<u8>()), 0..6),
            noise in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..64),
        ) {
            let list = Value::List((1..=3).map(|i| Value::Bytes(sample(i).encode_to_vec())).collect());
            let mut b = serde_pickle::value_to_vec(&list, SerOptions::new()).unwrap();
            for (i, x) in flips {
                if let Some(v) = b.get_mut(i) { *v ^= x; }
            }
            b.truncate(cut.max(1));
            let _ = parse_pickle(Path::new("x.pkl"), &b);
            let _ = parse_pickle(Path::new("x.pkl"), &noise);
        }
    }

    #[test]
    fn the_hand_matches_the_object_its_offset_points_at() {
        let d = sample(1);
        let mut objs = d.objects.clone();
        objs.push(ObjectDetection {
            bbox: Some(BBox::from_pixels(0.0, 200.0, 40.0, 250.0)),
            score: 0.9,
        });
        let m = d.hands[0].matched_object(&objs, 0.5).unwrap();
        assert_eq!(m, &d.objects[0]);
        assert!(d.hands[0].matched_object(&objs, 0.95).is_none());
    }
}
