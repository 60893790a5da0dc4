//! `vrb-host learn ...`: the robot-learning paradigms on the simulator link.
//! Wiring only; the parts live in vrb-learn.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::{Args, Subcommand};
use indicatif::ProgressBar;
use vrb_extract::shard::Shard;
use vrb_learn::bench::Paradigm;
use vrb_learn::collect::{CollectPlan, Target, collect, collect_shard, model_id};
use vrb_learn::crop::CropRule;
use vrb_learn::dqn::DqnConfig;
use vrb_learn::episode::SimWorld;
use vrb_learn::explore::{LoopPlan, Ranking, cumulative_successes, run_loop};
use vrb_learn::knn::{Features, pixel_features};
use vrb_learn::prior::{PriorKind, Travel};
use vrb_learn::rl::{RlPlan, run_rl};
use vrb_model::predict::Engine;
use vrb_robot::act::Grasps;
use vrb_sim::{SceneId, Task};

/// The paradigms.
#[derive(Subcommand)]
pub enum LearnCmd {
    /// Paradigm A, first half: run episodes with a prior and keep them on
    /// disk (appendable; an interrupted run resumes where it stopped).
    Collect(CollectArgs),
    /// Paradigm B: reward-free exploration. Collect N0 episodes with the
    /// prior, rank by environment change (robot masked), fit the top K, then
    /// J iterations of Ns episodes sampling the fit (prior with probability
    /// p); counts coincidental successes; writes `curve.png`.
    Explore(LoopArgs),
    /// Paradigm C: goal reaching; the same loop ranked by the distance of
    /// the last frame to the goal image.
    Goal(LoopArgs),
    /// Paradigm D: query the prior q times, fit 4 contact x 4 trajectory
    /// centres (16 actions), learn with DQN toward the goal image; writes
    /// `curve.png`.
    Dqn(DqnArgs),
}

/// What every learning loop takes.
#[derive(Args)]
pub struct LoopCommon {
    /// The task: light, slide-cabinet, hinge-cabinet, microwave, kettle.
    #[arg(long)]
    task: Task,
    /// vrb, random, contact-only or trajectory-only.
    #[arg(long, default_value = "vrb")]
    prior: PriorKind,
    #[command(flatten)]
    sim: SimOpts,
    /// The run's folder (an interrupted run resumes there).
    #[arg(long)]
    out: PathBuf,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Arguments of `learn explore` and `learn goal`.
#[derive(Args)]
pub struct LoopArgs {
    #[command(flatten)]
    common: LoopCommon,
    /// Initial episodes N0.
    #[arg(long, default_value_t = 20)]
    n0: u64,
    /// Episodes per iteration Ns.
    #[arg(long, default_value_t = 10)]
    ns: u64,
    /// Iterations J.
    #[arg(long, default_value_t = vrb_learn::explore::ITERATIONS)]
    iterations: u32,
    /// Elite size K.
    #[arg(long, default_value_t = vrb_learn::explore::ELITE_K)]
    k: usize,
    /// Probability of asking the prior rather than the fit.
    #[arg(long, default_value_t = vrb_learn::explore::P_PRIOR)]
    p: f64,
}

/// Arguments of `learn dqn`.
#[derive(Args)]
pub struct DqnArgs {
    #[command(flatten)]
    common: LoopCommon,
    /// Prior queries q for the action space.
    #[arg(long, default_value_t = vrb_learn::rl::QUERIES)]
    queries: usize,
    /// DQN episodes.
    #[arg(long, default_value_t = 40)]
    episodes: u64,
}

/// Arguments of `learn collect`.
#[derive(Args)]
pub struct CollectArgs {
    #[command(flatten)]
    common: LoopCommon,
    /// Episodes the folder should hold in the end.
    #[arg(long, default_value_t = 20)]
    episodes: u64,
    /// Collect only shard I of N of the episode indices (into
    /// `OUT/shards/`); a run without `--shard` merges the shards.
    #[arg(long)]
    shard: Option<Shard>,
}

/// The model, scene and seed every simulated-learning command takes.
#[derive(Args)]
pub struct SimOpts {
    /// The model (`.vrbq`, `.safetensors` or the released `.pth.tar`; every prior but random).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Scene: `default`, `heldout` or a training seed.
    #[arg(long, default_value = "heldout", value_parser = SceneId::parse)]
    scene: SceneId,
    /// Seed of the collections.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Which grasps a plan may use, for every prior: `paper` (the paper's
    /// rotations), `facing` (and the facing grasps), `all` (and the bar rule).
    #[arg(long, default_value = "all")]
    grasps: Grasps,
    /// The rig camera (`fixtures/kitchen/cameras.json`); default: the first
    /// that lists the task.
    #[arg(long)]
    camera: Option<String>,
    #[command(flatten)]
    crop: CropArg,
    #[command(flatten)]
    travel: TravelArg,
}

/// `--travel-from`, on every command that acts on the model's trajectories.
#[derive(Args, Clone)]
pub struct TravelArg {
    /// Set every prior's trajectories, direction kept, to the median travel
    /// of the labels in this folder (the human videos the model learned
    /// from), in metres at the object's measured depth; default: the length
    /// the model predicts (the random prior: 0.3 of the crop).
    #[arg(long = "travel-from", value_name = "LABELS")]
    pub travel_from: Option<PathBuf>,
    /// With `--travel-from`: the quantile of the labels' travels to take
    /// instead of their median (0.5), in (0, 1].
    #[arg(
        long = "travel-quantile",
        value_name = "Q",
        default_value_t = 0.5,
        requires = "travel_from"
    )]
    pub travel_quantile: f64,
}

impl TravelArg {
    /// The length, read from the labels when given.
    pub fn travel(&self) -> anyhow::Result<Option<Travel>> {
        self.travel_from
            .as_deref()
            .map(|dir| Travel::from_labels(dir, self.travel_quantile))
            .transpose()
            .context("--travel-from")
    }
}

/// `--crop`, on every command that crops a detector's box.
#[derive(Args, Clone, Copy)]
pub struct CropArg {
    /// How the detector's box becomes the model's crop: `box` (squared to
    /// its shorter side, as the released demo does) or `metric` (a square
    /// spanning the training videos' 0.575 m at the object's measured depth).
    #[arg(long = "crop", default_value = "box")]
    pub crop: CropRule,
}

/// The model when given; an error naming the prior that needs one when not.
fn open_engine(
    model: Option<&std::path::Path>,
    priors: &[PriorKind],
) -> anyhow::Result<Option<Engine>> {
    match (model, priors.iter().find(|p| p.needs_model())) {
        (Some(p), _) => Ok(Some(Engine::open(p)?)),
        (None, Some(p)) => Err(anyhow::anyhow!("--prior {}: needs --model", p.name())),
        (None, None) => Ok(None),
    }
}

/// Runs a `learn` command.
pub fn run(cmd: LearnCmd) -> anyhow::Result<()> {
    match cmd {
        LearnCmd::Collect(a) => run_collect(a),
        LearnCmd::Explore(a) => run_elite_loop(a, Ranking::Change),
        LearnCmd::Goal(a) => run_elite_loop(a, Ranking::Goal),
        LearnCmd::Dqn(a) => run_dqn(a),
    }
}

/// The task, prior, scene and model of a run, and the kitchen.
struct Setup {
    task: Task,
    prior: PriorKind,
    scene: SceneId,
    scene_name: String,
    seed: u64,
    grasps: Grasps,
    crop: CropRule,
    travel: Option<Travel>,
    engine: Option<Engine>,
    model: Option<String>,
    world: SimWorld,
}

/// The kitchen with `sim`'s camera and crop rule.
fn sim_world(sim: &SimOpts) -> anyhow::Result<SimWorld> {
    let mut w = SimWorld::new(sim.camera.as_deref())?;
    w.set_crop_rule(sim.crop.crop);
    Ok(w)
}

fn setup(task: Task, prior: PriorKind, sim: &SimOpts) -> anyhow::Result<Setup> {
    Ok(Setup {
        task,
        prior,
        scene: sim.scene,
        scene_name: sim.scene.name(),
        seed: sim.seed,
        grasps: sim.grasps,
        crop: sim.crop.crop,
        travel: sim.travel.travel()?,
        engine: open_engine(sim.model.as_deref(), &[prior])?,
        model: sim.model.as_deref().map(model_id).transpose()?,
        world: sim_world(sim)?,
    })
}

impl Setup {
    /// The run's target (the kitchen stays with the setup).
    fn split(&mut self) -> (Target<'_>, &mut SimWorld) {
        (
            Target {
                task: self.task,
                prior: self.prior,
                engine: self.engine.as_ref(),
                scene: self.scene,
                scene_name: self.scene_name.clone(),
                seed: self.seed,
                grasps: self.grasps,
                crop: self.crop,
                travel: self.travel,
                model: self.model.clone(),
            },
            &mut self.world,
        )
    }

    /// The goal image's pixel features.
    fn goal(&mut self) -> anyhow::Result<Vec<f32>> {
        let img = self.world.goal_image(self.task, self.scene)?;
        Ok(pixel_features(&img))
    }
}

/// Draws the cumulative successes into `OUT/curve.png`; a failure only warns.
fn curve(c: &LoopCommon, title: &str, records: &[vrb_learn::collect::Record]) -> Option<PathBuf> {
    let p = c.out.join("curve.png");
    let mut chart = vrb_plot::Chart::new(title, "episode", "successes so far");
    chart.series.push(vrb_plot::Series {
        label: c.prior.name().to_string(),
        points: cumulative_successes(records),
    });
    match chart.save(&p) {
        Ok(_) => Some(p),
        Err(e) => {
            eprintln!("warning: {e}");
            None
        }
    }
}

fn run_elite_loop(a: LoopArgs, ranking: Ranking) -> anyhow::Result<()> {
    let c = &a.common;
    if a.n0 == 0 || a.k == 0 || !(0.0..=1.0).contains(&a.p) {
        anyhow::bail!(
            "--n0 {} --k {} --p {}: N0 and K must be at least 1, p in [0, 1]",
            a.n0,
            a.k,
            a.p
        );
    }
    let mut s = setup(c.task, c.prior, &c.sim)?;
    let goal = s.goal()?;
    let (task, prior) = (s.task, s.prior);
    let (target, world) = s.split();
    let plan = LoopPlan {
        target,
        n0: a.n0,
        ns: a.ns,
        iterations: a.iterations,
        k: a.k,
        p_prior: a.p,
        ranking,
    };
    let pb = crate::progress::bar(
        plan.total(),
        format!("{} {} {}", ranking.name(), task.name(), prior.name()),
        "episodes",
    );
    let t0 = Instant::now();
    let run = run_loop(&c.out, world, &plan, Some(&goal), &mut |d, _| {
        pb.set_position(d)
    })?;
    pb.finish_and_clear();
    let chart = curve(
        c,
        &format!(
            "{} {} ({}): cumulative successes",
            ranking.name(),
            task.name(),
            c.prior.name()
        ),
        &run.records,
    );
    if c.json {
        println!(
            "{}",
            serde_json::json!({"out": c.out.display().to_string(), "paradigm": ranking.name(),
                               "task": task.name(), "prior": prior.name(),
                               "episodes": run.records.len(), "iterations": run.iterations,
                               "curve": chart.map(|p| p.display().to_string()),
                               "seconds": t0.elapsed().as_secs_f64()})
        );
    } else {
        for it in &run.iterations {
            println!(
                "iteration {}: success {} ({} from the fit), mean change {:.4}{}",
                it.iteration,
                it.success.cell(),
                it.from_fit,
                it.mean_change,
                it.mean_goal_distance
                    .map_or(String::new(), |d| format!(", mean goal distance {d:.3}"))
            );
        }
        println!("({:.0} s)", t0.elapsed().as_secs_f64());
    }
    Ok(())
}

fn run_dqn(a: DqnArgs) -> anyhow::Result<()> {
    let c = &a.common;
    if a.queries == 0 || a.episodes == 0 {
        return Err(anyhow::anyhow!(
            "--queries and --episodes must be at least 1"
        ));
    }
    let mut s = setup(c.task, c.prior, &c.sim)?;
    let goal = s.goal()?;
    let (task, prior) = (s.task, s.prior);
    let (target, world) = s.split();
    let plan = RlPlan {
        target,
        queries: a.queries,
        centres: vrb_learn::rl::CENTRES,
        episodes: a.episodes,
        dqn: DqnConfig::for_episodes(a.episodes),
    };
    let pb = crate::progress::bar(
        a.episodes,
        format!("dqn {} {}", task.name(), prior.name()),
        "episodes",
    );
    let t0 = Instant::now();
    let run = run_rl(&c.out, world, &plan, &goal, &mut |d, _| pb.set_position(d))?;
    pb.finish_and_clear();
    let chart = curve(
        c,
        &format!(
            "dqn {} ({}): cumulative successes",
            task.name(),
            c.prior.name()
        ),
        &run.records,
    );
    let ok = run.records.iter().filter(|r| r.success).count();
    if c.json {
        println!(
            "{}",
            serde_json::json!({"out": c.out.display().to_string(), "paradigm": "dqn",
                               "task": task.name(), "prior": prior.name(),
                               "episodes": run.records.len(), "successes": ok,
                               "actions": run.space.len(), "greedy": run.greedy,
                               "q_values": run.q_values,
                               "curve": chart.map(|p| p.display().to_string()),
                               "seconds": t0.elapsed().as_secs_f64()})
        );
    } else {
        println!(
            "{} episodes over {} actions: {ok} successes; greedy action {} (Q {:.3}) ({:.0} s)",
            run.records.len(),
            run.space.len(),
            run.greedy,
            run.q_values.get(run.greedy).copied().unwrap_or(f32::NAN),
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

fn run_collect(a: CollectArgs) -> anyhow::Result<()> {
    let c = &a.common;
    let mut s = setup(c.task, c.prior, &c.sim)?;
    let (task, prior) = (s.task, s.prior);
    let (target, world) = s.split();
    let pb = crate::progress::bar(
        a.episodes,
        format!("collect {} {}", task.name(), prior.name()),
        "episodes",
    );
    let t0 = Instant::now();
    let plan = CollectPlan {
        target,
        episodes: a.episodes,
    };
    let records = match a.shard {
        Some(s) => collect_shard(&c.out, world, &plan, s, &mut |d, n| {
            pb.set_length(n);
            pb.set_position(d)
        }),
        None => collect(&c.out, world, &plan, &mut |d, _| pb.set_position(d)),
    }?;
    pb.finish_and_clear();
    let n = records.len();
    let ok = records.iter().filter(|r| r.success).count();
    let failed = records.iter().filter(|r| r.failure.is_some()).count();
    if c.json {
        println!(
            "{}",
            serde_json::json!({"out": c.out.display().to_string(), "task": task.name(), "prior": prior.name(),
                               "episodes": n, "successes": ok, "success_rate": ok as f64 / n.max(1) as f64,
                               "failed_to_run": failed, "seconds": t0.elapsed().as_secs_f64()})
        );
    } else {
        println!(
            "{}: {n} episodes ({ok} successes, {failed} did not run to the end) in {:.0} s",
            c.out.display(),
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

/// `bench sim --features`: what k-NN and behaviour cloning rank frames by.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum FeatureChoice {
    /// 32x18 RGB cell means of the frame.
    Pixels,
    /// The same cells, compared only where the goal image differs most from the collection's first frames.
    GoalChange,
    /// What each episode changed (its frames less its own first frame, on the collection's mean first frame), compared where the goal differs most from that mean.
    EpisodeChange,
    /// The VRB encoder's pooled features of the task crop (an f32 model).
    Vrb,
}

/// Arguments of `bench sim`.
#[derive(Args)]
pub struct BenchSimArgs {
    /// Tasks, comma-separated.
    #[arg(long, default_value = "light,microwave,kettle", value_delimiter = ',')]
    tasks: Vec<Task>,
    /// The paradigm: knn or bc (A: k-NN or behaviour cloning), explore (B),
    /// goal (C) or dqn (D).
    #[arg(long, default_value = "knn")]
    paradigm: Paradigm,
    /// Priors, comma-separated.
    #[arg(
        long,
        default_value = "vrb,random,contact-only,trajectory-only",
        value_delimiter = ','
    )]
    priors: Vec<PriorKind>,
    /// Episodes per task and prior: collected (knn), N0 with N0 / 2 per
    /// iteration (explore, goal), or DQN episodes (dqn).
    #[arg(long, default_value_t = 20)]
    episodes: u64,
    /// k-NN re-runs the nearest K; the elite size of explore and goal.
    #[arg(long, default_value_t = 10)]
    k: usize,
    /// Prior queries for dqn's action space.
    #[arg(long, default_value_t = vrb_learn::rl::QUERIES)]
    queries: usize,
    /// What knn and bc rank frames by: `episode-change` (what each
    /// episode changed, its 32x18 RGB means less its own first frame's, on
    /// the 1 % of cells where the goal image differs most from the
    /// collection's mean first frame), `goal-change` (the frames' means as
    /// seen, on 2 % of such cells), `pixels` (the means over the whole
    /// frame) or `vrb` (the VRB encoder's pooled features of the task crop;
    /// needs an f32 `--model` `.safetensors`, which then is also the prior).
    #[arg(long, value_enum, default_value = "episode-change")]
    features: FeatureChoice,
    #[command(flatten)]
    sim: SimOpts,
    /// Where the collections go (a rerun reuses and extends them).
    #[arg(long, default_value = "out/bench-sim")]
    out: PathBuf,
    /// Collect only shard I of N of every cell's episodes (knn, bc); a run
    /// without `--shard` on the same `--out` merges them and makes the table.
    #[arg(long)]
    shard: Option<Shard>,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Reports one shard's collection: JSON, or a line per cell.
fn print_shard_run(r: &vrb_learn::bench::ShardRun, json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string(r)?);
    } else {
        for c in &r.cells {
            println!(
                "{} {}: {} in {}",
                c.prior,
                c.task,
                c.single_shot.cell(),
                c.dir.display()
            );
        }
    }
    Ok(())
}

/// Runs `bench sim`.
pub fn bench_sim(a: BenchSimArgs) -> anyhow::Result<()> {
    let paradigm = a.paradigm;
    if a.episodes == 0 || a.k == 0 || a.queries == 0 {
        return Err(anyhow::anyhow!(
            "--episodes, --k and --queries must be at least 1"
        ));
    }
    let (tasks, priors) = (a.tasks.clone(), a.priors.clone());
    let engine = open_engine(a.sim.model.as_deref(), &priors)?;
    let features = match (a.features, engine.as_ref()) {
        (FeatureChoice::Pixels, _) => Features::Pixels,
        (FeatureChoice::GoalChange, _) => Features::GoalChange,
        (FeatureChoice::EpisodeChange, _) => Features::EpisodeChange,
        (FeatureChoice::Vrb, Some(e)) if e.has_features() => Features::Encoder(e),
        (FeatureChoice::Vrb, _) => {
            return Err(anyhow::anyhow!(
                "--features vrb: needs an f32 model (--model MODEL.safetensors or .pth.tar)"
            ));
        }
    };
    let scene = a.sim.scene;
    let mut world = sim_world(&a.sim)?;
    let b = vrb_learn::bench::SimBench {
        grasps: a.sim.grasps,
        crop: a.sim.crop.crop,
        travel: a.sim.travel.travel()?,
        model: a.sim.model.as_deref().map(model_id).transpose()?,
        features,
        tasks,
        priors,
        paradigm,
        episodes: a.episodes,
        k: a.k,
        queries: a.queries,
        out: a.out.clone(),
        scene,
        scene_name: a.sim.scene.name(),
        seed: a.sim.seed,
        engine: engine.as_ref(),
    };
    let pb = ProgressBar::new_spinner();
    if let Some(s) = a.shard {
        let r = vrb_learn::bench::collect_shards(&mut world, &b, s, &mut |m| {
            pb.set_message(m.to_string())
        })?;
        pb.finish_and_clear();
        return print_shard_run(&r, a.json);
    }
    let t = vrb_learn::bench::bench_sim(&mut world, &b, &mut |m| pb.set_message(m.to_string()))?;
    pb.finish_and_clear();
    crate::output::emit(&t, a.json)
}

/// Arguments of `bench affordance`.
#[derive(Args)]
pub struct BenchAffordanceArgs {
    /// Tasks, comma-separated.
    #[arg(
        long,
        default_value = "light,microwave,kettle,slide-cabinet,hinge-cabinet",
        value_delimiter = ','
    )]
    tasks: Vec<Task>,
    /// Priors, comma-separated (`vrb`, `random`, ...).
    #[arg(long, default_value = "vrb,random", value_delimiter = ',')]
    priors: Vec<PriorKind>,
    /// The model (`.vrbq` or `.safetensors`).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Fresh trials per task.
    #[arg(long, default_value_t = 50)]
    trials: usize,
    /// Seed of the trials.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The kitchen scene: `heldout` (reported figures), `default` or a
    /// training seed (to develop on without looking at the held-out one).
    #[arg(long, default_value = "heldout", value_parser = SceneId::parse)]
    scene: SceneId,
    #[command(flatten)]
    crop: CropArg,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// `bench affordance`: contacts on the kitchen's handles, no robot.
pub fn bench_affordance(a: BenchAffordanceArgs) -> anyhow::Result<()> {
    let priors = a.priors.clone();
    let engine = open_engine(a.model.as_deref(), &priors)?;
    let mut world = SimWorld::new(None)?;
    world.set_crop_rule(a.crop.crop);
    let trials = vrb_learn::quality::QualityTrials {
        tasks: a.tasks.clone(),
        trials: a.trials,
        seed: a.seed,
        scene: a.scene,
    };
    let mut run = vrb_learn::quality::AffordanceRun::default();
    for kind in priors {
        let e = engine.as_ref().filter(|_| kind.needs_model());
        let tasks = vrb_learn::quality::affordance_quality(&mut world, kind, e, &trials)?;
        run.reports.push(vrb_learn::quality::QualityReport {
            prior: kind.name().into(),
            model: e.and(a.model.as_ref()).map(|p| p.display().to_string()),
            tasks,
            radius_m: vrb_learn::quality::HANDLE_RADIUS_M,
            scene: a.scene.name(),
            crop: a.crop.crop,
        });
    }
    crate::output::emit(&run, a.json)
}
