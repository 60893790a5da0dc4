//! Just enough of QEMU's machine protocol (QMP) to learn the port its
//! serial server bound: greeting, `qmp_capabilities`, `query-chardev`.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::process::Child;
use std::time::{Duration, Instant};

use super::QemuError;

/// Waits for QEMU's QMP socket at `sock` and returns `HOST:PORT` of its
/// `serial0` TCP server.
pub(super) fn serial_address(sock: &Path, child: &mut Child) -> Result<String, QemuError> {
    let t0 = Instant::now();
    let stream = loop {
        match UnixStream::connect(sock) {
            Ok(s) => break s,
            Err(_) if t0.elapsed() < Duration::from_secs(20) => {
                if let Some(status) = child.try_wait()? {
                    return Err(QemuError::Qemu(format!("exited ({status}) before QMP")));
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(e) => return Err(QemuError::Qemu(format!("QMP socket: {e}"))),
        }
    };
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    let mut w = stream.try_clone()?;
    let mut r = BufReader::new(stream);
    let mut line = String::new();
    let mut next = |r: &mut BufReader<UnixStream>| -> Result<serde_json::Value, QemuError> {
        loop {
            line.clear();
            if r.read_line(&mut line)? == 0 {
                return Err(QemuError::Qemu("QMP closed".into()));
            }
            let v: serde_json::Value = serde_json::from_str(&line)
                .map_err(|e| QemuError::Qemu(format!("QMP: {e}: {line}")))?;
            // Events may come in between; answers carry `return` or `error`.
            if v.get("event").is_none() {
                return Ok(v);
            }
        }
    };
    next(&mut r)?; // the greeting
    writeln!(w, r#"{{"execute":"qmp_capabilities"}}"#)?;
    next(&mut r)?;
    writeln!(w, r#"{{"execute":"query-chardev"}}"#)?;
    let v = next(&mut r)?;
    serial0_address(&v).ok_or_else(|| QemuError::Qemu(format!("no serial0 TCP server in {v}")))
}

/// `127.0.0.1:PORT` from a `query-chardev` answer's `serial0` entry
/// (`"filename": "disconnected:tcp:127.0.0.1:42573,server=on"`).
fn serial0_address(answer: &serde_json::Value) -> Option<String> {
    let dev = answer
        .get("return")?
        .as_array()?
        .iter()
        .find(|d| d.get("label").and_then(|l| l.as_str()) == Some("serial0"))?;
    let name = dev.get("filename")?.as_str()?;
    let tcp = &name[name.find("tcp:")? + 4..];
    let addr = tcp.split(',').next()?;
    let port: u16 = addr.rsplit_once(':')?.1.parse().ok()?;
    (port != 0).then(|| addr.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_serial_servers_port_is_read_from_query_chardev() {
        let v: serde_json::Value = serde_json::from_str(
            r#"{"return": [{"frontend-open": false, "filename": "vc", "label": "parallel0"},
            {"frontend-open": true, "filename": "disconnected:tcp:127.0.0.1:42573,server=on", "label": "serial0"}]}"#,
        )
        .unwrap();
        assert_eq!(serial0_address(&v).as_deref(), Some("127.0.0.1:42573"));
        let none: serde_json::Value = serde_json::from_str(
            r#"{"return": [{"filename": "tcp:127.0.0.1:0,server=on", "label": "serial0"}]}"#,
        )
        .unwrap();
        assert_eq!(serial0_address(&none), None);
    }
}
