//! The action segments of `EPIC_100_train.csv` (and its validation twin).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{EpicError, write_atomic};

/// One row of `EPIC_100_train.csv`, its columns in the file's order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Annotation {
    /// `PXX_YY_N`: the video and the segment's index in it.
    pub narration_id: String,
    /// `PXX`.
    pub participant_id: String,
    /// `PXX_YY`.
    pub video_id: String,
    /// When the narration was spoken, `HH:MM:SS.fff`.
    pub narration_timestamp: String,
    /// Segment start, `HH:MM:SS.fff`.
    pub start_timestamp: String,
    /// Segment end, `HH:MM:SS.fff`.
    pub stop_timestamp: String,
    /// First frame, 1-indexed.
    pub start_frame: u32,
    /// Last frame.
    pub stop_frame: u32,
    /// Free text, e.g. `open microwave`.
    pub narration: String,
    /// Verb, e.g. `open`.
    pub verb: String,
    /// Verb class index.
    pub verb_class: u32,
    /// Main noun, e.g. `microwave`.
    pub noun: String,
    /// Noun class index.
    pub noun_class: u32,
    /// Python list of the nouns, e.g. `['microwave']`.
    pub all_nouns: String,
    /// Python list of the noun classes, e.g. `[87]`.
    pub all_noun_classes: String,
}

/// `HH:MM:SS.fff` of a time in seconds (EPIC's timestamp format).
pub fn timestamp(seconds: f64) -> String {
    let ms = (seconds.max(0.0) * 1000.0).round() as u64;
    format!(
        "{:02}:{:02}:{:02}.{:03}",
        ms / 3_600_000,
        ms / 60_000 % 60,
        ms / 1000 % 60,
        ms % 1000
    )
}

/// Seconds of an `HH:MM:SS.fff` timestamp.
pub fn parse_timestamp(s: &str) -> Option<f64> {
    let mut it = s.split(':');
    let h: f64 = it.next()?.parse().ok()?;
    let m: f64 = it.next()?.parse().ok()?;
    let sec: f64 = it.next()?.parse().ok()?;
    if it.next().is_some() || !(0.0..60.0).contains(&m) || !(0.0..60.0).contains(&sec) {
        return None;
    }
    Some(h * 3600.0 + m * 60.0 + sec)
}

/// Writes the rows (with the header) atomically.
pub fn write_csv(path: &Path, rows: &[Annotation]) -> Result<(), EpicError> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows {
        w.serialize(r)
            .map_err(|e| EpicError::format(path, format!("row {}: {e}", r.narration_id)))?;
    }
    let bytes = w
        .into_inner()
        .map_err(|e| EpicError::format(path, e.to_string()))?;
    write_atomic(path, &bytes)
}

/// Whether `id` can be a file name as it is: 1 to 64 ASCII letters,
/// digits, `_` or `-` (EPIC's `P01_01_0`, `P01_101_12`).
pub fn is_safe_id(id: &str) -> bool {
    (1..=64).contains(&id.len())
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// Reads every row; an error names the line and the column.
pub fn read_csv(path: &Path) -> Result<Vec<Annotation>, EpicError> {
    let mut r = csv::Reader::from_path(path).map_err(|e| match e.into_kind() {
        csv::ErrorKind::Io(io) => EpicError::io(path, io),
        other => EpicError::format(path, format!("{other:?}")),
    })?;
    let headers = r
        .headers()
        .map_err(|e| EpicError::format(path, e.to_string()))?
        .clone();
    let mut out = Vec::new();
    let mut rec = csv::StringRecord::new();
    while r
        .read_record(&mut rec)
        .map_err(|e| EpicError::format(path, e.to_string()))?
    {
        let line = rec.position().map_or(0, |p| p.line());
        let row: Annotation = rec
            .deserialize(Some(&headers))
            .map_err(|e| EpicError::format(path, format!("line {line}: {e}")))?;
        // It names output files (crops, labels): no path may come out of it.
        if !is_safe_id(&row.narration_id) {
            return Err(EpicError::format(
                path,
                format!(
                    "line {line}: narration_id `{}` is not an id (1 to 64 letters, digits, `_` or `-`, as EPIC's P01_01_0)",
                    row.narration_id.escape_debug()
                ),
            ));
        }
        for (field, ts) in [
            ("start_timestamp", &row.start_timestamp),
            ("stop_timestamp", &row.stop_timestamp),
        ] {
            if parse_timestamp(ts).is_none() {
                return Err(EpicError::format(
                    path,
                    format!("{}: {field} `{ts}` is not HH:MM:SS.fff", row.narration_id),
                ));
            }
        }
        if row.stop_frame < row.start_frame || row.start_frame == 0 {
            return Err(EpicError::format(
                path,
                format!(
                    "{}: frames {}..{} (1-indexed, start <= stop)",
                    row.narration_id, row.start_frame, row.stop_frame
                ),
            ));
        }
        out.push(row);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_id_that_could_leave_the_output_folder_is_refused_naming_its_line() {
        let d = tempfile::tempdir().unwrap();
        let good = sample();
        let p = d.path().join("a.csv");
        write_csv(&p, std::slice::from_ref(&good)).unwrap();
        assert_eq!(read_csv(&p).unwrap().len(), 1);
        for bad in ["../../etc/x", "P01/01", "", ".hidden", "P01_01_0 ", "é"] {
            let mut row = good.clone();
            row.narration_id = bad.into();
            write_csv(&p, &[good.clone(), row]).unwrap();
            let e = read_csv(&p).unwrap_err().to_string();
            assert!(
                e.contains("line 3") && e.contains("narration_id"),
                "{bad}: {e}"
            );
        }
        assert!(is_safe_id("P01_101_12") && is_safe_id("EGTEA-a_3"));
    }

    #[test]
    fn timestamps_round_trip() {
        assert_eq!(timestamp(3723.5), "01:02:03.500");
        assert_eq!(parse_timestamp("01:02:03.500"), Some(3723.5));
        assert_eq!(parse_timestamp("00:61:00.0"), None);
        assert_eq!(parse_timestamp("x"), None);
    }

    fn sample() -> Annotation {
        Annotation {
            narration_id: "P01_01_0".into(),
            participant_id: "P01".into(),
            video_id: "P01_01".into(),
            narration_timestamp: timestamp(0.5),
            start_timestamp: timestamp(0.2),
            stop_timestamp: timestamp(2.0),
            start_frame: 11,
            stop_frame: 100,
            narration: "open microwave".into(),
            verb: "open".into(),
            verb_class: 3,
            noun: "microwave".into(),
            noun_class: 87,
            all_nouns: "['microwave']".into(),
            all_noun_classes: "[87]".into(),
        }
    }

    #[test]
    fn the_header_is_epics_and_rows_round_trip() {
        let row = sample();
        let dir_guard = tempfile::tempdir().unwrap();
        let dir = dir_guard.path().join("dir");
        let p = dir.join("EPIC_100_train.csv");
        write_csv(&p, std::slice::from_ref(&row)).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.starts_with("narration_id,participant_id,video_id,narration_timestamp,start_timestamp,stop_timestamp,start_frame,stop_frame,narration,verb,verb_class,noun,noun_class,all_nouns,all_noun_classes\n"));
        assert_eq!(read_csv(&p).unwrap(), vec![row.clone()]);
        let bad = text.replace("100,open", "5,open");
        std::fs::write(&p, bad).unwrap();
        assert!(read_csv(&p).unwrap_err().to_string().contains("P01_01_0"));
    }
}
