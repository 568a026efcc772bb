//! `equirl nets` (every network of an algorithm: size and measured
//! equivariance) and `equirl bench agents` (cost of one update).

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use equirl_agents::bench::{
    UpdateBench, UpdateTiming, bench_update, best, load_average, matmul_gflops,
};
use equirl_agents::config::{AlgoKind, GroupKind, NetKind, RunConfig, load_config};
use equirl_agents::nets::NetShape;
use equirl_agents::nets::check::{
    NetworkReport, check_group, initial_actor, network_reports_for, worst_error,
};
use equirl_agents::nets::latent::latent_symmetry_gap;
use equirl_nn::CheckOptions;

/// An algorithm on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum AlgoArg {
    /// Conservative Q-Learning.
    Cql,
    /// Implicit Q-Learning.
    Iql,
    /// Behaviour cloning.
    Bc,
}

impl From<AlgoArg> for AlgoKind {
    fn from(a: AlgoArg) -> Self {
        match a {
            AlgoArg::Cql => AlgoKind::Cql,
            AlgoArg::Iql => AlgoKind::Iql,
            AlgoArg::Bc => AlgoKind::Bc,
        }
    }
}

/// A network kind on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum KindArg {
    /// Steerable C_N or D_N networks.
    Equivariant,
    /// Plain CNNs.
    Cnn,
}

impl From<KindArg> for NetKind {
    fn from(k: KindArg) -> Self {
        match k {
            KindArg::Equivariant => NetKind::Equivariant,
            KindArg::Cnn => NetKind::Cnn,
        }
    }
}

fn kind_name(kind: NetKind) -> &'static str {
    match kind {
        NetKind::Equivariant => "equivariant",
        NetKind::Cnn => "cnn",
    }
}

/// Arguments of `nets`.
#[derive(Debug, Args)]
pub struct NetsArgs {
    /// Preset (paper, cpu, tiny) or path to a TOML config.
    #[arg(long, default_value = "paper")]
    pub preset: String,
    /// Algorithm whose networks are shown (default: the preset's `algo`).
    #[arg(long, value_enum)]
    pub algo: Option<AlgoArg>,
    /// Override a config key, e.g. `--set nets.critic=cnn` (repeatable, applied last).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// States per equivariance check (at least 2: the spread is taken over them).
    #[arg(long, default_value_t = 4)]
    pub batch: usize,
    /// Seed of the check's random inputs (the networks use the config's seed).
    #[arg(long, value_parser = crate::toml_u64(), default_value_t = 0)]
    pub check_seed: u64,
    /// Where the networks run.
    #[command(flatten)]
    pub device: crate::DeviceArg,
    /// Symmetry group of the equivariant networks, `C<N>` or `D<N>` (e.g. C8,
    /// D4): sets `nets.group` and `nets.group_order` before any `--set`.
    #[arg(long, value_name = "GROUP")]
    pub group: Option<String>,
    /// Observation channels the networks are built for (default: the run's, 2
    /// for the top-down view; the side view has 5: R, G, B, depth, holding flag).
    #[arg(long, value_name = "C")]
    pub in_channels: Option<usize>,
}

/// The `nets.group` / `nets.group_order` overrides for a `C<N>` or `D<N>` name.
fn group_overrides(name: &str) -> Result<[String; 2]> {
    let group: equirl_nn::Group = name.parse().context("--group")?;
    let kind = if group.has_flips() {
        GroupKind::Dihedral
    } else {
        GroupKind::Cyclic
    };
    Ok([
        format!("nets.group={}", kind.name()),
        format!("nets.group_order={}", group.rotation_order()),
    ])
}

/// Prints each network of the algorithm with its parameter count and its
/// equivariance error at 90° and 45° (and, for D_N networks, the worst over
/// the grid-aligned mirrors), then the error of every element of the check
/// group (C8, or D8 for D_N networks, so every element of C4, C8 and D4).
pub fn nets(args: &NetsArgs) -> Result<()> {
    let mut overrides = Vec::new();
    if let Some(a) = args.algo {
        overrides.push(format!("algo={}", AlgoKind::from(a).name()));
    }
    if let Some(g) = &args.group {
        overrides.extend(group_overrides(g)?);
    }
    overrides.extend(args.set.iter().cloned());
    let cfg = load_config(&args.preset, &overrides).context("--preset / --set")?;
    let mut shape = NetShape::of_run(&cfg);
    if let Some(c) = args.in_channels {
        if c == 0 {
            anyhow::bail!("--in-channels: at least 1 channel");
        }
        shape = shape.with_in_channels(c);
    }
    let options = CheckOptions {
        batch: args.batch.max(2),
        seed: args.check_seed,
        ..CheckOptions::default()
    };
    let reports = network_reports_for(&cfg, shape, &options, &args.device.device())
        .context("building and checking the networks")?;
    let check = check_group(shape.group);
    println!(
        "{} networks: preset {}, H {}, {} input channels, n_hidden {}, group {} (seed {})",
        cfg.algo.name(),
        args.preset,
        shape.obs_size,
        shape.in_channels,
        cfg.nets.n_hidden,
        shape.group,
        cfg.seed
    );
    println!(
        "error = max|f(g·x) − g·f(x)| / max|g·f(x)| over {} inputs, g in {check}; \"vs spread\": \
         the same with every output minus its batch mean (so a constant part cannot hide the \
         error); 90°{}: random inputs, exact pixel permutation; 45°: smooth disk-faded inputs, \
         bilinear rotation",
        options.batch,
        if check.has_flips() {
            " and mirrors (columns reversed, after a rotation by a multiple of 90°)"
        } else {
            ""
        }
    );
    let mirrors = check.has_flips();
    // The mirrors after a multiple of 90° (exact); those after 45° err as
    // the 45° rotation does (the mirror itself is exact): see per element.
    let mirror_head = if mirrors {
        format!(" {:>10} {:>14}", "mirrors", "mirrors spread")
    } else {
        String::new()
    };
    println!(
        "{:<13} {:<12} {:>10} {:>10} {:>10} {:>11} {:>11}{mirror_head}  output checked",
        "network", "kind", "params", "90°", "45°", "90° spread", "45° spread"
    );
    for r in &reports {
        let mirror_cols = if mirrors {
            let worst = |report| worst_error(report, true, true).unwrap_or(f64::NAN);
            format!(" {:>10.2e} {:>14.2e}", worst(&r.report), worst(&r.spread))
        } else {
            String::new()
        };
        println!(
            "{:<13} {:<12} {:>10} {:>10.2e} {:>10.2e} {:>11.2e} {:>11.2e}{mirror_cols}  {}",
            r.role,
            kind_name(r.kind),
            r.params,
            r.error_at(90).max_rel,
            r.error_at(45).max_rel,
            r.spread_error_at(90).max_rel,
            r.spread_error_at(45).max_rel,
            r.checked
        );
    }
    print_elements(&reports);
    if shape.in_channels == cfg.env.view.channels() {
        print_latent_gap(&cfg, shape, args, &options)?;
    }
    Ok(())
}

/// The actor's gap between the turned scene's observation and the turned
/// output ([`latent_symmetry_gap`]), on `options.batch` scenes of the run's
/// task and view: reported, not asserted — in the side view it is what the
/// networks must learn, not what they are built with.
fn print_latent_gap(
    cfg: &RunConfig,
    shape: NetShape,
    args: &NetsArgs,
    options: &CheckOptions,
) -> Result<()> {
    let device = args.device.device();
    let actor = initial_actor(cfg, shape, &device).context("building the actor")?;
    let seeds: Vec<u64> = (0..options.batch as u64)
        .map(|i| args.check_seed + i)
        .collect();
    let gaps = latent_symmetry_gap(&actor, cfg, &seeds, &device)
        .context("measuring the latent-symmetry gap")?;
    println!(
        "latent-symmetry gap ({} view, {}): the scene turned about the gripper, not the image: \
         max|π(obs(g·s)) − g·π(obs(s))| of the actor's mean over {} scenes (reset seeds {}..={}), \
         vs outputs / vs spread{}",
        cfg.env.view.name(),
        cfg.env.task.name(),
        seeds.len(),
        seeds[0],
        seeds[seeds.len() - 1],
        if cfg.env.view.is_top_down() {
            "; top-down the turned scene is the turned image, so an equivariant actor's gap \
             is rounding"
        } else {
            "; the camera is fixed in the world, so no network is built to close this gap"
        }
    );
    for g in &gaps {
        println!(
            "  scene turned {:>3}°: {:.2e} / {:.2e}",
            g.degrees, g.max_rel, g.spread_rel
        );
    }
    Ok(())
}

/// One row per element of the check group, one column per network: the
/// error relative to the outputs / to their spread.
fn print_elements(reports: &[NetworkReport]) {
    let Some(first) = reports.first() else {
        return;
    };
    println!(
        "per element (flip·rotK: rotate by K·45°, then mirror x ↦ −x), error vs outputs / vs spread:"
    );
    let mut head = format!("{:<12} {:>6} {:<6}", "element", "angle", "grid");
    for r in reports {
        head.push_str(&format!(" {:>21}", r.role));
    }
    println!("{head}");
    for (i, e) in first.report.errors.iter().enumerate() {
        let mut row = format!(
            "{:<12} {:>5.0}° {:<6}",
            e.element.to_string(),
            first.group().angle(e.element).to_degrees(),
            if e.exact { "exact" } else { "interp" }
        );
        for r in reports {
            let (a, b) = (&r.report.errors[i], &r.spread.errors[i]);
            debug_assert_eq!(a.element, e.element);
            row.push_str(&format!(" {:>10.2e}/{:<10.2e}", a.max_rel, b.max_rel));
        }
        println!("{}", row.trim_end());
    }
}

/// Arguments of `bench agents`.
#[derive(Debug, Args)]
pub struct AgentsBenchArgs {
    /// Presets to measure (names or TOML paths), comma separated.
    #[arg(long, value_delimiter = ',', default_value = "paper,cpu")]
    pub preset: Vec<String>,
    /// Algorithms, comma separated.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "cql,iql,bc")]
    pub algo: Vec<AlgoArg>,
    /// Network kinds (applied to actor, critic and value), comma separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "equivariant,cnn"
    )]
    pub kind: Vec<KindArg>,
    /// Timed updates per configuration, after one warm-up update.
    #[arg(long, default_value_t = 3)]
    pub updates: usize,
    /// Override a config key for every configuration (repeatable, applied last),
    /// e.g. `--set nets.critic=cnn` for an ablation.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Where the networks run.
    #[command(flatten)]
    pub device: crate::DeviceArg,
}

/// Measures and prints updates/s, wall and CPU seconds and GFLOP/s per configuration.
pub fn bench_agents(args: &AgentsBenchArgs) -> Result<()> {
    let device = args.device.device();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "one update = the algorithm's full update (every loss, backward, Adam steps, target \
         update) on a fixed synthetic batch; 1 warm-up excluded, then {} timed; {threads} hardware \
         threads; load average at start {}",
        args.updates.max(1),
        fmt_load(load_average())
    );
    println!(
        "FLOPs: convolutions and linear layers (multiply–add = 2) plus steerable filter \
         expansion; backward = 2× forward (1× for the input layer and the expansion)"
    );
    println!(
        "wall: each update read back before the next (its latency); queued s/up (GPU only): \
         the same number of updates queued back to back and read at the end, as a GPU \
         training loop runs them (docs/gpu.md)"
    );
    println!(
        "device: {} ({})",
        args.device.spec,
        equirl_agents::device::device_label(&device)
    );
    let (wall, cpu) = matmul_gflops(2048, 3, &device).context("measuring the matmul rate")?;
    println!(
        "backend ceiling: a 2048 × 2048 matmul runs at {wall:.1} GFLOP/s ({cpu:.1} GFLOP per \
         CPU-s) on this device"
    );
    println!(
        "{:<6} {:<4} {:<12} {:>10} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8} {:>8} {:>8} {:>10} {:>7}",
        "preset",
        "algo",
        "kind",
        "params",
        "GFLOP/up",
        "wall med",
        "wall min",
        "CPU med",
        "CPU min",
        "upd/s",
        "GFLOP/s",
        "/CPU-s",
        "queued s/up",
        "load1"
    );
    for preset in &args.preset {
        for &algo in &args.algo {
            for &kind in &args.kind {
                let bench = UpdateBench {
                    preset: preset.clone(),
                    algo: algo.into(),
                    kind: kind.into(),
                    updates: args.updates,
                    overrides: args.set.clone(),
                };
                let t = bench_update(&bench, &device).with_context(|| {
                    format!(
                        "benchmarking {} {} on preset {preset}",
                        bench.algo.name(),
                        kind_name(bench.kind)
                    )
                })?;
                print_row(&t);
            }
        }
    }
    Ok(())
}

fn fmt_load(load: Option<[f64; 3]>) -> String {
    load.map_or("unknown".into(), |[a, b, c]| {
        format!("{a:.2} {b:.2} {c:.2}")
    })
}

fn print_row(t: &UpdateTiming) {
    let preset = std::path::Path::new(&t.bench.preset)
        .file_stem()
        .map_or(t.bench.preset.clone(), |s| s.to_string_lossy().into_owned());
    println!(
        "{:<6} {:<4} {:<12} {:>10} {:>9.1} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>8.3} {:>8.1} {:>8.1} {:>10} {:>7}",
        preset,
        t.bench.algo.name(),
        kind_name(t.bench.kind),
        t.params,
        t.flops / 1e9,
        t.wall_median(),
        best(&t.wall_secs),
        t.cpu_median(),
        best(&t.cpu_secs),
        t.updates_per_sec(),
        t.gflops(),
        t.gflops_per_cpu_sec(),
        t.queued_secs.map_or("-".into(), |s| format!("{s:.4}")),
        t.load_average
            .map_or("?".into(), |l| format!("{:.2}", l[0]))
    );
}

#[cfg(test)]
mod tests {
    /// The real entry point on the tiny preset, and the errors a user would meet.
    #[test]
    fn nets_and_bench_agents_through_the_cli() {
        for algo in ["cql", "iql", "bc"] {
            crate::run(["equirl", "nets", "--preset", "tiny", "--algo", algo]).unwrap();
        }
        crate::run([
            "equirl",
            "nets",
            "--preset",
            "tiny",
            "--set",
            "nets.actor=cnn",
        ])
        .unwrap();
        let fails = |set: &str| {
            let args = ["equirl", "nets", "--preset", "tiny", "--set", set];
            format!("{:#}", crate::run(args).unwrap_err())
        };
        let err = fails("nets.group_order=2");
        assert!(
            err.contains("(dx, dy)") && err.contains("C_N with N ≥ 3"),
            "{err}"
        );
        let err = fails("nets.actr=cnn");
        assert!(err.contains("nets.actr"), "{err}");
        // D4 (the side-view experiment) with 5 input channels, by either spelling.
        crate::run([
            "equirl",
            "nets",
            "--preset",
            "tiny",
            "--algo",
            "iql",
            "--group",
            "D4",
            "--in-channels",
            "5",
        ])
        .unwrap();
        crate::run([
            "equirl",
            "nets",
            "--preset",
            "tiny",
            "--algo",
            "bc",
            "--set",
            "nets.group=dihedral",
            "--set",
            "nets.group_order=4",
        ])
        .unwrap();
        let err = fails("nets.group=D4");
        assert!(
            err.contains("`D4`") && err.contains("dihedral") && err.contains("group_order = 4"),
            "{err}"
        );
        let args = ["equirl", "nets", "--preset", "tiny", "--group", "X4"];
        let err = format!("{:#}", crate::run(args).unwrap_err());
        assert!(err.contains("--group") && err.contains("X4"), "{err}");
        crate::run([
            "equirl",
            "bench",
            "agents",
            "--preset",
            "tiny",
            "--algo",
            "iql,bc",
            "--kind",
            "equivariant",
            "--updates",
            "1",
        ])
        .unwrap();
        assert!(crate::run(["equirl", "bench", "agents", "--algo", "sac"]).is_err());
    }
}
