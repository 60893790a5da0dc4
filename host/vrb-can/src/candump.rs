//! candump log files (`candump -l`, read by `canplayer` and cantools):
//! one frame per line, `(SECONDS.MICROS) IFACE ID#DATA`, id and data in hex.

use std::io::BufRead;
use std::path::Path;

use crate::frame::Frame;

/// One logged frame.
#[derive(Clone, Debug, PartialEq)]
#[allow(missing_docs)]
pub struct Entry {
    /// Timestamp, seconds.
    pub t: f64,
    /// Interface name.
    pub iface: String,
    pub frame: Frame,
}

/// A line that is not a candump record.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)]
pub enum LogError {
    /// Reading or writing failed.
    #[error("{path}: {err}")]
    Io { path: String, err: std::io::Error },
    /// A malformed line.
    #[error("{path}:{line}: {why} in {text:?}")]
    Parse {
        path: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        why: String,
        text: String,
    },
}

/// Formats one entry as a candump line (no newline).
pub fn format_entry(e: &Entry) -> String {
    let mut s = format!("({:.6}) {} {:03X}#", e.t, e.iface, e.frame.id());
    for b in e.frame.data() {
        s.push_str(&format!("{b:02X}"));
    }
    s
}

/// Parses one candump line.
pub fn parse_line(text: &str) -> Result<Entry, String> {
    let mut it = text.split_whitespace();
    let t = it
        .next()
        .and_then(|s| s.strip_prefix('(')?.strip_suffix(')'))
        .ok_or("no (timestamp)")?;
    let t: f64 = t
        .parse()
        .ok()
        .filter(|t: &f64| t.is_finite())
        .ok_or_else(|| format!("timestamp {t:?}"))?;
    let iface = it.next().ok_or("no interface")?.to_string();
    let body = it.next().ok_or("no ID#DATA")?;
    if it.next().is_some() {
        return Err("trailing fields".into());
    }
    let (id, data) = body.split_once('#').ok_or("no '#' between id and data")?;
    if id.len() != 3 {
        return Err(format!(
            "id {id:?}: expected 3 hex digits (11-bit ids only)"
        ));
    }
    let id = u16::from_str_radix(id, 16).map_err(|_| format!("id {id:?} is not hex"))?;
    if data.starts_with('R') {
        return Err("remote frames are not used by CANopen here".into());
    }
    if data.len() % 2 != 0 || data.len() > 16 || !data.is_ascii() {
        return Err(format!(
            "data {data:?}: expected up to 8 bytes of hex pairs"
        ));
    }
    let bytes: Result<Vec<u8>, _> = (0..data.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&data[i..i + 2], 16))
        .collect();
    let bytes = bytes.map_err(|_| format!("data {data:?} is not hex"))?;
    let frame = Frame::new(id, &bytes).map_err(|e| e.to_string())?;
    Ok(Entry { t, iface, frame })
}

/// Reads a whole log; blank lines are skipped.
pub fn read(path: &Path) -> Result<Vec<Entry>, LogError> {
    let p = path.display().to_string();
    let f = std::fs::File::open(path).map_err(|err| LogError::Io {
        path: p.clone(),
        err,
    })?;
    let mut out = Vec::new();
    for (i, line) in std::io::BufReader::new(f).lines().enumerate() {
        let line = line.map_err(|err| LogError::Io {
            path: p.clone(),
            err,
        })?;
        if line.trim().is_empty() {
            continue;
        }
        out.push(parse_line(&line).map_err(|why| LogError::Parse {
            path: p.clone(),
            line: i + 1,
            why,
            text: line.clone(),
        })?);
    }
    Ok(out)
}

/// Writes a log atomically ([`vrb_durable::write_atomic`]).
pub fn write(path: &Path, entries: &[Entry]) -> Result<(), LogError> {
    let mut text = String::new();
    for e in entries {
        text.push_str(&format_entry(e));
        text.push('\n');
    }
    vrb_durable::write_atomic(path, text.as_bytes()).map_err(|err| LogError::Io {
        path: path.display().to_string(),
        err,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn lines_round_trip_and_errors_say_what() {
        let e = parse_line("(1700000000.123456) can0 181#0011223344556677").unwrap();
        assert_eq!(e.frame.id(), 0x181);
        assert_eq!(
            e.frame.data(),
            &[0, 0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77]
        );
        assert_eq!(
            format_entry(&e),
            "(1700000000.123456) can0 181#0011223344556677"
        );
        assert_eq!(
            parse_line("(0.0) can0 080#").unwrap().frame.data(),
            &[] as &[u8]
        );
        assert!(parse_line("can0 181#00").unwrap_err().contains("timestamp"));
        assert!(
            parse_line("(1.0) can0 1810#00")
                .unwrap_err()
                .contains("3 hex")
        );
        assert!(
            parse_line("(1.0) can0 181#0")
                .unwrap_err()
                .contains("hex pairs")
        );
        assert!(
            parse_line("(1.0) can0 181#zz")
                .unwrap_err()
                .contains("not hex")
        );
        assert!(
            parse_line("(1.0) can0 181#R")
                .unwrap_err()
                .contains("remote")
        );
    }

    #[test]
    fn non_finite_times_and_non_ascii_data_are_refused_not_panicked_on() {
        for bad in [
            "(NaN) can0 181#00",
            "(inf) can0 181#00",
            // 4 bytes, an even count: the old hex loop sliced into the é.
            "(1.0) can0 181#aéb",
        ] {
            assert!(parse_line(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_bad_line_is_named_by_file_and_number() {
        let dir_guard = tempfile::tempdir().unwrap();
        let dir = dir_guard.path().to_path_buf();
        let p = dir.join("x.log");
        std::fs::write(&p, "(1.0) can0 080#\n\n(2.0) can0 zz#\n").unwrap();
        let e = read(&p).unwrap_err().to_string();
        assert!(e.contains("x.log:3"), "{e}");
    }

    proptest! {
        #[test]
        fn any_frame_round_trips(id in 0u16..0x800, data in proptest::collection::vec(any::<u8>(), 0..=8), t in 0u32..2_000_000_000) {
            let e = Entry { t: t as f64 + 0.25, iface: "can1".into(), frame: Frame::new(id, &data).unwrap() };
            prop_assert_eq!(parse_line(&format_entry(&e)).unwrap(), e);
        }

        #[test]
        fn garbage_never_panics(s in "\\PC{0,60}") {
            let _ = parse_line(&s);
        }
    }
}
