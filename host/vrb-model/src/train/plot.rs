//! `RUN/loss.png`: the training and held-out loss per epoch, redrawn from
//! `metrics.jsonl` after every epoch (so a resumed run's plot is whole).

use std::path::{Path, PathBuf};

use vrb_plot::{Chart, Series};

use super::EpochMetrics;
use crate::TrainError;

/// The plot's file in a run folder.
pub fn loss_plot_path(run: &Path) -> PathBuf {
    run.join("loss.png")
}

/// Reads a run's `metrics.jsonl`; a last line a kill cut short is left
/// out, any other bad line is an error naming its number.
pub fn read_metrics(run: &Path) -> Result<Vec<EpochMetrics>, TrainError> {
    let p = run.join("metrics.jsonl");
    let text = std::fs::read_to_string(&p).map_err(|e| TrainError::io(&p, e))?;
    let (lines, _torn) = vrb_durable::complete_lines(&text);
    lines
        .into_iter()
        .map(|(n, l)| {
            serde_json::from_str(l)
                .map_err(|e| TrainError::Checkpoint(format!("{}: line {n}: {e}", p.display())))
        })
        .collect()
}

/// Draws `RUN/loss.png` from `RUN/metrics.jsonl`; returns whether the
/// labels were drawn (a font was found).
pub fn plot_losses(run: &Path) -> Result<bool, TrainError> {
    let m = read_metrics(run)?;
    let mut c = Chart::new("Affordance model: loss per epoch", "epoch", "loss (log)");
    c.log_y = true;
    let line = |label: &str, f: &dyn Fn(&EpochMetrics) -> f64| Series {
        label: label.into(),
        points: m.iter().map(|e| (e.epoch as f64, f(e))).collect(),
    };
    c.series = vec![
        line("train (contact + waypoint)", &|e| e.train_loss),
        line("train contact", &|e| e.train_contact),
        line("train waypoint", &|e| e.train_waypoint),
        line("held-out", &|e| e.heldout_loss),
    ];
    c.save(&loss_plot_path(run))
        .map_err(|e| TrainError::Checkpoint(e.to_string()))
}
