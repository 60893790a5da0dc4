//! Splitting one operator's output across workers.
//!
//! The core stays single-threaded: it cuts an operator's output (and gives
//! each part its own working memory) into [`Share`]s, and a [`Workers`]
//! implementation runs the same job on each. The host's runs them on
//! threads; [`Sequential`] runs them in turn. A share computes whole output
//! rows, or, for layers of few rows and many weights, every row's values of
//! some output channels (so each worker streams only its channels'
//! weights). Every output value comes from the same integer arithmetic, so
//! the result is bit-identical however the output is cut.

use crate::nn::NnError;
use core::ops::Range;

/// Most shares one operator is cut into.
pub const MAX_SHARES: usize = 16;

/// One worker's part of an operator: output rows `rows` (pixels for a
/// convolution, image rows for a transposed one, tokens for a linear
/// layer), of every output channel or of channels `cols` alone, written
/// into `out`, with its own working memory.
#[derive(Debug)]
pub struct Share<'s> {
    /// The output rows this share computes.
    pub rows: Range<usize>,
    /// The output channels it computes: `None` for all of them.
    pub cols: Option<Range<usize>>,
    /// Its values, row-major (`rows.len()` rows of its channels).
    pub out: &'s mut [u8],
    /// Working memory, at least the operator's scratch length.
    pub scratch: &'s mut [i32],
}

/// The job run on every share of one operator.
pub type Job<'j> = dyn Fn(&mut Share<'_>) -> Result<(), NnError> + Sync + 'j;

/// Runs the shares of an operator, possibly at once.
pub trait Workers {
    /// How many shares to cut an operator of `work` multiply-accumulates
    /// (element operations for an addition) into, at most [`MAX_SHARES`]
    /// (fewer when it has fewer rows or spare scratch). `u64::MAX` asks how
    /// many an operator could get at most.
    fn count(&self, work: u64) -> usize;
    /// Calls `job` once on every share and returns the first error.
    fn run(&self, shares: &mut [Share<'_>], job: &Job<'_>) -> Result<(), NnError>;
}

/// Runs every share in turn on the calling thread (one share per operator).
#[derive(Clone, Copy, Debug, Default)]
pub struct Sequential;

impl Workers for Sequential {
    fn count(&self, _: u64) -> usize {
        1
    }

    fn run(&self, shares: &mut [Share<'_>], job: &Job<'_>) -> Result<(), NnError> {
        shares.iter_mut().try_for_each(job)
    }
}

/// An operator's output as rows: how many, bytes per row, the work of the
/// whole operator, and whether its rows can also be cut by channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Rows {
    pub(crate) count: usize,
    pub(crate) bytes: usize,
    pub(crate) work: u64,
    pub(crate) channels: Option<Channels>,
}

/// The output channels of an operator whose kernel streams all its weights
/// once per block of `block` rows: `count` channels of `elem` bytes each.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Channels {
    pub(crate) count: usize,
    pub(crate) elem: usize,
    pub(crate) block: usize,
}

/// Channels per channel share are cut at multiples of this, so the
/// kernels' register tiles stay whole.
const CHANNEL_STEP: usize = 16;

impl Channels {
    /// Whether cutting by channel into `n` shares streams fewer weights per
    /// worker than cutting `rows` rows: a row share streams every channel's
    /// weights once per block of its rows, a channel share its own
    /// channels' once per block of all rows.
    fn beats_rows(&self, rows: usize, n: usize) -> bool {
        let by_rows = rows.div_ceil(n).div_ceil(self.block) * self.count;
        let own = self.count.div_ceil(n).next_multiple_of(CHANNEL_STEP);
        n >= 2 && n <= self.count / CHANNEL_STEP && rows.div_ceil(self.block) * own < by_rows
    }

    /// The first channel of share `i` of `n` (`count` for `i == n`).
    fn bound(&self, i: usize, n: usize) -> usize {
        (self.count * i / n)
            .next_multiple_of(CHANNEL_STEP)
            .min(self.count)
    }
}

/// Cuts the output of an operator of `rows` into at most `workers.count()`
/// shares of near-equal size, by rows or (where [`Channels::beats_rows`]) by
/// channel: share 0 takes `scratch`, the others `spare` in chunks of
/// `chunk_words` (the number of shares also fits what `spare` holds), then
/// runs `job` on them with `workers`.
pub(crate) fn run_shares(
    workers: &dyn Workers,
    rows: Rows,
    output: &mut [u8],
    scratch: &mut [i32],
    spare: &mut [i32],
    chunk_words: usize,
    job: &Job<'_>,
) -> Result<(), NnError> {
    let fit = 1 + spare.len().checked_div(chunk_words).unwrap_or(MAX_SHARES);
    let n = workers.count(rows.work).min(MAX_SHARES).min(fit).max(1);
    let by_channel = rows.channels.filter(|c| {
        c.count.checked_mul(c.elem) == Some(rows.bytes)
            && c.beats_rows(rows.count, n)
            && output.len() <= 4 * spare.len()
    });
    let n = if by_channel.is_some() {
        n
    } else {
        n.min(rows.count).max(1)
    };
    let mut shares: heapless::Vec<Share<'_>, MAX_SHARES> = heapless::Vec::new();
    let (mut out, mut rest, mut own) = (&mut *output, &mut *spare, Some(scratch));
    for i in 0..n {
        let (r, cols, len) = match &by_channel {
            Some(c) => {
                let cols = c.bound(i, n)..c.bound(i + 1, n);
                let len = rows.count.checked_mul(cols.len() * c.elem);
                (0..rows.count, Some(cols), len.ok_or(NnError::Shape)?)
            }
            None => {
                let r = rows.count * i / n..rows.count * (i + 1) / n;
                let len = r.len().checked_mul(rows.bytes).ok_or(NnError::Shape)?;
                (r, None, len)
            }
        };
        let (o, tail) = core::mem::take(&mut out)
            .split_at_mut_checked(len)
            .ok_or(NnError::BufferSize)?;
        out = tail;
        let s = match own.take() {
            Some(s) => s,
            None => {
                let (s, tail) = core::mem::take(&mut rest)
                    .split_at_mut_checked(chunk_words)
                    .ok_or(NnError::ScratchTooSmall)?;
                rest = tail;
                s
            }
        };
        let _ = shares.push(Share {
            rows: r,
            cols,
            out: o,
            scratch: s,
        });
    }
    workers.run(&mut shares, job)?;
    drop(shares);
    match by_channel {
        Some(c) => interleave_channels(&c, n, rows.bytes, output, spare),
        None => Ok(()),
    }
}

/// Turns `output`, which holds each channel share's values one after the
/// other, into whole rows of `row_bytes`, by way of `spare`.
fn interleave_channels(
    c: &Channels,
    n: usize,
    row_bytes: usize,
    output: &mut [u8],
    spare: &mut [i32],
) -> Result<(), NnError> {
    let copy: &mut [u8] = bytemuck::cast_slice_mut(spare);
    let copy = copy
        .get_mut(..output.len())
        .ok_or(NnError::ScratchTooSmall)?;
    copy.copy_from_slice(output);
    let mut from = 0;
    for i in 0..n {
        let cols = c.bound(i, n) * c.elem..c.bound(i + 1, n) * c.elem;
        for row in output.chunks_exact_mut(row_bytes) {
            let src = copy.get(from..from + cols.len());
            let (Some(dst), Some(src)) = (row.get_mut(cols.clone()), src) else {
                return Err(NnError::BufferSize);
            };
            dst.copy_from_slice(src);
            from += cols.len();
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec;

    #[test]
    fn shares_cover_every_row_once_in_order() {
        struct Four;
        impl Workers for Four {
            fn count(&self, _: u64) -> usize {
                4
            }
            fn run(&self, shares: &mut [Share<'_>], job: &Job<'_>) -> Result<(), NnError> {
                assert_eq!(shares.len(), 4);
                shares.iter_mut().try_for_each(job)
            }
        }
        let (mut out, mut own, mut spare) = (vec![0u8; 10 * 3], vec![0; 5], vec![0; 15]);
        let job = |s: &mut Share<'_>| {
            assert!(s.scratch.len() >= 5);
            for (i, row) in s.rows.clone().zip(s.out.chunks_exact_mut(3)) {
                row.fill(i as u8 + 1);
            }
            Ok(())
        };
        run_shares(
            &Four,
            Rows {
                count: 10,
                bytes: 3,
                work: 30,
                channels: None,
            },
            &mut out,
            &mut own,
            &mut spare,
            5,
            &job,
        )
        .unwrap();
        let want: vec::Vec<u8> = (1..=10u8).flat_map(|i| [i; 3]).collect();
        assert_eq!(out, want);
    }

    #[test]
    fn shares_are_limited_by_rows_and_spare_scratch() {
        struct Many;
        impl Workers for Many {
            fn count(&self, _: u64) -> usize {
                64
            }
            fn run(&self, shares: &mut [Share<'_>], _: &Job<'_>) -> Result<(), NnError> {
                match shares.len() {
                    2 => Ok(()),
                    _ => Err(NnError::Shape),
                }
            }
        }
        let (mut out, mut own, mut spare) = (vec![0u8; 6], vec![0; 4], vec![0; 7]);
        // 6 rows, but room in `spare` for one more share of 4 words: 2 shares.
        let r = run_shares(
            &Many,
            Rows {
                count: 6,
                bytes: 1,
                work: 6,
                channels: None,
            },
            &mut out,
            &mut own,
            &mut spare,
            4,
            &|_| Ok(()),
        );
        assert_eq!(r, Ok(()));
        let (mut one, mut none) = (vec![0u8; 1], vec![0; 0]);
        // One row: one share, whatever the workers and the spare scratch.
        let r = run_shares(
            &Many,
            Rows {
                count: 1,
                bytes: 1,
                work: 1,
                channels: None,
            },
            &mut one,
            &mut own,
            &mut none,
            4,
            &|_| Ok(()),
        );
        assert_eq!(r, Err(NnError::Shape));
    }

    struct Two;
    impl Workers for Two {
        fn count(&self, _: u64) -> usize {
            2
        }
        fn run(&self, shares: &mut [Share<'_>], job: &Job<'_>) -> Result<(), NnError> {
            shares.iter_mut().try_for_each(job)
        }
    }

    #[test]
    fn channel_shares_fill_every_value_of_every_row() {
        // 3 rows of 40 two-byte channels: value (row, channel, byte).
        let value = |r: usize, c: usize, b: usize| (r * 100 + c * 2 + b) as u8;
        let channels = Channels {
            count: 40,
            elem: 2,
            block: 4,
        };
        let (mut out, mut own, mut spare) = (vec![0u8; 3 * 80], vec![0; 4], vec![0; 64]);
        let job = |s: &mut Share<'_>| {
            let cols = s.cols.clone().expect("a channel share");
            assert_eq!(s.rows, 0..3);
            assert_eq!(s.out.len(), 3 * cols.len() * 2);
            let mut vals = s.rows.clone().flat_map(|r| {
                cols.clone()
                    .flat_map(move |c| (0..2).map(move |b| value(r, c, b)))
            });
            s.out.iter_mut().for_each(|o| *o = vals.next().unwrap());
            Ok(())
        };
        let rows = Rows {
            count: 3,
            bytes: 80,
            work: 1 << 20,
            channels: Some(channels),
        };
        run_shares(&Two, rows, &mut out, &mut own, &mut spare, 4, &job).unwrap();
        let want: vec::Vec<u8> = (0..3)
            .flat_map(|r| (0..40).flat_map(move |c| (0..2).map(move |b| value(r, c, b))))
            .collect();
        assert_eq!(out, want);
    }

    #[test]
    fn few_rows_of_many_weights_are_cut_by_channel() {
        let c = |count, block| Channels {
            count,
            elem: 1,
            block,
        };
        // A 3x3 convolution of 512 channels on 5x5 pixels, 6 per block:
        // by rows each worker streams the weights 3 times, by channel 5
        // times half of them.
        assert!(c(512, 6).beats_rows(25, 2));
        // 56x56 pixels: rows.
        assert!(!c(64, 32).beats_rows(3136, 2));
        // A 25-token linear layer, one block: half the weights each.
        assert!(c(1024, 32).beats_rows(25, 2));
        // Too few channels for two cuts of CHANNEL_STEP.
        assert!(!c(31, 32).beats_rows(25, 2));
        assert!(!c(512, 6).beats_rows(25, 1));
    }

    #[test]
    fn channel_cuts_are_whole_steps_and_cover_all() {
        for count in [32, 33, 40, 100, 512] {
            let c = Channels {
                count,
                elem: 1,
                block: 1,
            };
            for n in 2..=count / CHANNEL_STEP {
                assert_eq!(c.bound(0, n), 0);
                assert_eq!(c.bound(n, n), count);
                for i in 0..n {
                    assert!(
                        c.bound(i, n) < c.bound(i + 1, n),
                        "{count} / {n}: share {i}"
                    );
                    assert!(c.bound(i, n).is_multiple_of(CHANNEL_STEP));
                }
            }
        }
    }
}
