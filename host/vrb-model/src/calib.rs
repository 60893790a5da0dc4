//! Activation ranges recorded while the f32 network runs on calibration images.

use burn::tensor::Tensor;
use std::collections::BTreeMap;

/// Min and max seen at each named point of the network.
#[derive(Clone, Debug, Default)]
pub struct Ranges {
    map: BTreeMap<String, (f32, f32)>,
}

impl Ranges {
    /// Widen the range of `name` to include every value of `t`.
    pub fn record<const D: usize>(&mut self, name: &str, t: &Tensor<D>) {
        let lo: f32 = t.clone().min().into_scalar();
        let hi: f32 = t.clone().max().into_scalar();
        let e = self
            .map
            .entry(name.to_string())
            .or_insert((f32::INFINITY, f32::NEG_INFINITY));
        e.0 = e.0.min(lo);
        e.1 = e.1.max(hi);
    }

    /// The range of `name`, if it was recorded.
    pub fn get(&self, name: &str) -> Option<(f32, f32)> {
        self.map.get(name).copied()
    }

    /// Number of recorded points.
    pub fn len(&self) -> usize {
        self.map.len()
    }

    /// Whether nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }
}

/// An optional recorder threaded through the forward pass.
pub type Tap<'a> = Option<&'a mut Ranges>;

/// Record `t` under `name` when tapping.
pub fn tap<const D: usize>(r: &mut Tap, name: &str, t: &Tensor<D>) {
    if let Some(r) = r.as_deref_mut() {
        r.record(name, t);
    }
}
