//! `vrb-host learn ...`: the robot-learning paradigms on the simulator link.
//! Wiring only; the parts live in vrb-learn.

use std::path::PathBuf;
use std::time::Instant;

use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use vrb_learn::collect::{Plan, collect};
use vrb_learn::episode::SimWorld;
use vrb_learn::prior::PriorKind;
use vrb_model::predict::Engine;
use vrb_sim::{SceneId, Task};

/// The paradigms.
#[derive(Subcommand)]
pub enum LearnCmd {
    /// Paradigm A, first half: run episodes with a prior and keep them on
    /// disk (appendable; an interrupted run resumes where it stopped).
    Collect(CollectArgs),
}

/// Arguments of `learn collect`.
#[derive(Args)]
pub struct CollectArgs {
    /// The task: light, slide-cabinet, hinge-cabinet, microwave, kettle.
    #[arg(long)]
    task: String,
    /// vrb, random, contact-only or trajectory-only.
    #[arg(long, default_value = "vrb")]
    prior: String,
    #[command(flatten)]
    sim: SimOpts,
    /// Episodes the folder should hold in the end.
    #[arg(long, default_value_t = 20)]
    episodes: u64,
    /// The collection folder.
    #[arg(long)]
    out: PathBuf,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// The model, scene and seed every simulated-learning command takes.
#[derive(Args)]
pub struct SimOpts {
    /// The model (`.vrbq` or `.safetensors`; every prior but random).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Scene: `default`, `heldout` or a training seed.
    #[arg(long, default_value = "heldout")]
    scene: String,
    /// Seed of the collections.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// The model when given; an error naming the prior that needs one when not.
fn open_engine(
    model: Option<&std::path::Path>,
    priors: &[PriorKind],
) -> Result<Option<Engine>, String> {
    match (model, priors.iter().find(|p| p.needs_model())) {
        (Some(p), _) => Ok(Some(Engine::open(p).map_err(|e| e.to_string())?)),
        (None, Some(p)) => Err(format!("--prior {}: needs --model", p.name())),
        (None, None) => Ok(None),
    }
}

/// Runs a `learn` command.
pub fn run(cmd: LearnCmd) -> Result<(), String> {
    let LearnCmd::Collect(a) = cmd;
    let task: Task = a.task.parse()?;
    let prior: PriorKind = a.prior.parse()?;
    let scene = SceneId::parse(&a.sim.scene)?;
    let engine = open_engine(a.sim.model.as_deref(), &[prior])?;
    let mut world = SimWorld::new("task").map_err(|e| e.to_string())?;
    let pb = ProgressBar::new(a.episodes);
    pb.set_style(
        ProgressStyle::with_template(
            "{prefix} [{elapsed_precise}] {bar:30} {pos}/{len} (eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb.set_prefix(format!("collect {} {}", task.name(), prior.name()));
    let t0 = Instant::now();
    let plan = Plan {
        task,
        prior,
        engine: engine.as_ref(),
        scene,
        scene_name: a.sim.scene.clone(),
        seed: a.sim.seed,
        episodes: a.episodes,
    };
    let records = collect(&a.out, &mut world, &plan, &mut |d, _| pb.set_position(d))
        .map_err(|e| e.to_string())?;
    pb.finish_and_clear();
    let n = records.len();
    let ok = records.iter().filter(|r| r.success).count();
    let failed = records.iter().filter(|r| r.failure.is_some()).count();
    if a.json {
        println!(
            "{}",
            serde_json::json!({"out": a.out.display().to_string(), "task": task.name(), "prior": prior.name(),
                               "episodes": n, "successes": ok, "success_rate": ok as f64 / n.max(1) as f64,
                               "failed_to_run": failed, "seconds": t0.elapsed().as_secs_f64()})
        );
    } else {
        println!(
            "{}: {n} episodes ({ok} successes, {failed} did not run to the end) in {:.0} s",
            a.out.display(),
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

/// Arguments of `bench sim`.
#[derive(Args)]
pub struct BenchSimArgs {
    /// Tasks, comma-separated.
    #[arg(long, default_value = "light,microwave,kettle", value_delimiter = ',')]
    tasks: Vec<String>,
    /// The paradigm (knn: paradigm A with k-NN; the others are not built yet).
    #[arg(long, default_value = "knn")]
    paradigm: String,
    /// Priors, comma-separated.
    #[arg(
        long,
        default_value = "vrb,random,contact-only,trajectory-only",
        value_delimiter = ','
    )]
    priors: Vec<String>,
    /// Episodes collected per task and prior.
    #[arg(long, default_value_t = 20)]
    episodes: u64,
    /// k-NN re-runs the nearest K.
    #[arg(long, default_value_t = 10)]
    k: usize,
    #[command(flatten)]
    sim: SimOpts,
    /// Where the collections go (a rerun reuses and extends them).
    #[arg(long, default_value = "out/bench-sim")]
    out: PathBuf,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Runs `bench sim`.
pub fn bench_sim(a: BenchSimArgs) -> Result<(), String> {
    if a.paradigm != "knn" {
        return Err(format!(
            "--paradigm {}: only knn (paradigm A) is built so far",
            a.paradigm
        ));
    }
    if a.episodes == 0 || a.k == 0 {
        return Err("--episodes and --k must be at least 1".into());
    }
    let tasks: Vec<Task> = a
        .tasks
        .iter()
        .map(|t| t.parse())
        .collect::<Result<_, _>>()?;
    let priors: Vec<PriorKind> = a
        .priors
        .iter()
        .map(|p| p.parse())
        .collect::<Result<_, _>>()?;
    let engine = open_engine(a.sim.model.as_deref(), &priors)?;
    let scene = SceneId::parse(&a.sim.scene)?;
    let mut world = SimWorld::new("task").map_err(|e| e.to_string())?;
    let b = vrb_learn::bench::SimBench {
        tasks,
        priors,
        episodes: a.episodes,
        k: a.k,
        out: a.out.clone(),
        scene,
        scene_name: a.sim.scene.clone(),
        seed: a.sim.seed,
        engine: engine.as_ref(),
    };
    let pb = ProgressBar::new_spinner();
    let t = vrb_learn::bench::bench_sim(&mut world, &b, &mut |m| pb.set_message(m.to_string()))
        .map_err(|e| e.to_string())?;
    pb.finish_and_clear();
    if a.json {
        println!(
            "{}",
            serde_json::json!({"episodes": t.episodes, "k": t.k, "paradigm": t.paradigm,
                               "features": t.features, "scene": t.scene, "table": t.rates(),
                               "cells": t.cells, "seconds": t.seconds})
        );
    } else {
        print!("{}", t.markdown());
        println!("({:.0} s)", t.seconds);
    }
    Ok(())
}
