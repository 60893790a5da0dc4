//! The controller firmware under QEMU: one place for the command line
//! (MPS2 AN386, Cortex-M4F, semihosting), the firmware ELF paths, and the
//! two ways its UART0 reaches the host on loopback TCP: QEMU as the server
//! ([`QemuServer`], for links that connect and reconnect) or QEMU connecting
//! to a listener of this process ([`spawn_connected`], accepting only the
//! QEMU child's own socket).

use std::io::Read;
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

mod peer;
mod qmp;

macro_rules! firmware_dir {
    () => {
        "firmware-shim/target/thumbv7em-none-eabihf/release"
    };
}

/// Where `make firmware` puts the firmware binaries, from the repository root.
pub const FIRMWARE_DIR: &str = firmware_dir!();

/// The controller firmware's ELF, from the repository root.
pub const FIRMWARE_ELF: &str = concat!(firmware_dir!(), "/vrb-firmware");

/// The firmware binary `bin` (`vrb-firmware`, `bench`, `selftest`) of this
/// checkout, by absolute path (for tests and tools run from anywhere).
pub fn firmware_bin(bin: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(FIRMWARE_DIR)
        .join(bin)
}

/// What went wrong starting or reaching QEMU.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)]
pub enum QemuError {
    /// The firmware ELF is not there.
    #[error("firmware ELF {0} not found (build it with `make firmware`)")]
    NoElf(PathBuf),
    /// QEMU could not be started.
    #[error("starting {qemu}: {err} (install qemu-system-arm; `make setup` does)")]
    Spawn {
        /// The QEMU binary.
        qemu: String,
        err: std::io::Error,
    },
    /// Socket trouble.
    #[error("QEMU link: {0}")]
    Io(#[from] std::io::Error),
    /// QEMU did not connect or listen in time, or exited.
    #[error("QEMU: {0}")]
    Qemu(String),
}

/// The QEMU command line for an ELF on the MPS2 AN386 (Cortex-M4F);
/// `VRB_QEMU` names another binary. `icount`: one instruction per ns of
/// virtual time (instruction counts, not speed).
pub fn qemu_command(elf: &Path, icount: bool) -> Command {
    let mut c =
        Command::new(std::env::var("VRB_QEMU").unwrap_or_else(|_| "qemu-system-arm".into()));
    c.args([
        "-cpu",
        "cortex-m4",
        "-machine",
        "mps2-an386",
        "-display",
        "none",
        "-monitor",
        "none",
    ]);
    c.args(["-semihosting-config", "enable=on,target=native"]);
    if icount {
        c.args(["-icount", "shift=0"]);
    }
    c.arg("-kernel").arg(elf);
    c
}

/// Starts `cmd` (QEMU on `elf`) with stderr captured.
fn spawn(elf: &Path, mut cmd: Command) -> Result<Child, QemuError> {
    if !elf.is_file() {
        return Err(QemuError::NoElf(elf.to_path_buf()));
    }
    cmd.stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    let qemu = format!("{:?}", cmd.get_program());
    cmd.spawn().map_err(|err| QemuError::Spawn { qemu, err })
}

/// An error if the child exited (with what it printed), or if `t0` is more
/// than 20 s ago (the child is killed); `what` says what was awaited.
fn check_alive(child: &mut Child, t0: Instant, what: &str) -> Result<(), QemuError> {
    if let Some(status) = child.try_wait()? {
        let mut err = String::new();
        if let Some(mut e) = child.stderr.take() {
            let _ = e.read_to_string(&mut err);
        }
        let err = err.trim();
        return Err(QemuError::Qemu(format!(
            "exited ({status}) before {what}: {err}"
        )));
    }
    if t0.elapsed() > Duration::from_secs(20) {
        let _ = child.kill();
        let _ = child.wait();
        return Err(QemuError::Qemu(format!("no {what} within 20 s")));
    }
    Ok(())
}

/// The firmware under QEMU with its UART as a TCP server on loopback, for
/// links that connect (and reconnect) as clients. Killed on drop.
pub struct QemuServer {
    child: Child,
    /// The UART's `HOST:PORT`.
    pub addr: String,
    _qmp_dir: tempfile::TempDir,
}

impl QemuServer {
    /// Starts QEMU on `elf` and waits until its UART port accepts connections.
    /// QEMU binds the port itself (port 0, the kernel's choice) and says which
    /// over QMP on a socket in a private folder: no port is released and
    /// handed over, so no other process can take it in between.
    pub fn spawn(elf: &Path) -> Result<Self, QemuError> {
        let qmp_dir = tempfile::Builder::new().prefix("vrb-qmp").tempdir()?;
        let qmp = qmp_dir.path().join("qmp.sock");
        let mut cmd = qemu_command(elf, false);
        cmd.args(["-serial", "tcp:127.0.0.1:0,server=on,wait=off,nodelay=on"]);
        cmd.arg("-qmp")
            .arg(format!("unix:{},server=on,wait=off", qmp.display()));
        let mut child = spawn(elf, cmd)?;
        let addr = match qmp::serial_address(&qmp, &mut child) {
            Ok(a) => a,
            Err(e) => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(e);
            }
        };
        let t0 = Instant::now();
        // A probe connection; QEMU serves the next client after it closes.
        while TcpStream::connect(&addr).is_err() {
            check_alive(&mut child, t0, &format!("listening on {addr}"))?;
            std::thread::sleep(Duration::from_millis(20));
        }
        Ok(Self {
            child,
            addr,
            _qmp_dir: qmp_dir,
        })
    }
}

impl Drop for QemuServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A QEMU child whose UART0 is connected to a socket of this process.
/// Killed on drop.
pub struct QemuConnected {
    child: Child,
    /// The UART's stream (blocking, no delay).
    pub stream: TcpStream,
}

impl Drop for QemuConnected {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts QEMU on `elf` with UART0 connected to a socket this process
/// listens on, and waits for the connection. Only the QEMU child's own
/// connection is taken: anyone else on this machine could connect first.
pub fn spawn_connected(elf: &Path) -> Result<QemuConnected, QemuError> {
    let listener = TcpListener::bind("127.0.0.1:0")?;
    let port = listener.local_addr()?.port();
    let mut cmd = qemu_command(elf, false);
    // QEMU's side without Nagle too: the UART writes a byte at a time, and
    // Nagle against the host's delayed ACK stalls frames by ~40 ms.
    cmd.args(["-serial", &format!("tcp:127.0.0.1:{port},nodelay=on")]);
    let mut child = spawn(elf, cmd)?;
    listener.set_nonblocking(true)?;
    let t0 = Instant::now();
    let stream = loop {
        match listener.accept() {
            Ok((s, peer)) if peer::owned_by(child.id(), &peer) => break s,
            Ok((s, peer)) => {
                eprintln!("warning: refused a connection from {peer}: not the QEMU child's");
                drop(s);
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                check_alive(&mut child, t0, "connecting")?;
                std::thread::sleep(Duration::from_millis(5));
            }
            Err(e) => return Err(e.into()),
        }
    };
    stream.set_nonblocking(false)?;
    stream.set_nodelay(true)?;
    Ok(QemuConnected { child, stream })
}

/// Runs `elf` to completion under `-icount shift=0`, its UART unconnected;
/// returns its exit status and standard output (the bench prints its
/// figures there).
pub fn run_to_end(elf: &Path) -> Result<(std::process::ExitStatus, String), QemuError> {
    if !elf.is_file() {
        return Err(QemuError::NoElf(elf.to_path_buf()));
    }
    let mut cmd = qemu_command(elf, true);
    cmd.args(["-serial", "null"]);
    let qemu = format!("{:?}", cmd.get_program());
    let out = cmd.output().map_err(|err| QemuError::Spawn { qemu, err })?;
    Ok((
        out.status,
        String::from_utf8_lossy(&out.stdout).into_owned(),
    ))
}
