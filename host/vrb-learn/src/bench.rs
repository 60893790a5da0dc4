//! The simulation table (`vrb-host bench sim`): per task and prior, run a
//! paradigm on the held-out scene (A: collect, then k-NN re-runs the top K;
//! B, C: the elite loops; D: DQN over the affordance action space); the cell
//! is its success rate with a 95 % Wilson interval, next to the paper's
//! (paradigm A) numbers, and B, C and D draw their learning curves.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;
use vrb_model::predict::Engine;
use vrb_sim::{SceneId, Task};

use vrb_plot::{Chart, Series};

use crate::bc::{SAMPLES, TOP, behaviour_cloning};
use crate::collect::{
    CollectError, CollectPlan, Record, Target, collect, collect_shard, save_png, shard_dir,
};
use crate::crop::CropRule;
use crate::dqn::DqnConfig;
use crate::episode::SimWorld;
use crate::explore::{ITERATIONS, LoopPlan, P_PRIOR, Ranking, cumulative_successes, run_loop};
use crate::knn::{Features, ReRunSplit, ReRuns, knn, pixel_features};
use crate::prior::{PriorKind, Travel};
use crate::rl::{CENTRES, RlPlan, run_rl};
use crate::table::Rate;
use vrb_extract::shard::Shard;
use vrb_robot::act::Grasps;

/// Which of a cell's rates a table row shows (none: the cell has no such rate).
type RatePick = fn(&Cell) -> Option<&Rate>;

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

/// Which paradigm fills the table.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Paradigm {
    /// A: collect, then re-run the K nearest to the goal image.
    Knn,
    /// A: collect, then clone the 20 nearest with a CVAE and run 10 samples.
    Bc,
    /// B: exploration; the cell is the last iteration's coincidental success.
    Explore,
    /// C: goal reaching; the cell is the last iteration's success.
    Goal,
    /// D: DQN over the affordance action space; the cell is the success of
    /// the last quarter of the episodes.
    Dqn,
}

vrb_choice::named!(
    Paradigm,
    "paradigm",
    &[Self::Knn, Self::Bc, Self::Explore, Self::Goal, Self::Dqn]
);

impl Paradigm {
    /// The name used on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            Self::Knn => "knn",
            Self::Bc => "bc",
            Self::Explore => "explore",
            Self::Goal => "goal",
            Self::Dqn => "dqn",
        }
    }
}

/// What to run.
#[allow(missing_docs)]
pub struct SimBench<'a> {
    /// Tasks (columns).
    pub tasks: Vec<Task>,
    /// Priors (rows).
    pub priors: Vec<PriorKind>,
    pub paradigm: Paradigm,
    /// Episodes per cell: collected (A), N0 with N0 / 2 per iteration (B, C),
    /// or DQN episodes (D).
    pub episodes: u64,
    /// Re-runs of the nearest (A) or elite size (B, C).
    pub k: usize,
    /// Prior queries for D's action space.
    pub queries: usize,
    /// Where the collections go (resumable: a rerun reuses them).
    pub out: PathBuf,
    pub scene: SceneId,
    pub scene_name: String,
    pub seed: u64,
    /// The model.
    pub engine: Option<&'a Engine>,
    /// What A's ranking compares frames by (B, C and D use pixels).
    pub features: Features<'a>,
    /// The grasps every plan may use (the same for every prior).
    pub grasps: Grasps,
    /// How the detector's box becomes the crop (the world's rule: set it
    /// there too, [`SimWorld::set_crop_rule`]).
    pub crop: CropRule,
    /// The model's trajectories' length (none: as predicted).
    pub travel: Option<Travel>,
    /// The model's [`crate::collect::model_id`] for the collections' headers.
    pub model: Option<String>,
}

/// How the single-shot episodes ended.
#[derive(Clone, Debug, Serialize)]
#[allow(missing_docs)]
pub struct FailureModes {
    /// The task's joints did not move toward the goal.
    pub fail: Rate,
    /// They moved toward it (by at least [`MOVED`]) but not within the
    /// success distance.
    pub partial: Rate,
    pub success: Rate,
}

/// How far toward the goal (L2 of the task's joints) counts as moved.
pub const MOVED: f64 = 0.02;

impl FailureModes {
    /// Of `records`.
    pub fn of(records: &[&Record]) -> Self {
        let n = records.len() as u32;
        let count = |f: &dyn Fn(&Record) -> bool| records.iter().filter(|r| f(r)).count() as u32;
        let success = count(&|r| r.success);
        let partial = count(&|r| !r.success && r.distance_after < r.distance_before - MOVED);
        Self {
            fail: Rate::new(n - success - partial, n),
            partial: Rate::new(partial, n),
            success: Rate::new(success, n),
        }
    }
}

/// One cell.
#[derive(Clone, Debug, Serialize)]
pub struct Cell {
    /// Single-shot success: each episode the prior alone proposed, run once
    /// (A: the N collected; B, C: the N0 initial; D: every episode). The headline.
    pub single_shot: Rate,
    /// The paradigm's success (see [`Paradigm`]).
    pub rate: Rate,
    /// How the single-shot episodes ended.
    pub failure_modes: FailureModes,
    /// Single-shot episodes whose proposed trajectory points within 90
    /// degrees of the handle's image motion to the goal, of those where
    /// both motions are defined (scored with the simulator's truth).
    pub toward_goal: Rate,
    /// Single-shot episodes already a success when the arm reached the
    /// contact, before the fingers closed and the trajectory ran: what the
    /// approach alone did (scored with the simulator's truth).
    pub success_at_grasp: Rate,
    /// Success over every episode the cell ran.
    pub collected: Rate,
    /// k-NN: the re-runs next to their collected episodes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reruns: Option<ReRunSplit>,
}

impl Cell {
    /// A cell from its run.
    fn new(run: CellRun, paradigm: Paradigm) -> Self {
        let records = &run.records;
        let single: Vec<&Record> = records
            .iter()
            .filter(|r| paradigm == Paradigm::Dqn || (r.iteration == 0 && !r.from_fit))
            .collect();
        Self {
            single_shot: rate_of(&single),
            rate: run.rate,
            failure_modes: FailureModes::of(&single),
            toward_goal: toward_goal(&single),
            success_at_grasp: Rate::new(
                single
                    .iter()
                    .filter(|r| r.success_at_grasp == Some(true))
                    .count() as u32,
                single.len() as u32,
            ),
            collected: rate_of(&records.iter().collect::<Vec<_>>()),
            reruns: run.reruns,
        }
    }
}

/// What one cell's paradigm did.
struct CellRun {
    /// The paradigm's rate.
    rate: Rate,
    /// Every episode it ran.
    records: Vec<Record>,
    /// k-NN: each collected episode's feature distance to the goal, nearest first.
    distances: Vec<f64>,
    /// k-NN: the re-runs next to their collected episodes.
    reruns: Option<ReRunSplit>,
}

impl CellRun {
    /// A run with no k-NN re-runs.
    fn of(rate: Rate, records: Vec<Record>) -> Self {
        Self {
            rate,
            records,
            distances: Vec::new(),
            reruns: None,
        }
    }
}

/// The table.
#[derive(Clone, Debug, Serialize)]
#[allow(missing_docs)]
pub struct SimTable {
    /// Episodes per cell (see [`SimBench::episodes`]).
    pub episodes: u64,
    pub k: usize,
    pub paradigm: &'static str,
    /// The grasp set.
    pub grasps: &'static str,
    /// The crop rule.
    pub crop: &'static str,
    /// The trajectories' travel, a fraction of a training crop's side
    /// (absent: as predicted).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub travel: Option<Travel>,
    /// Features the ranking and rewards use.
    pub features: &'static str,
    pub scene: String,
    /// The tasks in the order asked for (the Markdown's columns).
    pub tasks: Vec<String>,
    /// The priors in the order asked for (the Markdown's rows).
    pub priors: Vec<String>,
    /// prior -> task -> cell.
    pub cells: BTreeMap<String, BTreeMap<String, Cell>>,
    /// prior -> task -> the paradigm's success rate (each cell's `rate`).
    pub table: BTreeMap<String, BTreeMap<String, f64>>,
    /// The learning-curve charts written (B, C, D), one per task.
    pub curves: Vec<PathBuf>,
    /// The goal images ranked and scored against, one per task
    /// (`OUT/goal-SCENE-TASK.png`: the task at its goal through its rig
    /// camera, with the sensor's noise).
    pub goals: Vec<PathBuf>,
    /// Wall seconds.
    pub seconds: f64,
}

fn toward_goal(records: &[&Record]) -> Rate {
    let cos: Vec<f64> = records.iter().filter_map(|r| r.toward_goal).collect();
    Rate::new(
        cos.iter().filter(|c| **c > 0.0).count() as u32,
        cos.len() as u32,
    )
}

fn rate_of(records: &[&Record]) -> Rate {
    Rate::new(
        records.iter().filter(|r| r.success).count() as u32,
        records.len() as u32,
    )
}

/// One cell's run.
fn run_cell(
    world: &mut SimWorld,
    b: &SimBench,
    prior: PriorKind,
    task: Task,
    goal: &[f32],
    progress: &mut dyn FnMut(&str),
) -> Result<CellRun, CollectError> {
    let dir = b.out.join(format!(
        "{}-{}-{}-{}-{}",
        b.paradigm.name(),
        b.grasps.name(),
        b.crop.name(),
        prior.name(),
        task.name()
    ));
    let label = format!("{} {} {}", b.paradigm.name(), prior.name(), task.name());
    let mut tell = |d: u64, n: u64| progress(&format!("{label}: {d}/{n}"));
    let target = target(b, prior, task);
    match b.paradigm {
        Paradigm::Knn | Paradigm::Bc => {
            let plan = CollectPlan {
                target,
                episodes: b.episodes,
            };
            paradigm_a(world, b, &plan, collection_dir(b, prior, task), &mut tell)
        }
        Paradigm::Explore | Paradigm::Goal => {
            let ranking = if b.paradigm == Paradigm::Explore {
                Ranking::Change
            } else {
                Ranking::Goal
            };
            let plan = LoopPlan {
                target,
                n0: b.episodes,
                ns: (b.episodes / 2).max(1),
                iterations: ITERATIONS,
                k: b.k,
                p_prior: P_PRIOR,
                ranking,
            };
            let run = run_loop(&dir, world, &plan, Some(goal), &mut tell)?;
            let last: Vec<&Record> = run
                .records
                .iter()
                .filter(|r| r.iteration == ITERATIONS)
                .collect();
            Ok(CellRun::of(rate_of(&last), run.records))
        }
        Paradigm::Dqn => {
            let plan = RlPlan {
                target,
                queries: b.queries,
                centres: CENTRES,
                episodes: b.episodes,
                dqn: DqnConfig::for_episodes(b.episodes),
            };
            let run = run_rl(&dir, world, &plan, goal, &mut tell)?;
            let tail = run.records.len() - (run.records.len() / 4).max(1).min(run.records.len());
            let tail: Vec<&Record> = run.records[tail..].iter().collect();
            Ok(CellRun::of(rate_of(&tail), run.records))
        }
    }
}

/// Paradigm A (k-NN or behaviour cloning) on the collection in `dir`.
fn paradigm_a(
    world: &mut SimWorld,
    b: &SimBench,
    plan: &CollectPlan,
    dir: PathBuf,
    tell: &mut dyn FnMut(u64, u64),
) -> Result<CellRun, CollectError> {
    let task = plan.target.task;
    let reruns = ReRuns {
        grasps: b.grasps,
        seed: b.seed,
    };
    let records = collect(&dir, world, plan, tell)?;
    let rate = |s: &[bool]| Rate::new(s.iter().filter(|&&s| s).count() as u32, s.len() as u32);
    if b.paradigm == Paradigm::Knn {
        let run = knn(
            &dir, world, &records, task, b.scene, b.k, b.features, &reruns,
        )?;
        Ok(CellRun {
            rate: rate(&run.success),
            distances: run.all.iter().map(|r| r.distance).collect(),
            reruns: Some(run.split(&records)),
            records,
        })
    } else {
        let run = behaviour_cloning(
            &dir, world, &records, task, b.scene, SAMPLES, b.features, &reruns,
        )?;
        Ok(CellRun::of(rate(&run.success), records))
    }
}

/// One cell's shard.
#[derive(Clone, Debug, Serialize)]
#[allow(missing_docs)]
pub struct ShardCell {
    pub task: String,
    pub prior: String,
    /// Where its episodes are.
    pub dir: PathBuf,
    /// Its single-shot success.
    pub single_shot: Rate,
}

/// What collecting one shard of every cell did.
#[derive(Clone, Debug, Serialize)]
pub struct ShardRun {
    /// `I/N`.
    pub shard: String,
    /// Per task and prior.
    pub cells: Vec<ShardCell>,
    /// Wall seconds.
    pub seconds: f64,
}

/// Collects shard `shard` of paradigm A's collection of every cell (the
/// episodes whose index it holds); a plain [`bench_sim`] on the same
/// `--out` merges the shards and goes on to the re-runs and the table.
pub fn collect_shards(
    world: &mut SimWorld,
    b: &SimBench,
    shard: Shard,
    progress: &mut dyn FnMut(&str),
) -> Result<ShardRun, CollectError> {
    if !matches!(b.paradigm, Paradigm::Knn | Paradigm::Bc) {
        return Err(CollectError::Bad {
            path: b.out.clone(),
            why: format!(
                "--shard: only paradigm A's collections (knn, bc) shard; {} runs in order",
                b.paradigm.name()
            ),
        });
    }
    let t0 = std::time::Instant::now();
    let mut cells = Vec::new();
    for &task in &b.tasks {
        for &prior in &b.priors {
            let plan = CollectPlan {
                target: target(b, prior, task),
                episodes: b.episodes,
            };
            let dir = collection_dir(b, prior, task);
            let label = format!("{} {} shard {}", prior.name(), task.name(), shard.tag());
            let records = collect_shard(&dir, world, &plan, shard, &mut |d, n| {
                progress(&format!("{label}: {d}/{n}"))
            })?;
            cells.push(ShardCell {
                task: task.name().into(),
                prior: prior.name().into(),
                dir: shard_dir(&dir, shard),
                single_shot: rate_of(&records.iter().collect::<Vec<_>>()),
            });
        }
    }
    Ok(ShardRun {
        shard: format!("{}/{}", shard.index, shard.count),
        cells,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

fn target<'a>(b: &SimBench<'a>, prior: PriorKind, task: Task) -> Target<'a> {
    Target {
        task,
        prior,
        engine: b.engine,
        scene: b.scene,
        scene_name: b.scene_name.clone(),
        seed: b.seed,
        grasps: b.grasps,
        crop: b.crop,
        travel: b.travel,
        model: b.model.clone(),
    }
}

/// Paradigm A's collection of a cell (k-NN and behaviour cloning share it).
fn collection_dir(b: &SimBench, prior: PriorKind, task: Task) -> PathBuf {
    b.out.join(format!(
        "collect-{}-{}-{}-{}",
        b.grasps.name(),
        b.crop.name(),
        prior.name(),
        task.name()
    ))
}

/// A task's two charts: cumulative successes per episode, and the
/// collected episodes' distance to the goal image (k-NN), one line per prior.
fn task_charts(b: &SimBench, task: Task) -> (Chart, Chart) {
    let chart = Chart::new(
        &format!(
            "{} ({}), {} scene: cumulative successes",
            task.name(),
            b.paradigm.name(),
            b.scene_name
        ),
        "episode",
        "successes so far",
    );
    let near = Chart::new(
        &format!(
            "{}, {} scene: collected episodes' distance to the goal image",
            task.name(),
            b.scene_name
        ),
        "episodes, nearest first",
        "feature distance to the goal",
    );
    (chart, near)
}

/// Runs the table; `progress(message)` as episodes finish.
pub fn bench_sim(
    world: &mut SimWorld,
    b: &SimBench,
    progress: &mut dyn FnMut(&str),
) -> Result<SimTable, CollectError> {
    let t0 = std::time::Instant::now();
    let mut cells: BTreeMap<String, BTreeMap<String, Cell>> = BTreeMap::new();
    let (mut curves, mut goals) = (Vec::new(), Vec::new());
    for &task in &b.tasks {
        let goal_image = world.goal_image(task, b.scene)?;
        let rel = format!("goal-{}-{}.png", b.scene_name, task.name());
        save_png(&b.out, &rel, &goal_image)?;
        goals.push(b.out.join(rel));
        let goal = pixel_features(&goal_image);
        let (mut chart, mut near) = task_charts(b, task);
        for &prior in &b.priors {
            let run = run_cell(world, b, prior, task, &goal, progress)?;
            near.series.push(Series {
                label: prior.name().to_string(),
                points: (1..).map(f64::from).zip(run.distances.clone()).collect(),
            });
            progress(&format!(
                "{} {} {}: {}",
                b.paradigm.name(),
                prior.name(),
                task.name(),
                run.rate.cell()
            ));
            chart.series.push(Series {
                label: prior.name().to_string(),
                points: cumulative_successes(&run.records),
            });
            cells
                .entry(prior.name().to_string())
                .or_default()
                .insert(task.name().to_string(), Cell::new(run, b.paradigm));
        }
        let (name, chart) = match b.paradigm {
            Paradigm::Knn => ("distance", &near),
            Paradigm::Bc => continue,
            _ => ("curve", &chart),
        };
        let p = b.out.join(format!(
            "{name}-{}-{}-{}-{}.png",
            b.paradigm.name(),
            b.grasps.name(),
            b.crop.name(),
            task.name()
        ));
        // A chart that cannot be drawn only loses the picture.
        match chart.save(&p) {
            Ok(_) => curves.push(p),
            Err(e) => progress(&format!("warning: {e}")),
        }
    }
    Ok(SimTable {
        episodes: b.episodes,
        k: b.k,
        paradigm: b.paradigm.name(),
        grasps: b.grasps.name(),
        crop: b.crop.name(),
        travel: b.travel,
        features: match b.paradigm {
            Paradigm::Knn | Paradigm::Bc => b.features.name(),
            _ => Features::Pixels.name(),
        },
        scene: b.scene_name.clone(),
        tasks: b.tasks.iter().map(|t| t.name().to_string()).collect(),
        priors: b.priors.iter().map(|p| p.name().to_string()).collect(),
        table: rates(&cells),
        cells,
        curves,
        goals,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// `{"vrb": {"light": rate, ...}, ...}`: each cell's paradigm rate.
fn rates(
    cells: &BTreeMap<String, BTreeMap<String, Cell>>,
) -> BTreeMap<String, BTreeMap<String, f64>> {
    cells
        .iter()
        .map(|(p, row)| {
            let row = row.iter().map(|(t, c)| (t.clone(), c.rate.rate)).collect();
            (p.clone(), row)
        })
        .collect()
}

impl std::fmt::Display for SimTable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.markdown())?;
        for c in &self.curves {
            writeln!(f, "learning curve: {}", c.display())?;
        }
        for g in &self.goals {
            writeln!(f, "goal image: {}", g.display())?;
        }
        writeln!(f, "({:.0} s)", self.seconds)
    }
}

impl SimTable {
    /// The table in Markdown, the paper's rows beneath ours.
    pub fn markdown(&self) -> String {
        let mut s = self.header();
        for (label, rate) in self.row_kinds() {
            for p in &self.priors {
                let row = self.cells.get(p);
                let cells: Vec<String> = self
                    .tasks
                    .iter()
                    .map(|t| {
                        row.and_then(|r| r.get(t))
                            .and_then(rate)
                            .map_or("-".into(), Rate::cell)
                    })
                    .collect();
                let ablation = if p.ends_with("-only") {
                    " (ablation)"
                } else {
                    ""
                };
                s.push_str(&format!(
                    "| {p}{ablation}, {label} | {} |\n",
                    cells.join(" | ")
                ));
            }
        }
        s.push_str(&self.paper_rows());
        s
    }

    /// The header and separator: the settings, then the tasks.
    fn header(&self) -> String {
        let travel = self.travel.map_or(String::new(), |t| {
            let m = t.fraction() * crate::crop::TRAINING_CROP_SPAN_M;
            format!(
                ", trajectories {:.3} of a training crop ({m:.3} m)",
                t.fraction()
            )
        });
        let ranked = match self.paradigm {
            "knn" | "bc" => format!(", ranked by {}", self.features),
            _ => String::new(),
        };
        format!(
            "| prior (ours, {} grasps, {} crops{travel}{ranked}, {} scene) | {} |\n|---|{}\n",
            self.grasps,
            self.crop,
            self.scene,
            self.tasks.join(" | "),
            "---|".repeat(self.tasks.len())
        )
    }

    /// Our row kinds, in order: each label and the rate it shows.
    fn row_kinds(&self) -> Vec<(String, RatePick)> {
        let what = match self.paradigm {
            "knn" => format!("k-NN top {} of {} episodes", self.k, self.episodes),
            "bc" => format!(
                "CVAE on the top {TOP} of {} episodes, {SAMPLES} samples",
                self.episodes
            ),
            "explore" | "goal" => format!(
                "{}, last of {ITERATIONS} iterations after N0 = {}, elite K = {}",
                self.paradigm, self.episodes, self.k
            ),
            _ => format!("DQN, last quarter of {} episodes", self.episodes),
        };
        let mut rows: Vec<(String, RatePick)> = vec![
            ("single shot".into(), |c| Some(&c.single_shot)),
            (what, |c| Some(&c.rate)),
        ];
        if self.paradigm == "knn" {
            rows.push(("k-NN top K, collected successes among them".into(), |c| {
                c.reruns.as_ref().map(|r| &r.ranked_successes)
            }));
            rows.push(("k-NN re-runs of collected successes".into(), |c| {
                c.reruns.as_ref().map(|r| &r.of_successes)
            }));
        }
        rows.push(("trajectory toward the goal".into(), |c| {
            Some(&c.toward_goal)
        }));
        rows.push(("success at the grasp".into(), |c| Some(&c.success_at_grasp)));
        rows
    }

    /// The paper's k-NN rows under our columns (`-` where it has no such task).
    fn paper_rows(&self) -> String {
        let mut s = String::new();
        for (name, v) in PAPER {
            let cells: Vec<String> = self
                .tasks
                .iter()
                .map(|t| {
                    PAPER_TASKS
                        .iter()
                        .position(|x| x == t)
                        .map_or("-".into(), |i| format!("{:.2}", v[i]))
                })
                .collect();
            s.push_str(&format!(
                "| paper's setting: {name}, k-NN top 10 | {} |\n",
                cells.join(" | ")
            ));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_markdown_keeps_the_order_asked_for() {
        let cell = |s| Cell {
            single_shot: Rate::new(s, 100),
            rate: Rate::new(s, 10),
            failure_modes: FailureModes::of(&[]),
            toward_goal: Rate::new(s, 50),
            success_at_grasp: Rate::new(s / 2, 100),
            collected: Rate::new(s, 100),
            reruns: Some(ReRunSplit {
                ranked_successes: Rate::new(s / 2, 10),
                of_successes: Rate::new(s / 3, s / 2),
                of_failures: Rate::new(0, 10 - s / 2),
                episodes: vec![],
            }),
        };
        let row = |a, b| BTreeMap::from([("light".into(), cell(a)), ("kettle".into(), cell(b))]);
        let t = SimTable {
            episodes: 100,
            k: 10,
            paradigm: "knn",
            grasps: "all",
            crop: "box",
            travel: None,
            features: "pixels",
            scene: "heldout".into(),
            tasks: vec!["light".into(), "kettle".into()],
            priors: vec!["vrb".into(), "random".into(), "contact-only".into()],
            cells: BTreeMap::from([
                ("random".into(), row(1, 2)),
                ("vrb".into(), row(7, 6)),
                ("contact-only".into(), row(3, 3)),
            ]),
            table: BTreeMap::new(),
            curves: vec![],
            goals: vec![PathBuf::from("out/goal-heldout-light.png")],
            seconds: 1.0,
        };
        assert!(
            t.to_string()
                .contains("goal image: out/goal-heldout-light.png\n")
        );
        let md = t.markdown();
        let lines: Vec<&str> = md.lines().collect();
        assert!(
            lines[0].contains("all grasps")
                && lines[0].contains("ranked by pixels,")
                && lines[0].contains("| light | kettle |"),
            "{md}"
        );
        // Single shot first (the headline), then the paradigm's rate, in the order asked for.
        assert!(
            lines[2].starts_with("| vrb, single shot | 0.07") && lines[2].contains("(6/100)"),
            "{md}"
        );
        assert!(lines[3].starts_with("| random, single shot | 0.01"), "{md}");
        assert!(
            lines[4].starts_with("| contact-only (ablation), single shot"),
            "{md}"
        );
        assert!(
            lines[5].starts_with("| vrb, k-NN top 10 of 100 episodes | 0.70")
                && lines[5].contains("(6/10)"),
            "{md}"
        );
        // Then what limits k-NN: the ranking, and the re-runs of successes.
        assert!(
            lines[8].starts_with("| vrb, k-NN top K, collected successes among them | 0.30")
                && lines[8].contains("(3/10)"),
            "{md}"
        );
        assert!(
            lines[11].starts_with("| vrb, k-NN re-runs of collected successes | 0.67")
                && lines[11].contains("(2/3)"),
            "{md}"
        );
        // Then how often the trajectories point toward the goal.
        assert!(
            lines[14].starts_with("| vrb, trajectory toward the goal | 0.14")
                && lines[14].contains("(7/50)"),
            "{md}"
        );
        // Then what the approach alone did.
        assert!(
            lines[17].starts_with("| vrb, success at the grasp | 0.03")
                && lines[17].contains("(3/100)"),
            "{md}"
        );
        // The paper's rows follow the same columns (light 0.75, kettle 0.55), labelled.
        assert!(
            md.contains("| paper's setting: vrb, k-NN top 10 | 0.75 | 0.55 |"),
            "{md}"
        );
        // A set trajectory length is named in the header; as predicted, nothing is.
        assert!(!lines[0].contains("trajectories"), "{md}");
        let set = SimTable {
            travel: Some(Travel::new(0.2245).unwrap()),
            ..t
        };
        let md = set.markdown();
        assert!(
            md.contains(
                "box crops, trajectories 0.225 of a training crop (0.129 m), ranked by pixels, heldout scene"
            ),
            "{md}"
        );
        let v = serde_json::to_value(&set).unwrap();
        assert_eq!(v["travel"], 0.2245);
    }
}
