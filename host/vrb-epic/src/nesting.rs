//! How deep a pickle's containers nest, found by walking its opcodes without
//! building anything: serde-pickle converts and drops its values
//! recursively, so a few kilobytes of nested tuples overflow the stack (a
//! crash, not an error). [`crate::detections::parse_pickle`] refuses such
//! files before handing them over.
//!
//! The walk keeps a depth per stack item: exact, except that fetching a
//! memoised *container* (which may have grown since it was memoised) falls
//! back to the number of containers built, a bound on any depth.

use std::collections::HashMap;

/// The opcodes that matter here, a line per role; the others are skipped
/// by their argument.
#[rustfmt::skip]
mod op {
    // The stack and its marks.
    pub const MARK: u8 = b'('; pub const STOP: u8 = b'.'; pub const POP: u8 = b'0'; pub const POP_MARK: u8 = b'1'; pub const DUP: u8 = b'2';
    // Empty containers.
    pub const EMPTY_LIST: u8 = b']'; pub const EMPTY_DICT: u8 = b'}'; pub const EMPTY_TUPLE: u8 = b')'; pub const EMPTY_SET: u8 = 0x8f;
    // Containers built from the items above a mark, or from the top one to three.
    pub const LIST: u8 = b'l'; pub const TUPLE: u8 = b't'; pub const DICT: u8 = b'd'; pub const FROZENSET: u8 = 0x91;
    pub const TUPLE1: u8 = 0x85; pub const TUPLE2: u8 = 0x86; pub const TUPLE3: u8 = 0x87;
    // Items added to the container below them.
    pub const APPEND: u8 = b'a'; pub const APPENDS: u8 = b'e'; pub const SETITEM: u8 = b's'; pub const SETITEMS: u8 = b'u'; pub const ADDITEMS: u8 = 0x90;
    // The memo.
    pub const PUT: u8 = b'p'; pub const BINPUT: u8 = b'q'; pub const LONG_BINPUT: u8 = b'r'; pub const MEMOIZE: u8 = 0x94;
    pub const GET: u8 = b'g'; pub const BINGET: u8 = b'h'; pub const LONG_BINGET: u8 = b'j';
}

/// The depth of the deepest container (a flat list of bytes is 1), or a
/// bound on it. The walk ends at STOP, at an opcode it does not know or at a
/// truncated argument: serde-pickle reports those itself.
pub fn max_depth(bytes: &[u8]) -> usize {
    let mut w = Walk::default();
    let mut at = 0;
    while let Some(&code) = bytes.get(at) {
        if code == op::STOP {
            break;
        }
        let Some((arg, next)) = argument(bytes, at + 1, code) else {
            break;
        };
        w.step(code, arg);
        at = next;
    }
    if w.fetched_container {
        w.deepest.max(w.containers)
    } else {
        w.deepest
    }
}

#[derive(Default)]
struct Walk {
    stack: Vec<usize>,
    marks: Vec<usize>,
    memo: HashMap<u64, usize>,
    deepest: usize,
    containers: usize,
    fetched_container: bool,
}

impl Walk {
    fn step(&mut self, code: u8, arg: Arg) {
        use op::*;
        match code {
            MARK => self.marks.push(self.stack.len()),
            POP => drop(self.stack.pop()),
            POP_MARK => drop(self.pop_to_mark()),
            DUP => self.push(self.stack.last().copied().unwrap_or(0)),
            EMPTY_LIST | EMPTY_DICT | EMPTY_TUPLE | EMPTY_SET => self.build(1),
            LIST | TUPLE | DICT | FROZENSET => {
                let inner = self.pop_to_mark();
                self.build(inner + 1);
            }
            TUPLE1 | TUPLE2 | TUPLE3 => {
                let inner = (0..(code - TUPLE1 + 1)).map(|_| self.pop()).max();
                self.build(inner.unwrap_or(0) + 1);
            }
            APPEND => {
                let inner = self.pop();
                self.grow(inner);
            }
            SETITEM => {
                let inner = self.pop().max(self.pop());
                self.grow(inner);
            }
            APPENDS | SETITEMS | ADDITEMS => {
                let inner = self.pop_to_mark();
                self.grow(inner);
            }
            PUT | BINPUT | LONG_BINPUT | MEMOIZE => {
                let key = if code == MEMOIZE {
                    self.memo.len() as u64
                } else {
                    arg.index
                };
                self.memo
                    .insert(key, self.stack.last().copied().unwrap_or(0));
            }
            GET | BINGET | LONG_BINGET => {
                let d = self.memo.get(&arg.index).copied().unwrap_or(0);
                self.fetched_container |= d > 0;
                self.push(d);
            }
            // Everything else: pops what it pops and leaves one object that
            // is not a container the walk built (a scalar, a global, an
            // object from REDUCE/BUILD); depth 0 undercounts nothing, since
            // serde-pickle turns those into scalars or errors.
            _ => self.push(0),
        }
    }

    fn push(&mut self, d: usize) {
        self.stack.push(d);
    }

    fn pop(&mut self) -> usize {
        self.stack.pop().unwrap_or(0)
    }

    /// Pops everything above the last mark; the deepest of it.
    fn pop_to_mark(&mut self) -> usize {
        let from = self.marks.pop().unwrap_or(0).min(self.stack.len());
        self.stack.drain(from..).max().unwrap_or(0)
    }

    fn build(&mut self, d: usize) {
        self.containers += 1;
        self.deepest = self.deepest.max(d);
        self.push(d);
    }

    /// The container on top takes items as deep as `inner`.
    fn grow(&mut self, inner: usize) {
        if let Some(top) = self.stack.last_mut() {
            *top = (*top).max(inner + 1);
            self.deepest = self.deepest.max(*top);
        }
    }
}

/// An opcode's argument as far as the walk needs it: a memo index.
#[derive(Default, Clone, Copy)]
struct Arg {
    index: u64,
}

/// Reads the argument of `code` starting at `at`: (argument, next opcode's
/// offset), or None when the opcode is unknown or the argument truncated.
fn argument(bytes: &[u8], at: usize, code: u8) -> Option<(Arg, usize)> {
    let fixed = |n: usize| -> Option<(Arg, usize)> {
        let b = bytes.get(at..at + n)?;
        let mut le = [0u8; 8];
        le[..n.min(8)].copy_from_slice(&b[..n.min(8)]);
        Some((
            Arg {
                index: u64::from_le_bytes(le),
            },
            at + n,
        ))
    };
    let sized = |len_bytes: usize| -> Option<(Arg, usize)> {
        let (len, start) = fixed(len_bytes)?;
        let end = start.checked_add(usize::try_from(len.index).ok()?)?;
        (end <= bytes.len()).then_some((Arg::default(), end))
    };
    let lines = |n: usize| -> Option<(Arg, usize)> {
        let mut end = at;
        let mut first = None;
        for _ in 0..n {
            let nl = bytes.get(end..)?.iter().position(|&b| b == b'\n')?;
            first.get_or_insert(&bytes[end..end + nl]);
            end += nl + 1;
        }
        let index = std::str::from_utf8(first?)
            .ok()
            .and_then(|s| s.trim().parse().ok());
        Some((
            Arg {
                index: index.unwrap_or(u64::MAX),
            },
            end,
        ))
    };
    match code {
        // No argument.
        b'(' | b'0' | b'1' | b'2' | b'N' | 0x88 | 0x89 | b']' | b'}' | b')' | 0x8f | b'a'
        | b'e' | b'l' | b't' | 0x85 | 0x86 | 0x87 | b'd' | b's' | b'u' | 0x90 | 0x91 | b'b'
        | b'R' | 0x81 | 0x92 | 0x93 | 0x94 | b'Q' | b'o' | 0x97 | 0x98 => {
            Some((Arg::default(), at))
        }
        b'K' | b'h' | b'q' | 0x80 | 0x82 => fixed(1),
        b'M' | 0x83 => fixed(2),
        b'J' | b'j' | b'r' | 0x84 => fixed(4),
        b'G' | 0x95 => fixed(8),
        0x8a | b'U' | b'C' | 0x8c => sized(1),
        b'T' | b'B' | b'X' | 0x8b => sized(4),
        0x8e | 0x8d | 0x96 => sized(8),
        b'I' | b'L' | b'F' | b'S' | b'V' | b'P' | b'g' | b'p' => lines(1),
        b'c' | b'i' => lines(2),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_pickle::{SerOptions, Value};

    fn pickled(v: &Value) -> Vec<u8> {
        serde_pickle::value_to_vec(v, SerOptions::new()).unwrap()
    }

    #[test]
    fn a_list_of_bytes_is_one_deep() {
        let v = Value::List((0..3000).map(|i| Value::Bytes(vec![i as u8; 40])).collect());
        assert_eq!(max_depth(&pickled(&v)), 1);
    }

    #[test]
    fn nested_values_count_every_level() {
        let mut v = Value::Bytes(vec![1, 2]);
        for i in 0..50 {
            v = if i % 2 == 0 {
                Value::List(vec![v])
            } else {
                Value::Tuple(vec![v, Value::I64(3)])
            };
        }
        assert_eq!(max_depth(&pickled(&v)), 50);
    }

    #[test]
    fn one_byte_per_level_is_seen() {
        // PROTO 2, EMPTY_LIST, then 5000 TUPLE1: the fuzzer's stack-overflow input.
        let mut b = vec![0x80, 2, b']'];
        b.extend(std::iter::repeat_n(0x85u8, 5000));
        b.push(b'.');
        assert_eq!(max_depth(&b), 5001);
    }

    #[test]
    fn a_memoised_container_fetched_again_falls_back_to_the_count() {
        // L = []; memo 0; L2 = [L]; then GET 0 appended to L2 again.
        let b = [
            0x80, 2, b']', b'q', 0, b']', b'h', 0, b'a', b'h', 0, b'a', b'.',
        ];
        assert!(max_depth(&b) >= 2);
    }
}
