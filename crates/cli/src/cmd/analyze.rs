//! `equirl analyze critic`: the invariant-critic analysis (SPEC §6, the
//! paper's appendix) for one or more checkpoints — ΔQ = Q(g·s, g·a) − Q(s, a)
//! per rotation angle, mean ± std over the dataset's transitions — as a CSV
//! and a PNG/SVG plot with one band per checkpoint. The computation is
//! `equirl_experiments::analysis`. `equirl analyze actor` prints how closely a
//! greedy policy reproduces its dataset's actions, per action component.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use burn::tensor::Device;
use clap::{Args, Subcommand};
use equirl_agents::io::write_atomic;
use equirl_agents::load_checkpoint;
use equirl_agents::nets::latent::latent_symmetry_gap;
use equirl_agents::run::{RUN_FILE, RunOrigin};
use equirl_data::minari::{Expect, read_dataset};
use equirl_experiments::analysis::{
    ACTION_NAMES, AnalysisSettings, CriticAnalysis, actor_fit, critic_rotation_analysis,
};
use equirl_experiments::sweep::infer_variant;

use super::eval::checkpoint_dir;
use crate::report::csv_field;
use crate::report::plot::{Band, Figure, write_figure};

/// Analyses of trained agents.
#[derive(Debug, Subcommand)]
pub enum AnalyzeCommand {
    /// ΔQ of rotated dataset (s, a) per angle, for each critic given.
    Critic(CriticArgs),
    /// Greedy action vs dataset action, per component, for each actor given.
    Actor(ActorArgs),
    /// The latent-symmetry gap of each trained actor given: its mean on a
    /// scene turned about the gripper against its turned mean.
    Latent(LatentArgs),
}

/// Arguments of `analyze latent`.
#[derive(Debug, Args)]
pub struct LatentArgs {
    /// A run directory, its `best` folder or a checkpoint folder (repeatable).
    #[arg(long, required = true)]
    pub checkpoint: Vec<PathBuf>,
    /// Scenes (reset seeds --seed, --seed + 1, …) of each run's task and view.
    #[arg(long, default_value_t = 16)]
    pub scenes: usize,
    /// The first scene's reset seed (away from the evaluation seeds by default).
    #[arg(long, default_value_t = 5_000_000)]
    pub seed: u64,
}

/// Arguments of `analyze actor`.
#[derive(Debug, Args)]
pub struct ActorArgs {
    /// A run directory, its `best` folder or a checkpoint folder (repeatable).
    #[arg(long, required = true)]
    pub checkpoint: Vec<PathBuf>,
    /// Dataset whose actions are compared (default: each run's training dataset).
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Print one JSON object per checkpoint instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `analyze critic`.
#[derive(Debug, Args)]
pub struct CriticArgs {
    /// A run directory, its `best` folder or a checkpoint folder (repeatable:
    /// e.g. an invariant and a CNN critic). CQL and IQL agents have critics.
    #[arg(long, required = true)]
    pub checkpoint: Vec<PathBuf>,
    /// Legend labels, one per --checkpoint (default: the paper's column name of each run).
    #[arg(long)]
    pub label: Vec<String>,
    /// Dataset whose (s, a) are rotated (default: the first run's training dataset).
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Angles over [0, 2π) (paper: 128).
    #[arg(long, default_value_t = 128)]
    pub angles: usize,
    /// Use at most this many transitions, evenly spaced (default: all, as the paper).
    #[arg(long)]
    pub max_transitions: Option<usize>,
    /// (state, action) rows per critic forward.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Worker threads (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Output folder: critic_analysis.csv, critic_analysis.png and .svg.
    #[arg(long)]
    pub out: PathBuf,
    /// Where the networks run.
    #[command(flatten)]
    pub device: crate::DeviceArg,
}

/// Runs `equirl analyze …`.
pub fn run(cmd: AnalyzeCommand) -> Result<()> {
    match cmd {
        AnalyzeCommand::Critic(a) => critic(&a),
        AnalyzeCommand::Actor(a) => actor(&a),
        AnalyzeCommand::Latent(a) => latent(&a),
    }
}

/// One line per checkpoint: the gap at the scene's 90°, 180° and 270° turns,
/// relative to the outputs / to their spread over the scenes
/// ([`equirl_agents::nets::latent`]). Freshly built nets: `equirl nets`.
fn latent(args: &LatentArgs) -> Result<()> {
    let device = Device::flex();
    let seeds: Vec<u64> = (0..args.scenes as u64).map(|i| args.seed + i).collect();
    println!(
        "latent-symmetry gap of trained actors: max|π(obs(g·s)) − g·π(obs(s))| of the mean, g the \
         scene turned about the gripper, over {} scenes (reset seeds {}..), vs outputs / vs spread",
        seeds.len(),
        args.seed
    );
    println!(
        "{:<56} {:<8} {:<11} {:>19} {:>19} {:>19}",
        "checkpoint", "view", "actor", "90°", "180°", "270°"
    );
    for path in &args.checkpoint {
        let dir = checkpoint_dir(path)?;
        let loaded = load_checkpoint(&dir, &device)
            .with_context(|| format!("loading the checkpoint {}", dir.display()))?;
        let gaps = latent_symmetry_gap(loaded.agent.actor(), &loaded.config, &seeds, &device)
            .with_context(|| format!("measuring the latent gap of {}", dir.display()))?;
        let cells: String = gaps
            .iter()
            .map(|g| {
                format!(
                    " {:>19}",
                    format!("{:.2e} / {:.2e}", g.max_rel, g.spread_rel)
                )
            })
            .collect();
        println!(
            "{:<56} {:<8} {:<11}{cells}",
            dir.display(),
            loaded.config.env.view.name(),
            format!("{:?}", loaded.agent.actor().kind()).to_lowercase(),
        );
    }
    Ok(())
}

/// The run directory a checkpoint folder belongs to (the nearest ancestor with run.json).
fn run_dir_of(checkpoint: &Path) -> Option<PathBuf> {
    checkpoint
        .ancestors()
        .find(|d| d.join(RUN_FILE).is_file())
        .map(Path::to_path_buf)
}

/// The dataset a checkpoint was trained on, unless `given`.
fn dataset_of(dir: &Path, given: Option<&PathBuf>) -> Result<PathBuf> {
    match given {
        Some(p) => Ok(p.clone()),
        None => {
            let run = run_dir_of(dir).with_context(|| {
                format!(
                    "{} is not inside a run directory; pass --dataset",
                    dir.display()
                )
            })?;
            Ok(RunOrigin::read(&run)?.dataset_path())
        }
    }
}

/// The header of the critic's gripper-preference columns of `analyze actor`.
const CRITIC_COLUMNS: &str = "critic prefers the expert's p: at data a / at greedy a / local \
     slope (same, where the actor's p is wrong)";

fn actor(args: &ActorArgs) -> Result<()> {
    let device = Device::flex();
    if !args.json {
        println!(
            "{:<48} {:>6} {}  {:>8} {:>7}  {CRITIC_COLUMNS}",
            "checkpoint",
            "trans.",
            ACTION_NAMES
                .map(|n| format!("{:>7}", format!("MSE {n}")))
                .join(" "),
            "MSE mean",
            "p sign",
        );
    }
    // Runs of one sweep cell share a dataset: read each one once.
    let mut datasets: Vec<(PathBuf, equirl_data::Dataset)> = Vec::new();
    for path in &args.checkpoint {
        let dir = checkpoint_dir(path)?;
        let dataset_path = dataset_of(&dir, args.dataset.as_ref())?;
        let i = match datasets.iter().position(|(p, _)| *p == dataset_path) {
            Some(i) => i,
            None => {
                let d = read_dataset(&dataset_path, &Expect::default())
                    .with_context(|| format!("reading the dataset {}", dataset_path.display()))?;
                datasets.push((dataset_path.clone(), d));
                datasets.len() - 1
            }
        };
        let dataset = &datasets[i].1;
        let loaded = load_checkpoint(&dir, &device)
            .with_context(|| format!("loading the checkpoint {}", dir.display()))?;
        let fit = actor_fit(&loaded.agent.policy(), loaded.agent.critic(), dataset, 64)
            .with_context(|| format!("scoring the actor of {}", dir.display()))?;
        if args.json {
            let mut v = serde_json::to_value(&fit)?;
            v["checkpoint"] = serde_json::Value::String(dir.display().to_string());
            v["dataset"] = serde_json::Value::String(dataset_path.display().to_string());
            println!("{v}");
        } else {
            let percent = |f: Option<f64>| f.map_or("-".into(), |f| format!("{:.1}%", 100.0 * f));
            let critic = fit.gripper_critic.as_ref().map_or("-".into(), |c| {
                let cmp = [c.at_data_action, c.at_greedy_action, c.local_slope];
                format!(
                    "{} ({} of {})",
                    cmp.map(|f| percent(Some(f.all))).join(" / "),
                    cmp.map(|f| percent(f.where_actor_wrong)).join(" / "),
                    c.actor_wrong
                )
            });
            println!(
                "{:<48} {:>6} {}  {:>8.4} {:>6.1}%  {critic}",
                dir.display(),
                fit.transitions,
                fit.mse.map(|m| format!("{m:>7.4}")).join(" "),
                fit.mean_mse(),
                100.0 * fit.p_sign_agreement
            );
        }
    }
    Ok(())
}

fn critic(args: &CriticArgs) -> Result<()> {
    if !args.label.is_empty() && args.label.len() != args.checkpoint.len() {
        bail!(
            "{} --label for {} --checkpoint: give one label per checkpoint or none",
            args.label.len(),
            args.checkpoint.len()
        );
    }
    let dirs: Vec<PathBuf> = args
        .checkpoint
        .iter()
        .map(|p| checkpoint_dir(p))
        .collect::<Result<_>>()?;
    let dataset_path = dataset_of(&dirs[0], args.dataset.as_ref())?;
    let dataset = read_dataset(&dataset_path, &Expect::default())
        .with_context(|| format!("reading the dataset {}", dataset_path.display()))?;
    let threads = equirl_sim::limits::resolve_threads(args.threads).context("--threads")?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("starting the worker threads")?;
    let settings = AnalysisSettings {
        angles: args.angles,
        max_transitions: args.max_transitions,
        rows_per_forward: args.batch,
    };
    let device = args.device.device();
    let mut results: Vec<(String, String, CriticAnalysis)> = Vec::new();
    for (i, dir) in dirs.iter().enumerate() {
        let loaded = load_checkpoint(dir, &device)
            .with_context(|| format!("loading the checkpoint {}", dir.display()))?;
        let Some(critic) = loaded.agent.critic() else {
            bail!(
                "{} is a {} agent, which has no critic (the analysis needs CQL or IQL)",
                dir.display(),
                loaded.config.algo.name()
            );
        };
        let (name, label) = infer_variant(&loaded.config);
        let label = args.label.get(i).cloned().unwrap_or(label);
        let bar = indicatif::ProgressBar::new(0);
        if let Ok(style) = indicatif::ProgressStyle::with_template(
            "{msg} {bar:30} {pos}/{len} rows [{elapsed_precise} < {eta_precise}]",
        ) {
            bar.set_style(style);
        }
        bar.set_message(label.clone());
        let analysis = pool
            .install(|| {
                critic_rotation_analysis(critic, &dataset, &settings, |done, total| {
                    bar.set_length(total as u64);
                    bar.set_position(done as u64);
                })
            })
            .with_context(|| format!("analysing the critic of {}", dir.display()))?;
        bar.finish_and_clear();
        let quarter = analysis.angles.len() / 4;
        println!(
            "{label} ({}): {} transitions, Q {:.4} ± {:.4}; ΔQ at 90°: {}, max |mean ΔQ| {:.4}, \
             max std {:.4}",
            dir.display(),
            analysis.transitions,
            analysis.q_mean,
            analysis.q_std,
            if analysis.angles.len() % 4 == 0 {
                format!(
                    "{:.2e} ± {:.2e}",
                    analysis.mean[quarter], analysis.std[quarter]
                )
            } else {
                "- (angles not a multiple of 4)".into()
            },
            analysis.mean.iter().fold(0.0f64, |m, v| m.max(v.abs())),
            analysis.std.iter().fold(0.0f64, |m, v| m.max(*v)),
        );
        results.push((name, label, analysis));
    }

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let csv_path = args.out.join("critic_analysis.csv");
    write_atomic(&csv_path, analysis_csv(&results).as_bytes())?;
    let fig = Figure {
        title: format!(
            "ΔQ = Q(g·s, g·a) − Q(s, a) over {} transitions",
            results[0].2.transitions
        ),
        x_label: "rotation angle (degrees)".into(),
        y_label: "ΔQ (mean ± std)".into(),
        bands: results
            .iter()
            .map(|(_, label, a)| Band {
                label: label.clone(),
                x: a.angles.iter().map(|t| t.to_degrees()).collect(),
                mean: a.mean.clone(),
                std: a.std.clone(),
            })
            .collect(),
        y_include: vec![0.0],
    };
    let (png, svg) = write_figure(&fig, &args.out.join("critic_analysis"))?;
    println!(
        "wrote {}, {} and {}",
        csv_path.display(),
        png.display(),
        svg.display()
    );
    Ok(())
}

/// `angle_rad,angle_deg,<label> mean,<label> std,…`, one line per angle.
fn analysis_csv(results: &[(String, String, CriticAnalysis)]) -> String {
    let mut s = String::from("angle_rad,angle_deg");
    for (_, label, _) in results {
        let _ = write!(
            s,
            ",{},{}",
            csv_field(&format!("{label} mean")),
            csv_field(&format!("{label} std"))
        );
    }
    s.push('\n');
    for (k, theta) in results[0].2.angles.iter().enumerate() {
        let _ = write!(s, "{theta},{}", theta.to_degrees());
        for (_, _, a) in results {
            let _ = write!(s, ",{},{}", a.mean[k], a.std[k]);
        }
        s.push('\n');
    }
    s
}
