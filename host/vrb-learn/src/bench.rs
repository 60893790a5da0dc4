//! The simulation table (`vrb-host bench sim`): per task and prior, collect
//! episodes on the held-out scene, then k-NN re-runs the top K; the cell is
//! their success rate with a 95 % Wilson interval, next to the paper's.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;
use vrb_model::predict::Engine;
use vrb_sim::{SceneId, Task};

use crate::collect::{CollectError, Plan, collect};
use crate::episode::SimWorld;
use crate::knn::knn;
use crate::prior::PriorKind;
use crate::table::Rate;

/// The paper's simulation table (paradigm A), success rates.
pub const PAPER: [(&str, [f64; 3]); 5] = [
    ("random", [0.20, 0.15, 0.20]),
    ("HAP", [0.30, 0.20, 0.45]),
    ("HOI", [0.60, 0.45, 0.40]),
    ("Hotspots", [0.35, 0.35, 0.25]),
    ("vrb", [0.75, 0.60, 0.55]),
];
/// The paper's columns.
pub const PAPER_TASKS: [&str; 3] = ["light", "microwave", "kettle"];

/// What to run.
pub struct SimBench<'a> {
    /// Tasks (columns).
    pub tasks: Vec<Task>,
    /// Priors (rows).
    pub priors: Vec<PriorKind>,
    /// Episodes collected per cell.
    pub episodes: u64,
    /// Re-runs of the nearest (K).
    pub k: usize,
    /// Where the collections go (resumable: a rerun reuses them).
    pub out: PathBuf,
    /// Scene.
    pub scene: SceneId,
    /// Its name.
    pub scene_name: String,
    /// Seed.
    pub seed: u64,
    /// The model.
    pub engine: Option<&'a Engine>,
}

/// One cell.
#[derive(Clone, Debug, Serialize)]
pub struct Cell {
    /// k-NN re-runs' success.
    pub knn: Rate,
    /// The collection's own success (before ranking).
    pub collected: Rate,
}

/// The table.
#[derive(Clone, Debug, Serialize)]
pub struct SimTable {
    /// Episodes collected per cell.
    pub episodes: u64,
    /// K of k-NN.
    pub k: usize,
    /// Paradigm.
    pub paradigm: &'static str,
    /// Features k-NN ranks by.
    pub features: &'static str,
    /// Scene.
    pub scene: String,
    /// prior -> task -> cell.
    pub cells: BTreeMap<String, BTreeMap<String, Cell>>,
    /// Wall seconds.
    pub seconds: f64,
}

/// Runs the table; `progress(message)` after each collection and re-run.
pub fn bench_sim(
    world: &mut SimWorld,
    b: &SimBench,
    progress: &mut dyn FnMut(&str),
) -> Result<SimTable, CollectError> {
    let t0 = std::time::Instant::now();
    let mut cells: BTreeMap<String, BTreeMap<String, Cell>> = BTreeMap::new();
    for &prior in &b.priors {
        for &task in &b.tasks {
            let dir = b.out.join(format!("{}-{}", prior.name(), task.name()));
            let plan = Plan {
                task,
                prior,
                engine: b.engine,
                scene: b.scene,
                scene_name: b.scene_name.clone(),
                seed: b.seed,
                episodes: b.episodes,
            };
            let records = collect(&dir, world, &plan, &mut |d, n| {
                progress(&format!(
                    "{} {}: collected {d}/{n}",
                    prior.name(),
                    task.name()
                ))
            })?;
            let ok = records.iter().filter(|r| r.success).count() as u32;
            let run = knn(&dir, world, &records, task, b.scene, b.k)?;
            let wins = run.success.iter().filter(|&&s| s).count() as u32;
            progress(&format!(
                "{} {}: k-NN {wins}/{}",
                prior.name(),
                task.name(),
                run.success.len()
            ));
            cells.entry(prior.name().to_string()).or_default().insert(
                task.name().to_string(),
                Cell {
                    knn: Rate::new(wins, run.success.len() as u32),
                    collected: Rate::new(ok, records.len() as u32),
                },
            );
        }
    }
    Ok(SimTable {
        episodes: b.episodes,
        k: b.k,
        paradigm: "knn",
        features: "pixels (32x18 RGB means)",
        scene: b.scene_name.clone(),
        cells,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

impl SimTable {
    /// `{"vrb": {"light": rate, ...}, ...}` (k-NN success rates).
    pub fn rates(&self) -> BTreeMap<String, BTreeMap<String, f64>> {
        self.cells
            .iter()
            .map(|(p, row)| {
                (
                    p.clone(),
                    row.iter().map(|(t, c)| (t.clone(), c.knn.rate)).collect(),
                )
            })
            .collect()
    }

    /// The table in Markdown, the paper's rows beneath ours.
    pub fn markdown(&self) -> String {
        let tasks: Vec<&String> = self
            .cells
            .values()
            .next()
            .map(|r| r.keys().collect())
            .unwrap_or_default();
        let mut s = format!(
            "| prior (ours, k-NN top {} of {} episodes, {} scene) | {} |\n|---|{}\n",
            self.k,
            self.episodes,
            self.scene,
            tasks
                .iter()
                .map(|t| t.as_str())
                .collect::<Vec<_>>()
                .join(" | "),
            "---|".repeat(tasks.len())
        );
        for (p, row) in &self.cells {
            let cells: Vec<String> = tasks
                .iter()
                .map(|t| row.get(*t).map_or("-".into(), |c| c.knn.cell()))
                .collect();
            s.push_str(&format!("| {p} | {} |\n", cells.join(" | ")));
        }
        for (name, v) in PAPER {
            let cells: Vec<String> = tasks
                .iter()
                .map(|t| {
                    PAPER_TASKS
                        .iter()
                        .position(|x| x == t)
                        .map_or("-".into(), |i| format!("{:.2}", v[i]))
                })
                .collect();
            s.push_str(&format!("| paper: {name} | {} |\n", cells.join(" | ")));
        }
        s
    }
}
