//! Writing a blob (host side, `alloc`): collect tensors, operators and data,
//! plan the arena, serialize, checksum.

use super::bind::scratch_words;
use super::format::*;
use super::load::{CRC32, align_up};
use crate::nn::window::Dims;
use crate::quant::QParams;
use alloc::string::String;
use alloc::vec::Vec;

/// Why a blob could not be written.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum WriteError {
    /// More tensors or ops than the format holds.
    Capacity(&'static str),
    /// A tensor has a zero dimension or is too large.
    Shape(TensorId),
    /// The arena or data would exceed 4 GiB.
    TooLarge,
    /// postcard failed (should not happen).
    Encode,
}

/// Collects a graph and writes it as a `.vrbq` blob.
#[derive(Clone, Debug, Default)]
pub struct GraphBuilder {
    name: String,
    tensors: Vec<TensorDesc>,
    ops: Vec<Op>,
    data: Vec<u8>,
}

impl GraphBuilder {
    /// A new graph named `name`.
    pub fn new(name: &str) -> Self {
        Self {
            name: name.into(),
            ..Default::default()
        }
    }

    /// Append a data section (aligned) and return where it is.
    pub fn section(&mut self, bytes: &[u8]) -> Section {
        let offset = align_up(self.data.len(), SECTION_ALIGN);
        self.data.resize(offset, 0);
        self.data.extend_from_slice(bytes);
        Section {
            offset: offset as u32,
            len: bytes.len() as u32,
        }
    }

    /// Append an int8 data section.
    pub fn section_i8(&mut self, values: &[i8]) -> Section {
        self.section(bytemuck::cast_slice(values))
    }

    /// A new arena tensor (its offset is set by the planner).
    pub fn tensor(&mut self, dims: Dims, dtype: DType, q: QParams) -> TensorId {
        self.tensors.push(TensorDesc {
            dims,
            dtype,
            scale: q.scale,
            zero_point: q.zero_point,
            place: Place::Arena(0),
        });
        (self.tensors.len() - 1) as TensorId
    }

    /// A constant int8 tensor stored in the data.
    pub fn constant(&mut self, dims: Dims, q: QParams, values: &[i8]) -> TensorId {
        let s = self.section_i8(values);
        self.tensors.push(TensorDesc {
            dims,
            dtype: DType::I8,
            scale: q.scale,
            zero_point: q.zero_point,
            place: Place::Const(s),
        });
        (self.tensors.len() - 1) as TensorId
    }

    /// Description of a tensor added earlier.
    pub fn desc(&self, id: TensorId) -> &TensorDesc {
        &self.tensors[id as usize]
    }

    /// Append an operator (executed in the order pushed).
    pub fn push(&mut self, op: Op) {
        self.ops.push(op);
    }

    /// Plan the arena and serialize.
    pub fn finish(
        mut self,
        input: InputSpec,
        contacts: TensorId,
        waypoints: TensorId,
    ) -> Result<Vec<u8>, WriteError> {
        let arena_bytes = self.plan(input.tensor, &[contacts, waypoints])?;
        let graph = Graph {
            name: &self.name,
            arena_bytes: u32::try_from(arena_bytes).map_err(|_| WriteError::TooLarge)?,
            input,
            tensors: heapless::Vec::from_slice(&self.tensors)
                .map_err(|_| WriteError::Capacity("tensors"))?,
            ops: heapless::Vec::from_slice(&self.ops).map_err(|_| WriteError::Capacity("ops"))?,
            contacts,
            waypoints,
        };
        encode_blob(&graph, &self.data)
    }

    /// Greedy by-size placement of every arena tensor and working buffer with
    /// its lifetime (TFLite Micro's approach); returns the arena size.
    fn plan(&mut self, input: TensorId, outputs: &[TensorId]) -> Result<usize, WriteError> {
        // Time 0 writes the input; op i runs at time i + 1.
        let end = self.ops.len();
        let n = self.tensors.len();
        let mut first = alloc::vec![usize::MAX; n];
        let mut last = alloc::vec![0usize; n];
        if (input as usize) < n {
            first[input as usize] = 0;
        }
        for (i, op) in self.ops.iter().enumerate() {
            let t = i + 1;
            let o = op.output() as usize;
            if o < n {
                first[o] = first[o].min(t);
                last[o] = last[o].max(t);
            }
            let (ins, k) = op.inputs();
            for &x in &ins[..k] {
                if (x as usize) < n {
                    last[x as usize] = last[x as usize].max(t);
                }
            }
        }
        for &o in outputs {
            if (o as usize) < n {
                last[o as usize] = end + 1;
            }
        }
        // Items: (size, first, last, what): what < n is a tensor, else op scratch.
        let mut items = Vec::new();
        for (id, t) in self.tensors.iter().enumerate() {
            if matches!(t.place, Place::Arena(_)) && first[id] != usize::MAX {
                items.push((
                    t.bytes().ok_or(WriteError::Shape(id as TensorId))?,
                    first[id],
                    last[id],
                    id,
                ));
            }
        }
        for (i, op) in self.ops.iter().enumerate() {
            let w = scratch_words(op, &self.tensors);
            if w > 0 {
                items.push((w * 4, i + 1, i + 1, n + i));
            }
        }
        items.sort_by(|a, b| b.0.cmp(&a.0).then(a.3.cmp(&b.3)));
        let mut placed: Vec<(usize, usize, usize, usize)> = Vec::new(); // (offset, size, first, last)
        let mut arena = 0usize;
        for &(size, f, l, what) in &items {
            let mut busy: Vec<(usize, usize)> = placed
                .iter()
                .filter(|p| p.2 <= l && f <= p.3)
                .map(|p| (p.0, p.0 + p.1))
                .collect();
            busy.sort();
            let mut offset = 0;
            for (s, e) in busy {
                if offset + size <= s {
                    break;
                }
                offset = offset.max(align_up(e, ARENA_ALIGN));
            }
            placed.push((offset, size, f, l));
            arena = arena.max(offset + size);
            let off = u32::try_from(offset).map_err(|_| WriteError::TooLarge)?;
            if what < n {
                self.tensors[what].place = Place::Arena(off);
            } else if let Some(s) = self.ops[what - n].scratch_mut() {
                *s = off;
            }
        }
        Ok(align_up(arena, ARENA_ALIGN))
    }
}

/// Serialize a graph and its data area into a blob (header, CRC, alignment).
pub fn encode_blob(graph: &Graph, data: &[u8]) -> Result<Vec<u8>, WriteError> {
    let graph_bytes = postcard::to_allocvec(graph).map_err(|_| WriteError::Encode)?;
    let mut body = graph_bytes.clone();
    body.resize(
        align_up(BODY_OFFSET + body.len(), SECTION_ALIGN) - BODY_OFFSET,
        0,
    );
    body.extend_from_slice(data);
    let header = Header {
        version: FORMAT_VERSION,
        body_len: u32::try_from(body.len()).map_err(|_| WriteError::TooLarge)?,
        body_crc: CRC32.checksum(&body),
        graph_len: graph_bytes.len() as u32,
    };
    let mut out = Vec::with_capacity(BODY_OFFSET + body.len());
    out.extend_from_slice(&MAGIC);
    let mut slot = [0u8; HEADER_SLOT];
    postcard::to_slice(&header, &mut slot).map_err(|_| WriteError::Encode)?;
    out.extend_from_slice(&slot);
    out.extend_from_slice(&body);
    Ok(out)
}

/// Split a blob into its graph and data area without validating the graph
/// (for tools that inspect or rewrite blobs).
pub fn decode_parts(blob: &[u8]) -> Option<(Graph<'_>, &[u8])> {
    let head = blob.get(MAGIC.len()..BODY_OFFSET)?;
    let (header, _) = postcard::take_from_bytes::<Header>(head).ok()?;
    let body = blob.get(BODY_OFFSET..BODY_OFFSET + header.body_len as usize)?;
    let graph = postcard::from_bytes(body.get(..header.graph_len as usize)?).ok()?;
    let data_start = align_up(BODY_OFFSET + header.graph_len as usize, SECTION_ALIGN);
    Some((graph, blob.get(data_start..BODY_OFFSET + body.len())?))
}
