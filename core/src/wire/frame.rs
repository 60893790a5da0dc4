//! Framing: `COBS(postcard(Envelope) ++ CRC-32 LE) 0x00`, and a stream
//! decoder with a fixed buffer that takes bytes in any chunking.

use super::PROTOCOL_VERSION;
use super::msg::Envelope;
use crate::model::load::CRC32;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// Largest frame body (postcard bytes plus the 4-byte CRC) either side sends.
pub const MAX_BODY: usize = 512;
/// Largest encoded frame, delimiter included: what a buffer for one frame needs.
pub const MAX_FRAME: usize = cobs::max_encoding_length(MAX_BODY) + 1;

/// Why a frame could not be built or was dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameError {
    /// The message does not fit [`MAX_BODY`] or the output buffer.
    TooLarge,
    /// The COBS encoding is broken.
    Cobs,
    /// Shorter than a CRC, or the CRC does not match.
    Crc,
    /// postcard could not decode the body as the expected message type.
    Body,
    /// The sender speaks another protocol version (the version it sent).
    Version(u8),
    /// More than [`MAX_FRAME`] bytes arrived without a delimiter.
    Overflow,
}

/// Encodes `msg` with sequence number `seq` into `out`; returns the frame's
/// length (delimiter included).
pub fn encode<M: Serialize>(seq: u16, msg: &M, out: &mut [u8]) -> Result<usize, FrameError> {
    let mut body = [0u8; MAX_BODY];
    let env = Envelope {
        version: PROTOCOL_VERSION,
        seq,
        msg,
    };
    let used = postcard::to_slice(&env, &mut body[..MAX_BODY - 4])
        .map_err(|_| FrameError::TooLarge)?
        .len();
    let crc = CRC32.checksum(&body[..used]).to_le_bytes();
    body[used..used + 4].copy_from_slice(&crc);
    let n = cobs::try_encode(&body[..used + 4], out).map_err(|_| FrameError::TooLarge)?;
    let end = out.get_mut(n).ok_or(FrameError::TooLarge)?;
    *end = 0;
    Ok(n + 1)
}

/// Counters of what a [`Decoder`] saw.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DecodeStats {
    /// Frames decoded.
    pub frames: u32,
    /// Frames dropped: COBS, CRC, body or overflow.
    pub malformed: u32,
    /// Frames dropped for another protocol version.
    pub version: u32,
}

impl DecodeStats {
    /// All dropped frames.
    pub fn dropped(&self) -> u32 {
        self.malformed.saturating_add(self.version)
    }
}

/// A stream accumulator: feed bytes as they come; whole frames come out.
#[derive(Clone, Debug)]
pub struct Decoder {
    buf: [u8; MAX_FRAME],
    len: usize,
    overflow: bool,
    stats: DecodeStats,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Decoder {
    /// An empty decoder.
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_FRAME],
            len: 0,
            overflow: false,
            stats: DecodeStats {
                frames: 0,
                malformed: 0,
                version: 0,
            },
        }
    }

    /// What was decoded and dropped so far.
    pub fn stats(&self) -> DecodeStats {
        self.stats
    }

    /// Takes one byte; at a delimiter returns the frame it ended (or why it
    /// was dropped). Empty frames (two delimiters in a row) are skipped.
    pub fn feed<M: DeserializeOwned>(
        &mut self,
        byte: u8,
    ) -> Option<Result<Envelope<M>, FrameError>> {
        if byte != 0 {
            if self.len < MAX_FRAME {
                self.buf[self.len] = byte;
                self.len += 1;
            } else {
                self.overflow = true;
            }
            return None;
        }
        let (len, overflow) = (self.len, self.overflow);
        self.len = 0;
        self.overflow = false;
        if overflow {
            self.stats.malformed = self.stats.malformed.saturating_add(1);
            return Some(Err(FrameError::Overflow));
        }
        if len == 0 {
            return None;
        }
        let r = Self::parse(&mut self.buf[..len]);
        match &r {
            Ok(_) => self.stats.frames = self.stats.frames.saturating_add(1),
            Err(FrameError::Version(_)) => {
                self.stats.version = self.stats.version.saturating_add(1)
            }
            Err(_) => self.stats.malformed = self.stats.malformed.saturating_add(1),
        }
        Some(r)
    }

    /// Feeds `bytes`, calling `on_frame` for each good frame; dropped frames
    /// are only counted.
    pub fn feed_all<M: DeserializeOwned>(
        &mut self,
        bytes: &[u8],
        mut on_frame: impl FnMut(Envelope<M>),
    ) {
        for &b in bytes {
            if let Some(Ok(f)) = self.feed::<M>(b) {
                on_frame(f);
            }
        }
    }

    fn parse<M: DeserializeOwned>(raw: &mut [u8]) -> Result<Envelope<M>, FrameError> {
        let n = cobs::decode_in_place(raw).map_err(|_| FrameError::Cobs)?;
        let body = raw.get(..n).ok_or(FrameError::Cobs)?;
        if n < 5 {
            return Err(FrameError::Crc);
        }
        let (payload, crc) = body.split_at(n - 4);
        let want = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
        if CRC32.checksum(payload) != want {
            return Err(FrameError::Crc);
        }
        // The version is the first byte (a u8 in postcard is one byte).
        if payload[0] != PROTOCOL_VERSION {
            return Err(FrameError::Version(payload[0]));
        }
        let (env, rest) =
            postcard::take_from_bytes::<Envelope<M>>(payload).map_err(|_| FrameError::Body)?;
        if !rest.is_empty() {
            return Err(FrameError::Body);
        }
        Ok(env)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::msg::*;
    use proptest::prelude::*;
    use std::vec::Vec;

    fn sample_msgs() -> Vec<HostMsg> {
        let mut chunk = heapless::Vec::new();
        for i in 0..IMAGE_CHUNK {
            chunk.push(i as u8).unwrap();
        }
        std::vec![
            HostMsg::Heartbeat,
            HostMsg::PushJoint {
                q: [0.1, -0.2, 0.3, -1.5, 0.0, 1.5, 0.7, 0.0],
                min_duration: 1.0
            },
            HostMsg::PushCartesian {
                position: [0.4, 0.0, 0.5],
                quaternion_wxyz: [0.0, 1.0, 0.0, 0.0],
                min_duration: 0.5
            },
            HostMsg::ImageChunk {
                offset: 27392,
                data: chunk
            },
            HostMsg::ArmState {
                q: [1.0; 8],
                dq: [f32::NAN; 8],
                coriolis: [0.0; 8],
                stamp: u32::MAX
            },
            HostMsg::EStop,
        ]
    }

    fn encode_all(msgs: &[HostMsg]) -> Vec<u8> {
        let mut out = Vec::new();
        for (i, m) in msgs.iter().enumerate() {
            let mut buf = [0u8; MAX_FRAME];
            let n = encode(i as u16, m, &mut buf).unwrap();
            assert_eq!(buf[..n - 1].iter().position(|&b| b == 0), None);
            out.extend_from_slice(&buf[..n]);
        }
        out
    }

    fn same(a: &HostMsg, b: &HostMsg) -> bool {
        // NaN != NaN: compare the encodings.
        let (mut x, mut y) = ([0u8; MAX_BODY], [0u8; MAX_BODY]);
        postcard::to_slice(a, &mut x).unwrap() == postcard::to_slice(b, &mut y).unwrap()
    }

    #[test]
    fn every_frame_fits_and_round_trips() {
        let msgs = sample_msgs();
        let bytes = encode_all(&msgs);
        let mut d = Decoder::new();
        let mut got = Vec::new();
        d.feed_all::<HostMsg>(&bytes, |f| got.push(f));
        assert_eq!(got.len(), msgs.len());
        for (i, (g, m)) in got.iter().zip(&msgs).enumerate() {
            assert_eq!(g.seq as usize, i);
            assert!(same(&g.msg, m));
        }
        assert_eq!(d.stats().dropped(), 0);
    }

    #[test]
    fn bad_crc_and_version_are_counted() {
        let mut buf = [0u8; MAX_FRAME];
        let n = encode(7, &HostMsg::Start, &mut buf).unwrap();
        let mut bad = buf[..n].to_vec();
        bad[1] ^= 0x40;
        let mut d = Decoder::new();
        assert!(matches!(d.feed_all_collect(&bad).as_slice(), []));
        assert_eq!(d.stats().malformed, 1);
        // Another version: re-encode by hand.
        let mut raw = [0u8; 64];
        let env = Envelope {
            version: 9,
            seq: 1,
            msg: HostMsg::Start,
        };
        let mut body = postcard::to_slice(&env, &mut raw).unwrap().to_vec();
        let crc = CRC32.checksum(&body).to_le_bytes();
        body.extend_from_slice(&crc);
        let mut enc = [0u8; 80];
        let n = cobs::encode(&body, &mut enc);
        let mut enc = enc[..n].to_vec();
        enc.push(0);
        let mut r = None;
        for b in enc {
            if let Some(x) = d.feed::<HostMsg>(b) {
                r = Some(x);
            }
        }
        assert_eq!(r.unwrap().unwrap_err(), FrameError::Version(9));
        assert_eq!(d.stats().version, 1);
    }

    impl Decoder {
        fn feed_all_collect(&mut self, b: &[u8]) -> Vec<Envelope<HostMsg>> {
            let mut v = Vec::new();
            self.feed_all(b, |f| v.push(f));
            v
        }
    }

    proptest! {
        #[test]
        fn any_chunking_and_garbage_recovers(
            garbage in proptest::collection::vec(any::<u8>(), 0..1500),
            cuts in proptest::collection::vec(1usize..64, 1..200),
        ) {
            let msgs = sample_msgs();
            // Garbage first, then a delimiter, then good frames: all good frames come out.
            let mut stream = garbage.clone();
            stream.push(0);
            stream.extend(encode_all(&msgs));
            let mut d = Decoder::new();
            let mut got = Vec::new();
            let mut at = 0;
            let mut k = 0;
            while at < stream.len() {
                let n = cuts[k % cuts.len()].min(stream.len() - at);
                d.feed_all::<HostMsg>(&stream[at..at + n], |f| got.push(f));
                at += n;
                k += 1;
            }
            // Garbage can decode as a valid frame only with a matching CRC: vanishingly rare,
            // but allowed; the real frames must all be there, in order, at the end.
            prop_assert!(got.len() >= msgs.len());
            let tail = &got[got.len() - msgs.len()..];
            for (g, m) in tail.iter().zip(&msgs) {
                prop_assert!(same(&g.msg, m));
            }
        }

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..3000)) {
            let mut d = Decoder::new();
            let mut n = 0;
            d.feed_all::<HostMsg>(&bytes, |_| n += 1);
            let s = d.stats();
            prop_assert!(s.frames as usize == n);
        }
    }
}
