//! Byte transports under the wire protocol: a real serial port (the
//! serialport crate) or a TCP socket (QEMU's emulated UART, a serial-to-TCP
//! bridge). Each can be reopened after a loss, which is what the serial
//! link's reconnect logic builds on. [`Framed`] is the protocol over any of
//! them: the one client of the firmware's wire format on the host.

use std::io::{self, Read, Write};
use std::net::TcpStream;
use std::time::Duration;

use vrb_core::wire::{self, CtrlMsg, Decoder, Envelope, HostMsg, MAX_FRAME};

/// Where a serial link goes, parsed from `serial:...` on the command line.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Endpoint {
    /// A serial device and its baud rate (`serial:/dev/ttyACM0` or `serial:/dev/ttyACM0@921600`).
    Port {
        /// Device path.
        path: String,
        /// Baud rate.
        baud: u32,
    },
    /// A TCP byte stream (`serial:tcp:127.0.0.1:4000`).
    Tcp(String),
}

/// Longest a write may block (a peer that stops reading): then it is an
/// error and the link goes down instead of hanging the caller.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(1);

/// Baud rate when a port names none: the firmware UART's rate on real boards.
pub const DEFAULT_BAUD: u32 = 921_600;

impl Endpoint {
    /// Parses the part after `serial:`.
    pub fn parse(s: &str) -> Result<Self, vrb_choice::InvalidValue> {
        let bad = |why: String| vrb_choice::InvalidValue::new("serial endpoint", s, why);
        if let Some(addr) = s.strip_prefix("tcp:") {
            if addr
                .rsplit_once(':')
                .is_none_or(|(h, p)| h.is_empty() || p.parse::<u16>().is_err())
            {
                return Err(bad("expected tcp:HOST:PORT".into()));
            }
            return Ok(Self::Tcp(addr.to_string()));
        }
        if s.is_empty() {
            return Err(bad("empty: expected a device path or tcp:HOST:PORT".into()));
        }
        let (path, baud) = match s.rsplit_once('@') {
            Some((path, baud)) => (
                path,
                baud.parse()
                    .ok()
                    .filter(|&b| b > 0)
                    .ok_or_else(|| bad(format!("baud rate {baud:?} is not a positive integer")))?,
            ),
            None => (s, DEFAULT_BAUD),
        };
        Ok(Self::Port {
            path: path.to_string(),
            baud,
        })
    }

    /// Opens the endpoint.
    pub fn open(&self) -> io::Result<Box<dyn Transport>> {
        Ok(match self {
            Self::Port { path, baud } => Box::new(SerialTransport::open(path, *baud)?),
            Self::Tcp(addr) => Box::new(TcpTransport::open(addr)?),
        })
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Port { path, baud } => write!(f, "{path}@{baud}"),
            Self::Tcp(a) => write!(f, "tcp:{a}"),
        }
    }
}

/// A bidirectional byte stream with read timeouts.
pub trait Transport: Send {
    /// Writes all of `bytes`.
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()>;
    /// Reads what is there, waiting up to `timeout`; `Ok(0)` means nothing came.
    /// A closed stream is an error (`UnexpectedEof`).
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize>;
}

fn quiet(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
    )
}

/// A TCP stream (no Nagle delay: frames are small and latency matters).
pub struct TcpTransport(TcpStream);

impl TcpTransport {
    /// Connects to `addr` (`HOST:PORT`), giving up after 2 s.
    pub fn open(addr: &str) -> io::Result<Self> {
        use std::net::ToSocketAddrs;
        let mut last = io::Error::new(io::ErrorKind::NotFound, format!("{addr}: no address"));
        for a in addr.to_socket_addrs()? {
            match TcpStream::connect_timeout(&a, Duration::from_secs(2)) {
                Ok(s) => {
                    s.set_nodelay(true)?;
                    s.set_write_timeout(Some(WRITE_TIMEOUT))?;
                    return Ok(Self(s));
                }
                Err(e) => last = e,
            }
        }
        Err(last)
    }
}

impl Transport for TcpTransport {
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.0.write_all(bytes)
    }
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        self.0
            .set_read_timeout(Some(timeout.max(Duration::from_millis(1))))?;
        match self.0.read(buf) {
            Ok(0) => Err(io::Error::new(
                io::ErrorKind::UnexpectedEof,
                "the other side closed the connection",
            )),
            Ok(n) => Ok(n),
            Err(e) if quiet(&e) => Ok(0),
            Err(e) => Err(e),
        }
    }
}

impl TcpTransport {
    /// A connected stream (no Nagle delay, writes bounded by [`WRITE_TIMEOUT`]).
    pub fn from_stream(s: TcpStream) -> io::Result<Self> {
        s.set_nodelay(true)?;
        s.set_write_timeout(Some(WRITE_TIMEOUT))?;
        Ok(Self(s))
    }
}

/// The wire protocol over a byte transport: host messages framed out,
/// controller frames decoded in (malformed ones counted and dropped).
pub struct Framed {
    transport: Box<dyn Transport>,
    decoder: Decoder,
}

impl Framed {
    /// The protocol over `transport`, with a fresh decoder.
    pub fn new(transport: Box<dyn Transport>) -> Self {
        Self {
            transport,
            decoder: Decoder::new(),
        }
    }

    /// Sends `msg` as one frame with sequence number `seq`.
    pub fn send(&mut self, seq: u16, msg: &HostMsg) -> io::Result<()> {
        let mut frame = [0u8; MAX_FRAME];
        // Every HostMsg fits a frame; a failure here is a bug, not input.
        let n = wire::encode(seq, msg, &mut frame)
            .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, format!("encode: {e:?}")))?;
        self.transport.write_all(&frame[..n])
    }

    /// Reads what arrives within `timeout` and hands every decoded frame to
    /// `each`; returns the bytes read (0: nothing came). A closed stream is
    /// an error (`UnexpectedEof`).
    pub fn receive(
        &mut self,
        timeout: Duration,
        mut each: impl FnMut(Envelope<CtrlMsg>),
    ) -> io::Result<usize> {
        let mut buf = [0u8; 4096];
        let n = self.transport.read(&mut buf, timeout)?;
        self.decoder.feed_all::<CtrlMsg>(&buf[..n], &mut each);
        Ok(n)
    }

    /// Frames dropped as malformed so far.
    pub fn dropped(&self) -> u32 {
        self.decoder.stats().dropped()
    }
}

/// A serial device (8N1, no flow control).
pub struct SerialTransport(Box<dyn serialport::SerialPort>);

impl SerialTransport {
    /// Opens `path` at `baud`.
    pub fn open(path: &str, baud: u32) -> io::Result<Self> {
        let port = serialport::new(path, baud)
            .timeout(Duration::from_millis(10))
            .open()
            .map_err(io::Error::from)?;
        Ok(Self(port))
    }
}

impl Transport for SerialTransport {
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.0.write_all(bytes)
    }
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        self.0
            .set_timeout(timeout.max(Duration::from_millis(1)))
            .map_err(io::Error::from)?;
        match self.0.read(buf) {
            Ok(n) => Ok(n),
            Err(e) if quiet(&e) => Ok(0),
            Err(e) => Err(e),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_parse_and_bad_ones_are_named() {
        assert_eq!(
            Endpoint::parse("/dev/ttyACM0").unwrap(),
            Endpoint::Port {
                path: "/dev/ttyACM0".into(),
                baud: DEFAULT_BAUD
            }
        );
        assert_eq!(
            Endpoint::parse("/dev/ttyUSB1@115200").unwrap(),
            Endpoint::Port {
                path: "/dev/ttyUSB1".into(),
                baud: 115_200
            }
        );
        assert_eq!(
            Endpoint::parse("tcp:127.0.0.1:4000").unwrap(),
            Endpoint::Tcp("127.0.0.1:4000".into())
        );
        assert!(
            Endpoint::parse("tcp:localhost")
                .unwrap_err()
                .why
                .contains("tcp:HOST:PORT")
        );
        assert!(
            Endpoint::parse("/dev/x@fast")
                .unwrap_err()
                .why
                .contains("\"fast\"")
        );
        assert!(Endpoint::parse("").is_err());
    }

    #[test]
    fn a_missing_device_is_an_error_naming_it() {
        let path = "/dev/vrb-no-such-port";
        assert!(Endpoint::parse(path).unwrap().open().is_err());
        // serialport's message lacks the path; the link names it.
        let opts = crate::serial::SerialOpts::default();
        let e = crate::serial::SerialLink::open(Endpoint::parse(path).unwrap(), opts)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains(path), "{e}");
    }

    #[test]
    fn a_peer_that_stops_reading_makes_a_write_fail_not_hang() {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap().to_string();
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        // Accepts and never reads, until told to go.
        let h = std::thread::spawn(move || {
            let (_s, _) = l.accept().unwrap();
            let _ = rx.recv();
        });
        let mut t = TcpTransport::open(&addr).unwrap();
        let chunk = vec![0u8; 1 << 20];
        let t0 = std::time::Instant::now();
        let e = (0..1024)
            .find_map(|_| t.write_all(&chunk).err())
            .expect("socket buffers are far below 1 GiB");
        assert!(quiet(&e), "{e}");
        assert!(t0.elapsed() < WRITE_TIMEOUT * 5, "{:?}", t0.elapsed());
        tx.send(()).unwrap();
        h.join().unwrap();
    }

    #[test]
    fn tcp_round_trip_and_close_is_an_error() {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap().to_string();
        let h = std::thread::spawn(move || {
            let (mut s, _) = l.accept().unwrap();
            let mut b = [0u8; 3];
            s.read_exact(&mut b).unwrap();
            s.write_all(&b).unwrap();
        });
        let mut t = TcpTransport::open(&addr).unwrap();
        t.write_all(b"abc").unwrap();
        let mut buf = [0u8; 8];
        let mut got = Vec::new();
        while got.len() < 3 {
            let n = t.read(&mut buf, Duration::from_millis(100)).unwrap();
            got.extend_from_slice(&buf[..n]);
        }
        assert_eq!(got, b"abc");
        h.join().unwrap();
        let e = loop {
            match t.read(&mut buf, Duration::from_millis(100)) {
                Ok(_) => continue,
                Err(e) => break e,
            }
        };
        assert_eq!(e.kind(), io::ErrorKind::UnexpectedEof);
    }
}
