//! Whether a TCP connection's far end is a socket of a given process
//! (Linux: `/proc/net/tcp` for the socket's inode, `/proc/PID/fd` for its
//! owner). Elsewhere only a loopback peer is accepted.

use std::net::SocketAddr;

/// Whether `peer` (as `accept` reports it) is a socket that process `pid` holds.
pub(super) fn owned_by(pid: u32, peer: &SocketAddr) -> bool {
    if !peer.ip().is_loopback() {
        return false;
    }
    #[cfg(target_os = "linux")]
    {
        socket_inode(peer).is_some_and(|inode| holds(pid, inode))
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = pid;
        true
    }
}

/// The inode of the local TCP socket bound to `addr` (IPv4 table).
#[cfg(target_os = "linux")]
fn socket_inode(addr: &SocketAddr) -> Option<u64> {
    let SocketAddr::V4(a) = addr else {
        return None;
    };
    // /proc/net/tcp writes the address as the u32 in host order, hex.
    let want = format!(
        "{:08X}:{:04X}",
        u32::from_ne_bytes(a.ip().octets()),
        a.port()
    );
    let table = std::fs::read_to_string("/proc/net/tcp").ok()?;
    table.lines().skip(1).find_map(|l| {
        let f: Vec<&str> = l.split_whitespace().collect();
        (f.get(1) == Some(&want.as_str()))
            .then(|| f.get(9)?.parse().ok())
            .flatten()
    })
}

#[cfg(target_os = "linux")]
fn holds(pid: u32, inode: u64) -> bool {
    let want = format!("socket:[{inode}]");
    let Ok(fds) = std::fs::read_dir(format!("/proc/{pid}/fd")) else {
        return false;
    };
    fds.flatten()
        .any(|fd| std::fs::read_link(fd.path()).is_ok_and(|t| t.as_os_str() == want.as_str()))
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    use super::*;

    #[test]
    fn a_connection_is_owned_by_the_process_that_opened_it_only() {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let client = std::net::TcpStream::connect(l.local_addr().unwrap()).unwrap();
        let (_server, peer) = l.accept().unwrap();
        assert_eq!(peer, client.local_addr().unwrap());
        assert!(owned_by(std::process::id(), &peer));
        // Another process (a child that holds no socket) does not own it.
        let mut other = std::process::Command::new("sleep")
            .arg("5")
            .spawn()
            .unwrap();
        assert!(!owned_by(other.id(), &peer));
        let _ = other.kill();
        let _ = other.wait();
    }
}
