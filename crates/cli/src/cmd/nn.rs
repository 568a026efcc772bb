//! `equirl nn …`: inspect equivariant layers without writing code.

use anyhow::{Context, Result};
use burn::module::Module;
use burn::tensor::Device;
use clap::{Args, Subcommand};
use equirl_nn::bench::{
    encoder_conv_layers, time_conv_kernels, time_encoder, time_paper_actor_build,
};
use equirl_nn::{CheckOptions, GSpace, Group, R2ConvConfig, check_equivariance};

/// Equivariant-layer commands.
#[derive(Debug, Subcommand)]
pub enum NnCommand {
    /// Build one R2Conv and print its parameter count, basis sizes and measured equivariance errors.
    Conv(ConvArgs),
}

/// Arguments of `nn conv`.
#[derive(Debug, Args)]
#[command(after_help = TYPE_HELP)]
pub struct ConvArgs {
    /// Symmetry group: C<N> (rotations by 2π/N) or D<N> (rotations and left-right mirrors), e.g. C8, C4, D4.
    #[arg(long)]
    pub group: String,
    /// Input field type, e.g. 2xtrivial (see the type grammar below).
    #[arg(long = "in")]
    pub in_type: String,
    /// Output field type, e.g. 8xregular or 64xregular+3xtrivial+1xirrep1.
    #[arg(long = "out")]
    pub out_type: String,
    /// Filter side: 1, 3, 5, 7, … (odd).
    #[arg(long, default_value_t = 3)]
    pub kernel: usize,
    /// Zero padding on each side.
    #[arg(long, default_value_t = 0)]
    pub padding: usize,
    /// Stride.
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// Side of the random test inputs of the equivariance check.
    #[arg(long, default_value_t = 29)]
    pub size: usize,
    /// Seed of the layer's initialisation and of the test inputs.
    #[arg(long, value_parser = crate::toml_u64(), default_value_t = 0)]
    pub seed: u64,
}

const TYPE_HELP: &str = "\
Field types: terms NxNAME joined by '+', e.g. 64xregular+3xtrivial+1xirrep1 (a bare NAME means 1xNAME).
  trivial     one invariant channel
  regular     one channel per group element (N for C_N, 2N for D_N)
  C_N irreps  irrepK, K = 0..N/2: irrep1 is the standard action on vectors (dx, dy);
              irrepK rotates by K times the angle; irrep{N/2} (N even) is the sign ±1
  D_N irreps  irrepJ,K with J the mirror frequency: irrep0,0 trivial, irrep1,0 sign under mirrors,
              irrep1,K (0 < K < N/2) 2-dim, irrep1,1 the standard action on (dx, dy);
              for even N also irrep0,N/2 and irrep1,N/2
Equivariance: grid-exact elements (90° multiples, mirrors) are tested on random inputs over the whole
map; others (45° in C8) on smooth disk-masked inputs over a centred disk.";

/// Runs an nn subcommand.
pub fn run(cmd: NnCommand) -> Result<()> {
    match cmd {
        NnCommand::Conv(args) => conv(&args),
    }
}

fn conv(args: &ConvArgs) -> Result<()> {
    let group: Group = args.group.parse().context("--group")?;
    let gspace = GSpace::new(group);
    let in_type = gspace.parse_type(&args.in_type).context("--in")?;
    let out_type = gspace.parse_type(&args.out_type).context("--out")?;
    let device = Device::flex();
    let layer = R2ConvConfig::new(in_type, out_type, args.kernel)
        .with_padding(args.padding)
        .with_stride(args.stride)
        .with_seed(Some(args.seed))
        .init(&device)
        .context("building the R2Conv")?;

    println!(
        "R2Conv on {group}, {}x{} kernel, padding {}, stride {}",
        args.kernel, args.kernel, args.padding, args.stride
    );
    println!(
        "  in:  {} ({} channels)",
        layer.in_type(),
        layer.in_type().size()
    );
    println!(
        "  out: {} ({} channels)",
        layer.out_type(),
        layer.out_type().size()
    );
    let biases = layer.out_type().trivial_count();
    println!(
        "parameters: {} ({} expansion coefficients + {} biases on trivial irreps)",
        layer.num_params(),
        layer.num_params() - biases,
        biases
    );
    println!();
    println!(
        "{:<14} {:<14} {:>9} {:>10} {:>10}  per (in irrep → out irrep)",
        "in repr", "out repr", "fields", "basis dim", "params"
    );
    for b in layer.block_summaries() {
        let per: Vec<String> = b
            .per_irrep_pair
            .iter()
            .map(|(i, o, n)| format!("{}→{}: {n}", group.irrep_name(*i), group.irrep_name(*o)))
            .collect();
        println!(
            "{:<14} {:<14} {:>9} {:>10} {:>10}  {}",
            b.in_repr,
            b.out_repr,
            format!("{}x{}", b.in_fields, b.out_fields),
            b.basis_dim,
            b.in_fields * b.out_fields * b.basis_dim,
            per.join(", ")
        );
    }
    println!();
    let min = args.kernel.saturating_sub(2 * args.padding).max(1);
    anyhow::ensure!(
        args.size >= min,
        "--size {} is smaller than the filter needs ({min})",
        args.size
    );
    let options = CheckOptions {
        size: args.size,
        seed: args.seed,
        ..CheckOptions::default()
    };
    let report = check_equivariance(|x| layer.forward(x), layer.in_type(), &options, &device)
        .context("checking equivariance")?;
    println!(
        "equivariance on {}x{} inputs (batch {}): output {}x{}",
        args.size,
        args.size,
        options.batch,
        layer.output_size(args.size),
        layer.output_size(args.size)
    );
    print!("{report}");
    if !(args.size + 2 * args.padding - args.kernel).is_multiple_of(args.stride) {
        println!(
            "note: (size + 2·padding − kernel) is not a multiple of the stride, so the strided grid is not \
             symmetric and even 90° rotations cannot commute exactly; choose another --size"
        );
    }
    Ok(())
}

/// Arguments of `bench nn`.
#[derive(Debug, Args)]
pub struct NnBenchArgs {
    /// Measured repetitions per configuration (after one warm-up).
    #[arg(long, default_value_t = 3)]
    pub iters: usize,
    /// Batch size.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Also time the smaller encoders (n_hidden 32 at 64 px, 16 at 32 px).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub small: bool,
    /// On the CPU, also time each encoder layer's convolution as im2col and
    /// as Winograd (the kernels' table).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub layers: bool,
    /// Where the networks run.
    #[command(flatten)]
    pub device: crate::DeviceArg,
}

/// `equirl bench nn`: forward/backward time and throughput of the reference
/// C8 encoders, and the time to build the paper actor.
pub fn bench(args: &NnBenchArgs) -> Result<()> {
    let device = args.device.device();
    let (build, params) = time_paper_actor_build(&device).context("building the paper actor")?;
    println!(
        "paper actor (C8, n_hidden 64, 1 ρ1 + 8 trivial outputs): built in {:.3} s, {params} parameters",
        build
    );
    let c8 = GSpace::rot2d_on_r2(8)?;
    let mut configs = vec![(64, 128)];
    if args.small {
        configs.extend([(32, 64), (16, 32)]);
    }
    println!(
        "{:<40} {:>9} {:>8} {:>11} {:>14} {:>10} {:>12} {:>10} {:>11}",
        "encoder",
        "params",
        "build s",
        "GFLOP fwd",
        "train step ms",
        "GFLOP/s",
        "inference ms",
        "GFLOP/s",
        "exported ms"
    );
    for (n, size) in configs {
        let t = time_encoder(c8, n, size, args.batch, args.iters, &device)
            .with_context(|| format!("timing the n_hidden {n} encoder at {size} px"))?;
        println!(
            "{:<40} {:>9} {:>8.3} {:>11.2} {:>14.1} {:>10.1} {:>12.1} {:>10.1} {:>11.1}",
            t.label,
            t.params,
            t.build_secs,
            t.forward_flop / 1e9,
            t.train_step_secs * 1e3,
            t.train_gflops(),
            t.inference_secs * 1e3,
            t.inference_gflops(),
            t.exported_secs * 1e3
        );
    }
    println!(
        "train step = forward + backward with filters expanded from the coefficients (GFLOP/s counts backward as 2x forward);"
    );
    println!(
        "inference = forward with cached filters; exported = the same network as plain burn Conv2d layers."
    );
    if args.layers && matches!(args.device.spec, equirl_agents::device::DeviceSpec::Cpu) {
        conv_kernels(args)?;
    }
    Ok(())
}

/// The CPU kernels' table: each encoder layer's three convolution passes as
/// im2col + GEMM and as Winograd, and which one the default runs (`*`).
fn conv_kernels(args: &NnBenchArgs) -> Result<()> {
    println!();
    println!(
        "3x3 layer convolutions, batch {}, ms (im2col / winograd; * = the kernel training runs):",
        args.batch
    );
    println!(
        "{:<28} {:>21} {:>21} {:>21}",
        "layer", "forward", "input grad", "weight grad"
    );
    let cell = |secs: [f64; 2], wino: bool| {
        let mark = |on: bool| if on { "*" } else { " " };
        format!(
            "{:>9.1}{} / {:>7.1}{}",
            secs[0] * 1e3,
            mark(!wino),
            secs[1] * 1e3,
            mark(wino)
        )
    };
    for g in encoder_conv_layers(args.batch) {
        let t = time_conv_kernels(&g, args.iters)
            .with_context(|| format!("timing the convolution kernels on {g:?}"))?;
        println!(
            "{:<28} {:>21} {:>21} {:>21}",
            format!("{}->{} ch, {}x{}, pad {}", g.c_in, g.c_out, g.h, g.w, g.pad),
            cell(t.forward_secs, t.winograd_forward),
            cell(t.input_grad_secs, t.winograd_input_grad),
            cell(t.weight_grad_secs, t.winograd_forward)
        );
    }
    Ok(())
}
