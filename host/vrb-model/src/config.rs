//! The two network configurations: `paper` (the VRB architecture) and `tiny`
//! (the same structure scaled to fit a microcontroller).

/// Sizes of every part of the affordance network.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[allow(missing_docs)]
pub struct NetConfig {
    /// Name stored in the blob.
    pub name: String,
    /// Square input crop, pixels.
    pub crop: usize,
    /// ResNet18 stage widths.
    pub widths: [usize; 4],
    /// Decoder transposed-conv widths.
    pub decoder: [usize; 3],
    /// Width of the conv block before the heatmaps.
    pub head_mid: usize,
    /// Contact points (heatmaps).
    pub contacts: usize,
    /// Transformer width.
    pub d_model: usize,
    /// Transformer layers.
    pub layers: usize,
    /// Attention heads.
    pub heads: usize,
    /// Transformer MLP width.
    pub mlp: usize,
    /// Hidden width of the waypoint MLP.
    pub traj_hidden: usize,
    pub waypoints: usize,
    /// Inverse temperature of the spatial soft-argmax.
    pub heat_beta: f32,
    /// Trajectory hypotheses: 1 is the paper's single L2-fitted trajectory;
    /// M > 1 predicts M trajectories and a score for each, trained
    /// winner-takes-all so motions that go either way are not averaged
    /// (absent, 1, in files written before it existed).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub traj_modes: usize,
}

fn one() -> usize {
    1
}

fn is_one(m: &usize) -> bool {
    *m == 1
}

/// Most trajectory hypotheses a network may predict.
pub const MAX_TRAJ_MODES: usize = 8;

impl NetConfig {
    /// The paper's network: ResNet18 on 150 px, decoder 256/128/64 -> 10 -> 5,
    /// 6 pre-LN layers of width 256 with 8 heads and MLP 1024, MLP 192 -> 5 waypoints.
    pub fn paper() -> Self {
        Self {
            name: "paper".into(),
            crop: 150,
            widths: [64, 128, 256, 512],
            decoder: [256, 128, 64],
            head_mid: 10,
            contacts: 5,
            d_model: 256,
            layers: 6,
            heads: 8,
            mlp: 1024,
            traj_hidden: 192,
            waypoints: 5,
            heat_beta: 1.0,
            traj_modes: 1,
        }
    }

    /// A quarter of the widths, 96 px, 2 layers of width 64: weights under 1 MB,
    /// arena under 256 KB.
    pub fn tiny() -> Self {
        let paper = Self::paper();
        let quarter = |w: usize| w / 4;
        Self {
            name: "tiny".into(),
            crop: 96,
            widths: paper.widths.map(quarter),
            decoder: paper.decoder.map(quarter),
            d_model: quarter(paper.d_model),
            mlp: quarter(paper.mlp),
            traj_hidden: quarter(paper.traj_hidden),
            layers: 2,
            heads: 4,
            ..paper
        }
    }

    /// By name (`paper` or `tiny`).
    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "tiny" => Some(Self::tiny()),
            _ => None,
        }
    }

    /// Side of the encoder's output grid (stride 32, rounding up at each stride-2 step).
    pub fn grid(&self) -> usize {
        (0..5).fold(self.crop, |n, _| n.div_ceil(2))
    }

    /// Values the trajectory head outputs: M hypotheses of 2N coordinates
    /// back to back, then (for M > 1) one score logit per hypothesis.
    pub fn traj_outputs(&self) -> usize {
        let m = self.traj_modes.max(1);
        2 * self.waypoints * m + if m > 1 { m } else { 0 }
    }

    /// Side of the heatmaps (grid doubled three times).
    pub fn heatmap(&self) -> usize {
        self.grid() * 8
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grids_follow_the_strides() {
        // 150 -> 75 -> 38 -> 19 -> 10 -> 5 tokens per side; heatmaps 40.
        assert_eq!(NetConfig::paper().grid(), 5);
        assert_eq!(NetConfig::paper().heatmap(), 40);
        assert_eq!(NetConfig::tiny().grid(), 3);
        assert_eq!(NetConfig::by_name("tiny"), Some(NetConfig::tiny()));
        assert_eq!(NetConfig::by_name("large"), None);
    }

    #[test]
    fn a_single_mode_config_reads_and_writes_as_before_the_field() {
        let cfg = NetConfig::tiny();
        let json = serde_json::to_string(&cfg).unwrap();
        assert!(!json.contains("traj_modes"), "{json}");
        let back: NetConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back, cfg);
        assert_eq!(cfg.traj_outputs(), 10);
        let four = NetConfig {
            traj_modes: 4,
            ..NetConfig::tiny()
        };
        assert_eq!(four.traj_outputs(), 44);
        let back: NetConfig = serde_json::from_str(&serde_json::to_string(&four).unwrap()).unwrap();
        assert_eq!(back.traj_modes, 4);
    }
}
