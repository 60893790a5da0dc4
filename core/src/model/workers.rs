//! Splitting one operator's output rows across workers.
//!
//! The core stays single-threaded: it cuts an operator's output (and gives
//! each part its own working memory) into [`Share`]s, and a [`Workers`]
//! implementation runs the same job on each. The host's runs them on
//! threads; [`Sequential`] runs them in turn. Every share computes whole
//! output rows with integer arithmetic, so the result is bit-identical
//! however the rows are cut.

use crate::nn::NnError;
use core::ops::Range;

/// Most shares one operator is cut into.
pub const MAX_SHARES: usize = 16;

/// One worker's part of an operator: output rows `rows` (pixels for a
/// convolution, image rows for a transposed one, tokens for a linear
/// layer), written into `out`, with its own working memory.
#[derive(Debug)]
pub struct Share<'s> {
    /// The output rows this share computes.
    pub rows: Range<usize>,
    /// Their bytes of the output tensor.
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

/// An operator's output as rows: how many, bytes per row, and the work of
/// the whole operator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Rows {
    pub(crate) count: usize,
    pub(crate) bytes: usize,
    pub(crate) work: u64,
}

/// Cuts the `rows` of `output` into at most `workers.count()` shares of
/// near-equal size: share 0 takes `scratch`, the others `spare` in chunks of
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
    let Rows {
        count: rows,
        bytes: row_bytes,
        work,
    } = rows;
    let fit = 1 + spare.len().checked_div(chunk_words).unwrap_or(MAX_SHARES);
    let n = workers
        .count(work)
        .min(MAX_SHARES)
        .min(rows)
        .min(fit)
        .max(1);
    let mut shares: heapless::Vec<Share<'_>, MAX_SHARES> = heapless::Vec::new();
    let (mut out, mut spare, mut own) = (output, spare, Some(scratch));
    for i in 0..n {
        let r = rows * i / n..rows * (i + 1) / n;
        let len = r.len().checked_mul(row_bytes).ok_or(NnError::Shape)?;
        let (o, rest) = core::mem::take(&mut out)
            .split_at_mut_checked(len)
            .ok_or(NnError::BufferSize)?;
        out = rest;
        let s = match own.take() {
            Some(s) => s,
            None => {
                let (s, rest) = core::mem::take(&mut spare)
                    .split_at_mut_checked(chunk_words)
                    .ok_or(NnError::ScratchTooSmall)?;
                spare = rest;
                s
            }
        };
        let _ = shares.push(Share {
            rows: r,
            out: o,
            scratch: s,
        });
    }
    workers.run(&mut shares, job)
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
            },
            &mut one,
            &mut own,
            &mut none,
            4,
            &|_| Ok(()),
        );
        assert_eq!(r, Err(NnError::Shape));
    }
}
