//! The stream decoder on arbitrary bytes in arbitrary chunks: never panics,
//! counts every frame it ends, and a frame appended after the garbage still
//! decodes (it resynchronises on the delimiter).
#![no_main]

use libfuzzer_sys::fuzz_target;
use vrb_core::wire::{CtrlMsg, Decoder, HostMsg, MAX_FRAME, encode};

fuzz_target!(|data: &[u8]| {
    let mut host = Decoder::new();
    let mut ctrl = Decoder::new();
    let mut n_host = 0u32;
    for chunk in data.chunks(1 + (data.first().copied().unwrap_or(0) as usize % 17)) {
        host.feed_all::<HostMsg>(chunk, |_| n_host += 1);
        ctrl.feed_all::<CtrlMsg>(chunk, |_| {});
    }
    assert_eq!(host.stats().frames, n_host);
    let mut buf = [0u8; MAX_FRAME];
    let n = encode(7, &HostMsg::Heartbeat, &mut buf).unwrap();
    let mut tail = std::vec![0u8];
    tail.extend_from_slice(&buf[..n]);
    let mut got = None;
    host.feed_all::<HostMsg>(&tail, |f| got = Some(f));
    let f = got.expect("a good frame after garbage decodes");
    assert_eq!((f.seq, f.msg), (7, HostMsg::Heartbeat));
});
