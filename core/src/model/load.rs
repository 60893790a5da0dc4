//! Loading a blob: every check happens here, once.
//!
//! After [`Model::load`] succeeds, running the model cannot index out of
//! bounds: every tensor lies inside the arena or the data, every section has
//! the length its operator needs, outputs do not alias inputs or working
//! memory, and every kernel's own shape check has passed.

use super::bind::{Binder, Fault};
use super::format::{
    BODY_OFFSET, DType, FORMAT_VERSION, Graph, HEADER_SLOT, Header, INPUT_LUT_BYTES, MAGIC, Place,
    SECTION_ALIGN, TensorDesc, TensorId,
};
use crate::nn::window::Dims;

/// CRC used by the blob (and the wire protocol): CRC-32/ISO-HDLC, as zlib.
pub const CRC32: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// Why a blob was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LoadError {
    /// Shorter than its header says (or than a header).
    Truncated,
    /// Does not start with `VRBQ`.
    BadMagic,
    /// Written by a format version this code does not read.
    UnsupportedVersion(u16),
    /// The header does not decode.
    BadHeader,
    /// The body's CRC-32 does not match the header.
    CrcMismatch {
        /// From the header.
        expected: u32,
        /// Of the bytes present.
        actual: u32,
    },
    /// The graph does not decode (or exceeds a capacity).
    BadGraph,
    /// A tensor is malformed.
    Tensor {
        /// Index in the tensor table.
        index: u16,
        /// What is wrong.
        fault: Fault,
    },
    /// An operator is malformed.
    Op {
        /// Index in execution order.
        index: u16,
        /// What is wrong.
        fault: Fault,
    },
    /// The input specification is malformed.
    Input(Fault),
    /// An output tensor is missing or of the wrong type or shape.
    Output(Fault),
    /// One run would take more than [`MAX_MACS`] multiply-accumulates.
    TooMuchWork {
        /// The blob's count (saturated).
        macs: u64,
    },
}

/// Most multiply-accumulates a blob may ask of one run: 16 G, about 14
/// times the `paper` network (1.17 G), so a crafted blob cannot make a
/// controller (or a host) compute for hours; a real network is far below it.
pub const MAX_MACS: u64 = 16_000_000_000;

/// A validated model borrowing its blob.
#[derive(Clone, Debug)]
pub struct Model<'a> {
    pub(crate) graph: Graph<'a>,
    pub(crate) data: &'a [u8],
}

/// Round `n` up to a multiple of `a` (a power of two).
pub const fn align_up(n: usize, a: usize) -> usize {
    (n + a - 1) & !(a - 1)
}

impl<'a> Model<'a> {
    /// A slot with no model, for [`Model::load_into`] (a `static` on a
    /// controller: the graph's tables then never sit on the stack).
    pub const fn empty() -> Self {
        Model {
            graph: Graph::empty(),
            data: &[],
        }
    }

    /// Parse and validate a blob.
    pub fn load(blob: &'a [u8]) -> Result<Model<'a>, LoadError> {
        let mut model = Model::empty();
        model.load_into(blob)?;
        Ok(model)
    }

    /// [`Model::load`] in place: the graph is decoded straight into this
    /// slot. On `Err` the slot is left empty (and refuses to run: see
    /// [`Model::is_loaded`]).
    pub fn load_into(&mut self, blob: &'a [u8]) -> Result<(), LoadError> {
        self.clear();
        let r = self.fill(blob);
        if r.is_err() {
            self.clear();
        }
        r
    }

    fn clear(&mut self) {
        self.graph.clear();
        self.data = &[];
    }

    /// Whether a blob is loaded (an empty slot has no operators).
    pub fn is_loaded(&self) -> bool {
        !self.graph.ops.is_empty()
    }

    fn fill(&mut self, blob: &'a [u8]) -> Result<(), LoadError> {
        let rest = blob.strip_prefix(&MAGIC[..]).ok_or(if blob.len() < 4 {
            LoadError::Truncated
        } else {
            LoadError::BadMagic
        })?;
        // Peek the version first so a newer blob says so rather than "bad header".
        let (version, _) =
            postcard::take_from_bytes::<u16>(rest).map_err(|_| LoadError::Truncated)?;
        if version != FORMAT_VERSION {
            return Err(LoadError::UnsupportedVersion(version));
        }
        let head = rest.get(..HEADER_SLOT).ok_or(LoadError::Truncated)?;
        let (header, pad) =
            postcard::take_from_bytes::<Header>(head).map_err(|_| LoadError::BadHeader)?;
        // The slot's padding is outside the CRC: insist it is zero so no byte goes unchecked.
        if pad.iter().any(|&b| b != 0) {
            return Err(LoadError::BadHeader);
        }
        let body_start = BODY_OFFSET;
        let body = blob
            .get(
                body_start
                    ..body_start
                        .checked_add(header.body_len as usize)
                        .ok_or(LoadError::BadHeader)?,
            )
            .ok_or(LoadError::Truncated)?;
        let actual = CRC32.checksum(body);
        if actual != header.body_crc {
            return Err(LoadError::CrcMismatch {
                expected: header.body_crc,
                actual,
            });
        }
        let graph_bytes = body
            .get(..header.graph_len as usize)
            .ok_or(LoadError::BadGraph)?;
        self.graph
            .decode_into(graph_bytes)
            .map_err(|_| LoadError::BadGraph)?;
        let data_start = align_up(body_start + header.graph_len as usize, SECTION_ALIGN);
        self.data = blob
            .get(data_start..body_start + body.len())
            .ok_or(LoadError::BadGraph)?;
        // First: cheap, and it bounds what the checks below walk over.
        let macs = self.macs();
        if macs > MAX_MACS {
            return Err(LoadError::TooMuchWork { macs });
        }
        self.validate()
    }

    pub(super) fn binder(&self) -> Binder<'_, 'a> {
        Binder {
            tensors: &self.graph.tensors,
            data: self.data,
            arena: self.graph.arena_bytes as usize,
        }
    }

    fn validate(&self) -> Result<(), LoadError> {
        let b = self.binder();
        for (i, t) in self.graph.tensors.iter().enumerate() {
            let index = i as u16;
            let bad = |fault| LoadError::Tensor { index, fault };
            if !(t.scale.is_finite() && t.scale > 0.0) {
                return Err(bad(Fault::Quant));
            }
            b.loc(index).map_err(bad)?;
            if t.dtype == DType::I32 && matches!(t.place, Place::Const(_)) {
                return Err(bad(Fault::DType));
            }
        }
        for (i, op) in self.graph.ops.iter().enumerate() {
            b.bind(op).map_err(|fault| LoadError::Op {
                index: i as u16,
                fault,
            })?;
        }
        let input = self
            .tensor(self.graph.input.tensor)
            .map_err(LoadError::Input)?;
        if input.dtype != DType::I8 || input.dims.c != 3 || !matches!(input.place, Place::Arena(_))
        {
            return Err(LoadError::Input(Fault::Shape));
        }
        if b.section(self.graph.input.lut)
            .map_err(LoadError::Input)?
            .len()
            != INPUT_LUT_BYTES
        {
            return Err(LoadError::Input(Fault::SectionLength));
        }
        let contacts = self
            .tensor(self.graph.contacts)
            .map_err(LoadError::Output)?;
        let waypoints = self
            .tensor(self.graph.waypoints)
            .map_err(LoadError::Output)?;
        for t in [contacts, waypoints] {
            if t.dtype != DType::I32 || !matches!(t.place, Place::Arena(_)) {
                return Err(LoadError::Output(Fault::DType));
            }
        }
        // Contacts: `[1, K, 2]` from a soft-argmax, or `[1, 1, 2K]` regressed
        // by a linear layer (the released VRB network); read as K pairs.
        let (cd, max_k) = (contacts.dims, super::MAX_CONTACTS);
        let contacts_ok = cd.h == 1
            && ((cd.c == 2 && cd.w as usize <= max_k)
                || (cd.w == 1 && cd.c % 2 == 0 && cd.c as usize / 2 <= max_k));
        let shape_ok = contacts_ok
            && waypoints.dims.pixels() == 1
            && waypoints.dims.c % 2 == 0
            && (waypoints.dims.c as usize / 2) <= super::MAX_WAYPOINTS;
        if !shape_ok {
            return Err(LoadError::Output(Fault::Shape));
        }
        Ok(())
    }

    fn tensor(&self, id: TensorId) -> Result<&TensorDesc, Fault> {
        self.graph
            .tensors
            .get(id as usize)
            .ok_or(Fault::UnknownTensor(id))
    }

    /// The graph (read-only).
    pub fn graph(&self) -> &Graph<'a> {
        &self.graph
    }

    /// Arena bytes a run needs.
    pub fn arena_bytes(&self) -> usize {
        self.graph.arena_bytes as usize
    }

    /// Input image size `(width, height)` in pixels.
    pub fn input_size(&self) -> (usize, usize) {
        let d = self.input_dims();
        (d.w as usize, d.h as usize)
    }

    /// Input dimensions.
    pub fn input_dims(&self) -> Dims {
        // An empty slot has no input tensor: no pixels.
        self.graph
            .tensors
            .get(self.graph.input.tensor as usize)
            .map_or(Dims::new(0, 0, 0), |t| t.dims)
    }

    /// Bytes of weights, parameters and tables.
    pub fn data_bytes(&self) -> usize {
        self.data.len()
    }

    /// Multiply-accumulates of one run.
    pub fn macs(&self) -> u64 {
        self.graph
            .ops
            .iter()
            .map(|op| op.macs(&self.graph.tensors))
            .fold(0u64, u64::saturating_add)
    }
}
