//! `equirl sim …`: roll out and render the simulator.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use equirl_sim::{
    EnvConfig, ExpertPlanner, FingerModel, ObsView, Observation, PolicyInput, RandomPolicy,
    SimError, TaskKind, VecEnv, expert_policy, run_episodes,
};
use png::ColorType::{Grayscale as Gray, Rgb};

/// Simulator commands.
#[derive(Debug, Subcommand)]
pub enum SimCommand {
    /// Play episodes with a policy and print success rate, lengths, return and speed.
    Rollout(RolloutArgs),
    /// Play one episode and write its observations as 8-bit PNGs plus a montage (side view:
    /// a colour and a depth PNG per observation).
    Render(RenderArgs),
}

/// Which policy acts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PolicyKind {
    /// The scripted expert planner of the task.
    Expert,
    /// Uniform random actions in [-1, 1]^5.
    Random,
}

/// Environment options shared by the sim commands.
#[derive(Debug, Args)]
pub struct EnvArgs {
    /// Task: drawer_opening, block_in_bowl or block_stacking.
    #[arg(long)]
    pub task: String,
    /// Observation side H in pixels.
    #[arg(long, default_value_t = 128)]
    pub obs_size: usize,
    /// Rotation per unit dθ in radians; also accepts `pi/N`.
    #[arg(long, default_value = "pi/8", value_parser = parse_angle)]
    pub drot: f32,
    /// Finger model: dynamic (faithful) or kinematic (fast).
    #[arg(long, default_value = "dynamic")]
    pub finger_model: String,
}

impl EnvArgs {
    /// The validated environment configuration.
    pub fn config(&self) -> Result<EnvConfig> {
        let task: TaskKind = self.task.parse().context("--task")?;
        let finger_model: FingerModel = self.finger_model.parse().context("--finger-model")?;
        let config = EnvConfig {
            task,
            obs_size: self.obs_size,
            drot: self.drot,
            finger_model,
            ..EnvConfig::default()
        };
        config.validate().context("environment options")?;
        Ok(config)
    }
}

/// Parses a view name (`top-down`, `side`).
fn parse_view(s: &str) -> Result<ObsView, String> {
    s.parse().map_err(|e: SimError| e.to_string())
}

/// Parses radians, or `pi/N` / `pi`.
fn parse_angle(s: &str) -> Result<f32, String> {
    let pi = std::f32::consts::PI;
    let v = if s == "pi" {
        pi
    } else if let Some(d) = s.strip_prefix("pi/") {
        pi / d.parse::<f32>().map_err(|e| format!("{s:?}: {e}"))?
    } else {
        s.parse::<f32>()
            .map_err(|e| format!("{s:?}: expected radians or pi/N ({e})"))?
    };
    Ok(v)
}

/// Arguments of `sim rollout`.
#[derive(Debug, Args)]
pub struct RolloutArgs {
    /// The simulator options.
    #[command(flatten)]
    pub env: EnvArgs,
    /// Policy that acts.
    #[arg(long, value_enum, default_value = "expert")]
    pub policy: PolicyKind,
    /// Number of episodes (episode i is reset with seed + i).
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Base seed.
    #[arg(long, value_parser = crate::toml_u64(), default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (0: one per core); results do not depend on it.
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Print one JSON object instead: per episode its seed, length, discounted
    /// return, success and the XXH3-64 of its first and last observations'
    /// `2 × H × H` little-endian f32 bytes (to compare rollouts bit for bit).
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `sim render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// The simulator options.
    #[command(flatten)]
    pub env: EnvArgs,
    /// Reset seed.
    #[arg(long, value_parser = crate::toml_u64(), default_value_t = 0)]
    pub seed: u64,
    /// Expert steps to take after the reset (the episode may end earlier).
    #[arg(long, default_value_t = 4)]
    pub steps: usize,
    /// Camera: top-down (the gripper-centred heightmap) or side (the fixed RGB-D camera).
    #[arg(long, default_value = "top-down", value_parser = parse_view)]
    pub view: ObsView,
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs a sim subcommand.
pub fn run(cmd: SimCommand) -> Result<()> {
    match cmd {
        SimCommand::Rollout(args) => rollout(&args),
        SimCommand::Render(args) => render(&args),
    }
}

fn rollout(args: &RolloutArgs) -> Result<()> {
    let config = args.env.config()?;
    if args.episodes == 0 {
        bail!("--episodes 0: expected at least 1 episode");
    }
    let threads = equirl_sim::limits::resolve_threads(args.threads).context("--threads")?;
    equirl_sim::limits::check_memory(
        &format!("{} episode records", args.episodes),
        args.episodes as u128 * std::mem::size_of::<equirl_sim::Episode>() as u128,
    )?;
    let slots = threads.min(args.episodes);
    let mut envs = VecEnv::new(config.clone(), slots, threads).context("creating environments")?;
    let seeds: Vec<u64> = (0..args.episodes as u64)
        .map(|i| args.seed.wrapping_add(i))
        .collect();
    let bar = indicatif::ProgressBar::new(args.episodes as u64);
    let start = std::time::Instant::now();
    let episodes = match args.policy {
        PolicyKind::Expert => run_episodes(
            &mut envs,
            &seeds,
            args.json,
            expert_policy(&config, slots),
            |d, _| bar.set_position(d as u64),
        ),
        PolicyKind::Random => {
            // One generator per episode, seeded from the episode's seed, so the actions do
            // not depend on which slot plays it.
            let mut rngs: Vec<Option<RandomPolicy>> = vec![None; slots];
            let policy = |input: &PolicyInput<'_>| -> Result<_, SimError> {
                Ok(input
                    .slots
                    .iter()
                    .zip(&input.envs)
                    .zip(input.episodes)
                    .map(|((&k, env), &e)| {
                        if env.episode_step() == 0 || rngs[k].is_none() {
                            rngs[k] = Some(RandomPolicy::new(seeds[e] ^ 0x5_eed0_fac7_10e5));
                        }
                        rngs[k].as_mut().expect("set above").act()
                    })
                    .collect())
            };
            run_episodes(&mut envs, &seeds, args.json, policy, |d, _| {
                bar.set_position(d as u64)
            })
        }
    }
    .context("rolling out")?;
    let seconds = start.elapsed().as_secs_f64();
    bar.finish_and_clear();
    if args.json {
        let digest = |o: Option<&equirl_sim::Observation>| {
            o.map(|o| {
                let bytes: Vec<u8> = o
                    .to_channels()
                    .iter()
                    .flat_map(|v| v.to_le_bytes())
                    .collect();
                equirl_data::checksum::FileDigest::of(&bytes).xxh3
            })
        };
        let list: Vec<serde_json::Value> = episodes
            .iter()
            .map(|e| {
                serde_json::json!({
                    "seed": e.seed,
                    "length": e.len(),
                    "return": e.discounted_return(0.99),
                    "success": e.terminated,
                    "first_obs_xxh3": digest(e.observations.first()),
                    "last_obs_xxh3": digest(e.observations.last()),
                })
            })
            .collect();
        let out = serde_json::json!({
            "task": config.task.to_string(),
            "obs_size": config.obs_size,
            "policy": format!("{:?}", args.policy).to_lowercase(),
            "episodes": list,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    let n = episodes.len() as f64;
    let successes = episodes.iter().filter(|e| e.terminated).count();
    let mut lengths: Vec<usize> = episodes.iter().map(|e| e.len()).collect();
    lengths.sort_unstable();
    let total_steps: usize = lengths.iter().sum();
    let median = if lengths.len() % 2 == 1 {
        lengths[lengths.len() / 2] as f64
    } else {
        0.5 * (lengths[lengths.len() / 2 - 1] + lengths[lengths.len() / 2]) as f64
    };
    let mean_return = episodes
        .iter()
        .map(|e| e.discounted_return(0.99))
        .sum::<f64>()
        / n;
    println!(
        "task {} | policy {:?} | drot {:.4} rad | {} px | {} fingers | seed {}",
        config.task, args.policy, config.drot, config.obs_size, config.finger_model, args.seed
    );
    println!(
        "success rate          {:.3} ({successes}/{})",
        successes as f64 / n,
        episodes.len()
    );
    println!(
        "episode length        mean {:.2}, median {median}",
        total_steps as f64 / n
    );
    println!("discounted return     mean {mean_return:.3} (gamma 0.99)");
    println!(
        "env steps/s           {:.0} ({} steps in {seconds:.2} s on {threads} threads)",
        total_steps as f64 / seconds,
        total_steps
    );
    Ok(())
}

fn render(args: &RenderArgs) -> Result<()> {
    let config = EnvConfig {
        view: args.view,
        ..args.env.config()?
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut env = equirl_sim::Env::new(config.clone())?;
    let mut planner = ExpertPlanner::for_env(&env);
    let (obs, _) = env.reset(Some(args.seed));
    let mut frames = vec![obs];
    for _ in 0..args.steps {
        let step = env
            .step(&planner.act(&env))
            .context("stepping the expert")?;
        frames.push(step.obs);
        if step.terminated || step.truncated {
            break;
        }
    }
    let task = config.task;
    match config.view {
        ObsView::TopDown => {
            let images: Vec<Vec<u8>> = frames.iter().map(Observation::depth_u8).collect();
            for (i, image) in images.iter().enumerate() {
                let path = args.out.join(format!("{task}_step{i:03}.png"));
                write_png(&path, config.obs_size, config.obs_size, Gray, image)?;
            }
            let (w, h, montage) = montage(&images, config.obs_size, 1);
            let path = args.out.join(format!("{task}_montage.png"));
            write_png(&path, w, h, Gray, &montage)?;
        }
        ObsView::Side => {
            let (near, far) = depth_range(&frames);
            let colour: Vec<Vec<u8>> = frames.iter().map(rgb_u8).collect();
            for (i, (f, image)) in frames.iter().zip(&colour).enumerate() {
                let stem = format!("{task}_side_step{i:03}");
                let (s, path) = (f.size, args.out.join(format!("{stem}_rgb.png")));
                write_png(&path, s, s, Rgb, image)?;
                let path = args.out.join(format!("{stem}_depth.png"));
                write_png(&path, s, s, Gray, &depth_gray(&f.depth, near, far))?;
            }
            let (w, h, montage) = montage(&colour, config.obs_size, 3);
            let path = args.out.join(format!("{task}_side_montage.png"));
            write_png(&path, w, h, Rgb, &montage)?;
            println!(
                "depth PNGs: white = {near:.3} m, black = {far:.3} m along the optical axis \
                 (linear; the episode's nearest and farthest depths)"
            );
        }
    }
    println!(
        "wrote {} {} observations and a montage to {}",
        frames.len(),
        config.view,
        args.out.display()
    );
    Ok(())
}

/// The nearest and farthest depth over the frames (for a common grey scale).
fn depth_range(frames: &[Observation]) -> (f32, f32) {
    let all = frames.iter().flat_map(|f| f.depth.iter().copied());
    let (lo, hi) = all.fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), d| {
        (lo.min(d), hi.max(d))
    });
    (lo, hi.max(lo + 1e-6))
}

/// Depths as 8-bit grey, `near` white to `far` black.
fn depth_gray(depth: &[f32], near: f32, far: f32) -> Vec<u8> {
    depth
        .iter()
        .map(|&d| (255.0 * (far - d) / (far - near)).round().clamp(0.0, 255.0) as u8)
        .collect()
}

/// A side-view observation's colour as interleaved 8-bit RGB.
fn rgb_u8(f: &Observation) -> Vec<u8> {
    let n = f.size * f.size;
    let rgb = f
        .rgb
        .as_deref()
        .expect("a side-view observation has colour");
    (0..3 * n)
        .map(|k| (rgb[(k % 3) * n + k / 3] * 255.0).round().clamp(0.0, 255.0) as u8)
        .collect()
}

/// Tiles `size × size` images of `channels` interleaved bytes per pixel in a grid with 2 px
/// white gaps.
fn montage(images: &[Vec<u8>], size: usize, channels: usize) -> (usize, usize, Vec<u8>) {
    let s = size;
    let cols = (images.len() as f64).sqrt().ceil() as usize;
    let rows = images.len().div_ceil(cols);
    let gap = 2;
    let (w, h) = (cols * s + (cols - 1) * gap, rows * s + (rows - 1) * gap);
    let mut out = vec![255u8; w * h * channels];
    for (i, image) in images.iter().enumerate() {
        let (r0, c0) = ((i / cols) * (s + gap), (i % cols) * (s + gap));
        for (r, line) in image.chunks(s * channels).enumerate() {
            let at = ((r0 + r) * w + c0) * channels;
            out[at..at + s * channels].copy_from_slice(line);
        }
    }
    (w, h, out)
}

/// Writes an 8-bit PNG (grey or RGB) atomically (NAME.tmp, then rename).
fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    color: png::ColorType,
    pixels: &[u8],
) -> Result<()> {
    let tmp = path.with_extension("png.tmp");
    let file =
        std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width as u32, height as u32);
    encoder.set_color(color);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder
        .write_header()
        .with_context(|| format!("writing {}", tmp.display()))?;
    writer
        .write_image_data(pixels)
        .with_context(|| format!("writing {}", tmp.display()))?;
    writer
        .finish()
        .with_context(|| format!("finishing {}", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))?;
    Ok(())
}
