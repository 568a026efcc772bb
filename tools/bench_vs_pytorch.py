"""Side-by-side speed of PyTorch (+ e2cnn 0.2.3) and equirl on this machine.

Runs the same work in both systems, at each requested thread count, and
prints one Markdown table: what | threads | PyTorch ms (median, min) |
equirl ms (median, min) | PyTorch /s | equirl /s | PyTorch/equirl ratio.
"/s" is 1000 / the median ms: updates per second on the update rows. A ratio
> 1 means equirl is faster (the ratio of the medians, then the ratio of the
minima in brackets). --json PATH also writes every sample, row and note.

Kinds (--kinds, default equivariant): `equivariant` rows time e2cnn against
equirl's steerable networks; `cnn` rows time plain torch.nn against equirl's
CNN baselines (`equirl bench agents --kind cnn`). With both, the update rows
are labelled Equi-IQL, CNN IQL, ...; with equivariant alone, as before
(IQL, CQL).

Devices: --torch-device cpu (default) or cuda[:i]; on CUDA every timed
region starts and ends with torch.cuda.synchronize(), so a sample is the
wall time of all the work the update queued (the networks are built on the
CPU, e2cnn's bases included, then moved). --equirl-device D passes
`--device D` to `equirl bench nn` and `equirl bench agents` (vulkan,
vulkan:N, wgpu, cuda: the binary must be built with that cargo feature;
unset: equirl's default, cpu). Both systems' devices are printed under the
table (equirl's as its `device:` line names it). On the GPU machine,
tools/gpu_check.sh runs this with --torch-device cuda --equirl-device vulkan
--kinds equivariant,cnn --presets paper (see its header for the carry).

Setup (scratch virtualenv outside the repository, not needed by the build or
the tests):

    python3 -m venv /work/venvs/torch
    /work/venvs/torch/bin/pip install torch --index-url https://download.pytorch.org/whl/cpu
    # (or, where that index is unreachable, plain PyPI's CUDA build, which runs on CPU:)
    /work/venvs/torch/bin/pip install torch
    /work/venvs/torch/bin/pip install e2cnn==0.2.3 numpy scipy sympy

e2cnn 0.2.3 predates torch 2 / numpy 2; apply three mechanical fixes to the
installed package (SITE = /work/venvs/torch/lib/python3.*/site-packages/e2cnn):

    cd $SITE
    sed -i 's/mask = mask.astype(np.uint8)/mask = mask.astype(bool)/; s/norms.to(torch.uint8)/norms.to(torch.bool)/' \\
        nn/modules/r2_conv/basisexpansion_singleblock.py
    grep -rl 'tostring()' --include=*.py . | xargs sed -i 's/\\.tostring()/.tobytes()/g'
    grep -rl 'copy=False' --include=*.py . | xargs sed -i 's/np\\.array(\\([^(),]*\\), copy=False)/np.asarray(\\1)/g'

Then (equirl's release binary is used as it is, never built by this script;
`--equirl PATH` or the EQUIRL environment variable overrides its location):

    /work/venvs/torch/bin/python tools/bench_vs_pytorch.py --threads 1,2 --presets cpu --skip-paper
    /work/venvs/torch/bin/python tools/bench_vs_pytorch.py --threads 1 --presets cpu,paper
    /work/venvs/torch/bin/python tools/bench_vs_pytorch.py --threads 1 --presets cpu --skip-paper \\
        --kinds cnn,equivariant --encoders ''
    # on a GPU machine (equirl built with --features vulkan):
    python3 tools/bench_vs_pytorch.py --torch-device cuda --equirl-device vulkan \\
        --kinds equivariant,cnn --presets paper --encoders '' --threads 4 --paper-iters 20

Threads: PyTorch runs in a fresh child process per measurement with
torch.set_num_threads(N), one inter-op thread, OMP_NUM_THREADS /
MKL_NUM_THREADS = N and OMP_WAIT_POLICY = PASSIVE (--omp-wait-policy; see
below); equirl runs with RAYON_NUM_THREADS = N.

OpenMP wait policy: on a loaded machine (another job on the cores) libgomp's
default spin-waiting at every parallel region's barrier makes 2-thread
PyTorch 10-30x slower than 1-thread on these small kernels (cpu-preset IQL
update at load ~5 on 2 cores: ~3.5 s per update with the default or ACTIVE
policy, ~0.25 s with PASSIVE), because each of the thousands of small ops
per update waits for a descheduled worker. PASSIVE is the fair setting for a
shared machine; `--omp-wait-policy default` leaves the variable unset. Every child is
bounded by `timeout`, and all of them together by --total-timeout seconds.
The machine may be shared: the load average at the start of each measurement
is printed under the table; read ratios from the same run only. --threads
takes 1 to this machine's core count.

What is timed (rows of the table)
---------------------------------
Encoder rows mirror `equirl bench nn` (crates/nn/src/bench.rs,
`ReferenceArch::encoder`): C8, batch 8 of uniform [0, 1) 2-channel images,
the SPEC §3 encoder with all seven 3x3 R2Convs (2 trivial -> n/8, n/4, n/2,
n, 2n, n, n regular fields; padding 1, 1, 1, 1, 1, 0, 0; ReLU after each;
2x2 point-wise max-pool after convs 1-4 and 6) where, at an input side of
128 / 2^j, the first j pools are left out so the output is a 1x1 map. So the
n_hidden 16 encoder at 32 px has the same seven convolutions as the paper's,
run at 32 px for its first three.
  - `enc n=N HxH fwd+bwd`: e2cnn in train mode (every forward expands the
    filters from the basis coefficients), forward, y.sum().backward() (the
    input carries no gradient). equirl: its "train step ms".
  - `... fwd+bwd+Adam`: the same plus zero_grad and an Adam step (PyTorch
    only: equirl's bench nn has no optimiser step; see the update rows for
    Adam inside a full update).
  - `... inference`: e2cnn eval mode (filters expanded once, cached), forward
    under no_grad. equirl: "inference ms" (cached filters, no autodiff).
  - `... exported`: e2cnn's `.export()` to plain torch Conv2d / ReLU /
    MaxPool2d, forward under no_grad. equirl: "exported ms" (plain burn conv).
  equirl's `bench nn` prints only a mean over its --iters repetitions, so each
  equirl sample here is one `equirl bench nn --iters 1` process (one warm-up,
  then one timed repetition of each measurement); --iters such processes give
  the median and min. That command always times the 64/128 encoder, and with
  --small true also n 32 / 64 px and n 16 / 32 px. PyTorch: one warm-up, then
  --iters timed repetitions in one process.

Update rows mirror `equirl bench agents --kind equivariant|cnn` (crates/agents/
src/bench.rs, algos/{iql,cql}.rs, nets/{equi,cnn}.rs) at a preset read from
configs/presets/<preset>.toml (obs_size, n_hidden, actor_width,
critic_head_width, group_order, batch_size, lr, gamma, tau, cql.*, iql.*):
one full update on a fixed synthetic batch (depth uniform in [0, 0.32], a
0/1 holding channel, actions uniform in [-1, 1], one reward and one
termination), one warm-up update, then --updates timed (--paper-iters at the
paper preset). The equivariant networks, as equirl builds them at that preset:
  - Encoder (agents' `encoder_layout`, not bench nn's): at H = 8·2^s only the
    last s of the first four convs are kept (H 32: n/2, n pooled; then 2n, n
    p0 pooled, n p0); at H 128 it is the full SPEC §3 encoder.
  - Actor (width nets.actor_width): encoder -> 1x1 R2Conv to trivial + rho1 +
    2 trivial (p, dx, dy, dz, dtheta); CQL adds 5 trivial log-std fields, IQL
    has a learnable state-independent log-std (init iql.log_std_init).
  - Critic: one encoder, twin heads, each 1x1 R2Conv [n regular + action as
    trivial + rho1 + 2 trivial] -> critic_head regular, ReLU, GroupPooling,
    1x1 R2Conv -> 1 trivial. Target critic: a copy without gradients in eval
    mode (filters cached), soft-updated with tau after every update and its
    filters re-expanded once (equirl: a `valid()` copy whose cache is cleared
    when its parameters change).
  - Value (IQL): encoder -> 1x1 n regular -> n regular, ReLU, 1x1 -> 1 trivial.
  The CNN networks (--kinds cnn; nets/cnn.rs, SPEC §3's baselines), all
  plain torch.nn: the encoder of width w has Conv2d k3 layers of w/4, w/2,
  w, 2w, 4w, 4w, 2w channels (16-32-64-128-256-256-128 at w 64) in the same
  `encoder_layout` (so at H 32 only 5 convs: w, 2w, 4w, 4w, 2w), ReLU after
  each, MaxPool2d(2) where the equivariant encoder pools, ending in a [B, 2w]
  feature. Actor (w = nets.actor_width): Linear(2w -> 10) (means and
  log-stds; CQL) or Linear(2w -> 5) plus 5 learnable log-stds (IQL). Critic
  (w = n): twin heads Linear(2n + 5 -> 2·critic_head_width), ReLU,
  Linear(-> 1) on the shared features. Value: Linear(2n -> 2n), ReLU,
  Linear(-> 1). Init as equirl's: conv weights Xavier-normal, default
  bias; linear Xavier-uniform, zero bias. Paper preset: IQL actor 1,278,234,
  critic 1,312,146, value 1,294,225 (SPEC §3's counts); the target critic a
  plain deep copy, soft-updated.
  Each network has its own Adam (eps 1e-8; lr train.lr, actor train.actor_lr
  or lr). Parameter counts of both systems are printed under the table.
  IQL update, as equirl's: no-grad target critic on (s, a) (min of the heads)
  and no-grad V(s') (train-mode forward, filters expanded once, like equirl's
  fresh `valid()` copy); tracked V(s) with the expectile loss (tau
  iql.expectile) against the target Q; advantage weights exp(beta·A) clipped
  at iql.weight_clip; tracked actor on s, log-likelihood N(a; tanh mu, sigma)
  summed over the 5 components, per-sample weighted; tracked critic on (s, a),
  MSE of both heads to r + gamma (1 - d) V(s'); then per network backward +
  Adam step (value, actor, critic) and the target critic's soft update.
  CQL update, as equirl's: tracked actor on s, reparameterised tanh-Gaussian
  sample and log-prob (log-std clamped to [-20, 2], tanh log-det with eps
  1e-6); alpha loss -log alpha · mean(log pi + target entropy); tracked critic
  encoding of s; actor loss mean(alpha log pi - min Q(s, a_pi)) with the
  encoder features detached (heads only, run on B rows); no-grad actor on s'
  (train-mode forward) and its sample; no-grad target critic on (s', a');
  soft TD target (cql.backup_entropy); one head call of the tracked critic on
  the shared features with B·(1 + n_random + 2·n_policy) actions (data,
  uniform, pi(.|s) and pi(.|s') samples, detached); per head the penalty
  T·logsumexp(Q/T) - Q(s, a_data), importance-corrected or not per
  cql.importance_sample, weight cql.weight; critic loss = both heads' MSE +
  both penalties; then backward + Adam for alpha, actor (this backward also
  reaches the critic heads, whose gradients are discarded, as in burn),
  critic; target soft update. No Lagrange term (off in both presets).
  Both systems read each loss once as a host scalar (equirl checks they are
  finite). Random numbers are drawn fresh every update in both.
  The IQL and CQL update code is the same for both kinds.
  equirl: the "wall med" and "wall min" columns of `bench agents` (seconds
  to 3 decimals; a median under 1 s is read from its upd/s column, which
  has more digits for fast updates; the min has 1 ms resolution).

How to read it: ratio = PyTorch median / equirl median (> 1: equirl is
faster); the bracket is the ratio of the minima, usually the steadier one on
a loaded machine. The loss maths are the same shape of computation as
equirl's, not a validated re-implementation: this is a timing harness.
"""

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import time
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
ACTION_DIM = 5
RESULT_TAG = "BENCH_RESULT_JSON "
NN_SIZES = [128, 64, 32, 16, 8]  # equirl-nn's ENCODER_SIZES


# --------------------------------------------------------------------------
# PyTorch + e2cnn side (runs inside a worker child process)
# --------------------------------------------------------------------------


def _torch_setup(threads, device="cpu"):
    """torch with N intra-op threads and one inter-op thread, seeded; and the
    torch.device to run on (`cpu` or `cuda[:i]`, which must be available)."""
    import torch

    torch.set_num_threads(threads)
    torch.set_num_interop_threads(1)
    torch.manual_seed(0)
    dev = torch.device(device)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise SystemExit(f"--torch-device {device}: torch {torch.__version__} sees no CUDA device")
        torch.cuda.set_device(dev)
        torch.cuda.manual_seed_all(0)
    return torch, dev


def _device_info(torch, dev):
    """What the worker ran on, for the notes."""
    if dev.type == "cuda":
        return f"{torch.cuda.get_device_name(dev)} (torch {torch.__version__}, CUDA {torch.version.cuda})"
    return f"cpu (torch {torch.__version__})"


def _syncer(torch, dev):
    """A function that waits for the device's queued work (None on the CPU)."""
    if dev.type == "cuda":
        return lambda: torch.cuda.synchronize(dev)
    return None


def _time_ms(fn, iters, sync=None):
    """One warm-up, then `iters` timed calls of fn (ms). With `sync` (CUDA),
    the device is drained before each timer starts and before it stops, so
    each sample is the wall time of all the work fn queued."""
    fn()  # warm-up
    if sync:
        sync()
    out = []
    for _ in range(iters):
        if sync:
            sync()
        t = time.perf_counter()
        fn()
        if sync:
            sync()
        out.append((time.perf_counter() - t) * 1e3)
    return out


def _agents_plan(widths, obs_size):
    """equirl-agents `encoder_layout` for a 7-entry H 128 width ladder: at
    H = 8·2^s keep the last s of the first four (k3 p1, pool) stages, then
    (k3 p1), (k3 p0, pool), (k3 p0). [(out width, padding, pool after)]."""
    stages = [8 << s for s in range(5)].index(obs_size)
    plan = [(w, 1, True) for w in widths[4 - stages:4]]
    return plan + [(widths[4], 1, False), (widths[5], 0, True), (widths[6], 0, False)]


def _encoder_plan(n, obs_size, layout):
    """(out regular fields, padding, pool after) per 3x3 conv."""
    widths = [n // 8, n // 4, n // 2, n, 2 * n, n, n]
    if layout == "nn":  # equirl-nn ReferenceArch: all convs, first j pools dropped
        skipped = NN_SIZES.index(obs_size)
        pads = [1, 1, 1, 1, 1, 0, 0]
        pools = [True, True, True, True, False, True, False]
        return [(w, p, pool and i >= skipped) for i, (w, p, pool) in enumerate(zip(widths, pads, pools))]
    return _agents_plan(widths, obs_size)


def _build_encoder(gs, n, obs_size, layout):
    from e2cnn import nn as enn

    ty = enn.FieldType(gs, 2 * [gs.trivial_repr])
    layers = []
    for fields, padding, pool in _encoder_plan(n, obs_size, layout):
        out = enn.FieldType(gs, fields * [gs.regular_repr])
        layers.append(enn.R2Conv(ty, out, 3, padding=padding))
        layers.append(enn.ReLU(out))
        if pool:
            layers.append(enn.PointwiseMaxPool(out, 2))
        ty = out
    return enn.SequentialModule(*layers)


def _nparams(module):
    return sum(p.numel() for p in module.parameters())


def worker_encoder(threads, n, size, iters, batch, device="cpu"):
    torch, dev = _torch_setup(threads, device)
    from e2cnn import gspaces
    from e2cnn import nn as enn

    gs = gspaces.Rot2dOnR2(8)
    enc = _build_encoder(gs, n, size, "nn").to(dev)
    sync = _syncer(torch, dev)
    x = enn.GeometricTensor(torch.rand(batch, 2, size, size).to(dev), enc.in_type)
    opt = torch.optim.Adam(enc.parameters(), lr=1e-4, eps=1e-8)
    enc.train()

    def fwd_bwd():
        enc.zero_grad(set_to_none=True)
        y = enc(x)
        assert y.tensor.shape[-2:] == (1, 1), y.tensor.shape
        y.tensor.sum().backward()

    def fwd_bwd_adam():
        fwd_bwd()
        opt.step()

    res = {"params": _nparams(enc), "load": os.getloadavg()[0], "device": _device_info(torch, dev)}
    res["fwd+bwd"] = _time_ms(fwd_bwd, iters, sync)
    res["fwd+bwd+Adam"] = _time_ms(fwd_bwd_adam, iters, sync)
    enc.eval()  # expands and caches the filters

    def inference():
        with torch.no_grad():
            enc(x)

    res["inference"] = _time_ms(inference, iters, sync)
    plain = enc.export().to(dev).eval()
    xt = x.tensor

    def exported():
        with torch.no_grad():
            plain(xt)

    res["exported"] = _time_ms(exported, iters, sync)
    return res


def _load_preset(preset):
    path = Path(preset)
    if not path.suffix:
        path = REPO / "configs" / "presets" / f"{preset}.toml"
    with open(path, "rb") as f:
        return tomllib.load(f)


def _agent_modules(torch, cfg):
    """Module classes mirroring crates/agents/src/nets/equi.rs (C_N, e2cnn)."""
    from e2cnn import gspaces
    from e2cnn import nn as enn

    nets = cfg["nets"]
    obs = cfg["env"]["obs_size"]
    n = nets["n_hidden"]
    actor_n = nets.get("actor_width", n)
    head_n = nets.get("critic_head_width", n)
    gs = gspaces.Rot2dOnR2(nets["group_order"])
    triv, rho1 = gs.trivial_repr, gs.irrep(1)
    action_reprs = [triv, rho1, triv, triv]  # (p, dx, dy, dz, dtheta)

    class Encoder(torch.nn.Module):
        def __init__(self, width):
            super().__init__()
            self.net = _build_encoder(gs, width, obs, "agents")

        @property
        def out_type(self):
            return self.net.out_type

        def forward(self, x):
            y = self.net(enn.GeometricTensor(x, self.net.in_type)).tensor
            assert y.shape[-2:] == (1, 1), y.shape
            return y.reshape(y.shape[0], -1)

    def on_pixels(layer, x):
        return layer(enn.GeometricTensor(x.reshape(x.shape[0], -1, 1, 1), layer.in_type)).tensor.reshape(x.shape[0], -1)

    class Actor(torch.nn.Module):
        def __init__(self, state_dependent, log_std_init=-1.0):
            super().__init__()
            self.encoder = Encoder(actor_n)
            out = action_reprs + ([triv] * ACTION_DIM if state_dependent else [])
            self.head = enn.R2Conv(self.encoder.out_type, enn.FieldType(gs, out), 1)
            self.log_std = None if state_dependent else torch.nn.Parameter(torch.full((ACTION_DIM,), float(log_std_init)))

        def forward(self, obs):
            out = on_pixels(self.head, self.encoder(obs))
            if self.log_std is None:
                return out[:, :ACTION_DIM], out[:, ACTION_DIM:]
            return out, self.log_std.unsqueeze(0).expand(out.shape[0], ACTION_DIM)

    class QHead(torch.nn.Module):
        def __init__(self, in_type):
            super().__init__()
            hidden = enn.FieldType(gs, head_n * [gs.regular_repr])
            pool = enn.GroupPooling(hidden)
            self.net = enn.SequentialModule(
                enn.R2Conv(in_type, hidden, 1),
                enn.ReLU(hidden),
                pool,
                enn.R2Conv(pool.out_type, enn.FieldType(gs, [triv]), 1),
            )

        def forward(self, x):
            return on_pixels(self.net, x).reshape(-1)

    class Critic(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.encoder = Encoder(n)
            in_type = enn.FieldType(gs, list(self.encoder.out_type.representations) + action_reprs)
            self.q1, self.q2 = QHead(in_type), QHead(in_type)

        def encode(self, obs):
            return self.encoder(obs)

        def q_from_features(self, feats, actions):
            k = actions.shape[0] // feats.shape[0]
            if k > 1:
                feats = feats.unsqueeze(1).expand(-1, k, -1).reshape(actions.shape[0], -1)
            x = torch.cat([feats, actions], 1)
            return self.q1(x), self.q2(x)

        def forward(self, obs, actions):
            return self.q_from_features(self.encode(obs), actions)

    class Value(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.encoder = Encoder(n)
            hidden = enn.FieldType(gs, n * [gs.regular_repr])
            self.head = enn.SequentialModule(
                enn.R2Conv(self.encoder.out_type, hidden, 1),
                enn.ReLU(hidden),
                enn.R2Conv(hidden, enn.FieldType(gs, [triv]), 1),
            )

        def forward(self, obs):
            return on_pixels(self.head, self.encoder(obs)).reshape(-1)

    return Actor, Critic, Value


def _cnn_widths(n):
    """equirl's `cnn_widths`: n/4, n/2, n, 2n, 4n, 4n, 2n (16-32-64-128-256-256-128 at n 64)."""
    return [n // 4, n // 2, n, 2 * n, 4 * n, 4 * n, 2 * n]


def _cnn_agent_modules(torch, cfg):
    """Module classes mirroring crates/agents/src/nets/cnn.rs (the SPEC §3 CNN
    baselines), with the same interfaces as `_agent_modules`' classes.

    Encoder of width w: plain Conv2d k3 over the 2 observation channels with
    `_cnn_widths(w)` channels in equirl's `encoder_layout` (`_agents_plan`),
    ReLU after each, MaxPool2d(2) after the pooled ones: a [B, 2w] feature.
    Actor: encoder at nets.actor_width -> Linear(2w -> 10) (5 means, 5
    log-stds; CQL) or Linear(2w -> 5) plus 5 learnable log-stds (IQL).
    Critic: encoder at n, twin heads Linear(2n + 5 -> 2·critic_head_width),
    ReLU, Linear(-> 1). Value: encoder at n, Linear(2n -> 2n), ReLU, Linear(-> 1).
    Initialisation as equirl's (the authors' weights_init): conv weights
    Xavier-normal with PyTorch's default bias, linear weights Xavier-uniform
    with zero bias.
    """
    nn = torch.nn
    nets = cfg["nets"]
    obs = cfg["env"]["obs_size"]
    n = nets["n_hidden"]
    actor_n = nets.get("actor_width", n)
    head_n = nets.get("critic_head_width", n)

    def conv3x3(c_in, c_out, padding):
        conv = nn.Conv2d(c_in, c_out, 3, padding=padding)
        nn.init.xavier_normal_(conv.weight)  # bias: PyTorch's default U(±1/sqrt(fan_in))
        return conv

    def linear(d_in, d_out):
        layer = nn.Linear(d_in, d_out)
        nn.init.xavier_uniform_(layer.weight)
        nn.init.zeros_(layer.bias)
        return layer

    class Encoder(nn.Module):
        def __init__(self, width):
            super().__init__()
            layers, c = [], 2
            for out, padding, pool in _agents_plan(_cnn_widths(width), obs):
                layers += [conv3x3(c, out, padding), nn.ReLU()]
                if pool:
                    layers.append(nn.MaxPool2d(2))
                c = out
            self.net = nn.Sequential(*layers)
            self.out_features = c

        def forward(self, x):
            y = self.net(x)
            assert y.shape[-2:] == (1, 1), y.shape
            return y.reshape(y.shape[0], -1)

    class Actor(nn.Module):
        def __init__(self, state_dependent, log_std_init=-1.0):
            super().__init__()
            self.encoder = Encoder(actor_n)
            self.head = linear(self.encoder.out_features, 2 * ACTION_DIM if state_dependent else ACTION_DIM)
            self.log_std = None if state_dependent else nn.Parameter(torch.full((ACTION_DIM,), float(log_std_init)))

        def forward(self, obs):
            out = self.head(self.encoder(obs))
            if self.log_std is None:
                return out[:, :ACTION_DIM], out[:, ACTION_DIM:]
            return out, self.log_std.unsqueeze(0).expand(out.shape[0], ACTION_DIM)

    class QHead(nn.Module):
        def __init__(self, features):
            super().__init__()
            self.net = nn.Sequential(linear(features + ACTION_DIM, 2 * head_n), nn.ReLU(), linear(2 * head_n, 1))

        def forward(self, x):
            return self.net(x).reshape(-1)

    class Critic(nn.Module):
        def __init__(self):
            super().__init__()
            self.encoder = Encoder(n)
            self.q1, self.q2 = QHead(self.encoder.out_features), QHead(self.encoder.out_features)

        def encode(self, obs):
            return self.encoder(obs)

        def q_from_features(self, feats, actions):
            k = actions.shape[0] // feats.shape[0]
            if k > 1:
                feats = feats.unsqueeze(1).expand(-1, k, -1).reshape(actions.shape[0], -1)
            x = torch.cat([feats, actions], 1)
            return self.q1(x), self.q2(x)

        def forward(self, obs, actions):
            return self.q_from_features(self.encode(obs), actions)

    class Value(nn.Module):
        def __init__(self):
            super().__init__()
            self.encoder = Encoder(n)
            f = self.encoder.out_features
            self.head = nn.Sequential(linear(f, 2 * n), nn.ReLU(), linear(2 * n, 1))

        def forward(self, obs):
            return self.head(self.encoder(obs)).reshape(-1)

    return Actor, Critic, Value


def _synthetic_batch(torch, b, h):
    def image():
        depth = torch.rand(b, 1, h, h) * 0.32
        holding = (torch.arange(b) % 2).float().view(b, 1, 1, 1).expand(b, 1, h, h)
        return torch.cat([depth, holding], 1).contiguous()

    rewards = torch.zeros(b)
    terminated = torch.zeros(b)
    rewards[0] = terminated[0] = 1.0
    return dict(obs=image(), next_obs=image(), actions=torch.rand(b, ACTION_DIM) * 2 - 1,
                rewards=rewards, terminated=terminated)


class _Target:
    """A gradient-free eval-mode copy (filters cached), soft-updated."""

    def __init__(self, online):
        import copy

        self.net = copy.deepcopy(online)
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.net.eval()

    def soft_update(self, torch, online, tau):
        with torch.no_grad():
            for t, o in zip(self.net.parameters(), online.parameters()):
                t.mul_(1 - tau).add_(o, alpha=tau)
        # e2cnn re-expands (and caches) the filters on a train -> eval switch
        self.net.train()
        self.net.eval()


def worker_agents(threads, preset, algos, updates, kind="equivariant", device="cpu", emit=None):
    torch, dev = _torch_setup(threads, device)
    import math

    cfg = _load_preset(preset)
    modules = {"equivariant": _agent_modules, "cnn": _cnn_agent_modules}[kind](torch, cfg)
    # Every network is built on the CPU (e2cnn's bases are) and then moved.
    on_device = lambda cls: (lambda *args: cls(*args).to(dev))
    Actor, Critic, Value = map(on_device, modules)
    tr = cfg["train"]
    b, h = tr["batch_size"], cfg["env"]["obs_size"]
    lr, actor_lr, gamma, tau = tr["lr"], tr.get("actor_lr", tr["lr"]), tr["gamma"], tr["tau"]
    batch = {k: v.to(dev) for k, v in _synthetic_batch(torch, b, h).items()}
    adam = lambda m, lr_: torch.optim.Adam(m.parameters(), lr=lr_, eps=1e-8)
    half_log_2pi = 0.5 * math.log(2 * math.pi)
    sync = _syncer(torch, dev)
    randn = lambda *shape: torch.randn(*shape, device=dev)
    rand = lambda *shape: torch.rand(*shape, device=dev)
    results = {"load": os.getloadavg()[0], "obs_size": h, "kind": kind, "device": _device_info(torch, dev)}

    def gauss_log_density(z, log_std):
        return -0.5 * z.pow(2) - log_std - half_log_2pi

    def rsample(mean, log_std, noise):
        u = mean + log_std.exp() * noise
        a = u.tanh()
        log_prob = gauss_log_density(noise, log_std).sum(1) - (1 + 1e-6 - a.pow(2)).log().sum(1)
        return a, log_prob

    def check_finite(*losses):
        vals = [float(l.item()) for l in losses]
        assert all(math.isfinite(v) for v in vals), vals

    for algo in algos:
        if algo == "iql":
            c = cfg["iql"]
            actor = Actor(False, c["log_std_init"])
            critic, value = Critic(), Value()
            target = _Target(critic)
            opt_a, opt_c, opt_v = adam(actor, actor_lr), adam(critic, lr), adam(value, lr)
            params = _nparams(actor) + _nparams(critic) + _nparams(value)
            clip = c["weight_clip"] if c["clip_weights"] else None
            assert c["weighting"] == "per_sample" and not c["soft_update_value"]

            def update():
                obs, act = batch["obs"], batch["actions"]
                with torch.no_grad():
                    tq1, tq2 = target.net(obs, act)
                    target_q = torch.minimum(tq1, tq2)
                    next_v = value(batch["next_obs"])  # train mode: filters expanded once
                v = value(obs)
                adv = target_q - v.detach()
                u = target_q - v
                value_loss = (torch.where(u >= 0, c["expectile"], 1 - c["expectile"]) * u.pow(2)).mean()
                w = (c["beta"] * adv).exp()
                if clip is not None:
                    w = w.clamp(max=clip)
                mean, log_std = actor(obs)
                log_std = log_std.clamp(-20.0, 2.0)
                z = (act - mean.tanh()) / log_std.exp()
                log_prob = gauss_log_density(z, log_std).sum(1)
                actor_loss = -(w * log_prob).mean()
                y = batch["rewards"] + gamma * (1 - batch["terminated"]) * next_v
                q1, q2 = critic(obs, act)
                critic_loss = (q1 - y).pow(2).mean() + (q2 - y).pow(2).mean()
                check_finite(value_loss, critic_loss, actor_loss)
                for opt, loss in ((opt_v, value_loss), (opt_a, actor_loss), (opt_c, critic_loss)):
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    opt.step()
                target.soft_update(torch, critic, tau)

        elif algo == "cql":
            c = cfg["cql"]
            assert not c["lagrange"] and c.get("bc_steps", 0) == 0
            actor, critic = Actor(True), Critic()
            target = _Target(critic)
            log_alpha = torch.nn.Parameter(torch.tensor([math.log(c["alpha_init"])], device=dev))
            opt_a, opt_c = adam(actor, actor_lr), adam(critic, lr)
            opt_alpha = torch.optim.Adam([log_alpha], lr=c["alpha_lr"], eps=1e-8)
            params = _nparams(actor) + _nparams(critic)
            kr, kp, temp = c["n_random"], c["n_policy"], c["temperature"]
            k = 1 + kr + 2 * kp
            log_uniform = -ACTION_DIM * math.log(2.0)

            def penalty(q_data, q_all, cur_lp, nxt_lp):
                rnd, cur, nxt = q_all[:, 1:1 + kr], q_all[:, 1 + kr:1 + kr + kp], q_all[:, 1 + kr + kp:]
                if c["importance_sample"]:
                    cat = torch.cat([rnd - log_uniform, nxt - nxt_lp, cur - cur_lp], 1)
                else:
                    cat = torch.cat([rnd, q_data.unsqueeze(1), nxt, cur], 1)
                return (temp * torch.logsumexp(cat / temp, 1) - q_data).mean()

            def update():
                obs, next_obs, act = batch["obs"], batch["next_obs"], batch["actions"]
                alpha = float(log_alpha.exp().item())
                mean, log_std = actor(obs)
                log_std = log_std.clamp(-20.0, 2.0)
                a_pi, log_pi = rsample(mean, log_std, randn(b, ACTION_DIM))
                alpha_loss = -(log_alpha * (log_pi.detach() + c["target_entropy"]).mean())
                feats = critic.encode(obs)
                qp1, qp2 = critic.q_from_features(feats.detach(), a_pi)
                actor_loss = (alpha * log_pi - torch.minimum(qp1, qp2)).mean()
                with torch.no_grad():
                    mean_n, log_std_n = actor(next_obs)  # train mode: filters expanded once
                    log_std_n = log_std_n.clamp(-20.0, 2.0)
                    a_next, log_pi_next = rsample(mean_n, log_std_n, randn(b, ACTION_DIM))
                    tq1, tq2 = target.net(next_obs, a_next)
                    soft_q = torch.minimum(tq1, tq2)
                    if c["backup_entropy"]:
                        soft_q = soft_q - alpha * log_pi_next
                    y = batch["rewards"] + gamma * (1 - batch["terminated"]) * soft_q
                    rnd = rand(b, kr, ACTION_DIM) * 2 - 1
                    rep = lambda t: t.detach().repeat_interleave(kp, 0)
                    cur, cur_lp = rsample(rep(mean), rep(log_std), randn(b * kp, ACTION_DIM))
                    nxt, nxt_lp = rsample(rep(mean_n), rep(log_std_n), randn(b * kp, ACTION_DIM))
                    all_actions = torch.cat(
                        [act.unsqueeze(1), rnd, cur.view(b, kp, -1), nxt.view(b, kp, -1)], 1
                    ).reshape(b * k, ACTION_DIM)
                    cur_lp, nxt_lp = cur_lp.view(b, kp), nxt_lp.view(b, kp)
                q1_all, q2_all = critic.q_from_features(feats, all_actions)
                q1_all, q2_all = q1_all.view(b, k), q2_all.view(b, k)
                q1, q2 = q1_all[:, 0], q2_all[:, 0]
                p1 = penalty(q1, q1_all, cur_lp, nxt_lp)
                p2 = penalty(q2, q2_all, cur_lp, nxt_lp)
                td = (q1 - y).pow(2).mean() + (q2 - y).pow(2).mean()
                critic_loss = td + c["weight"] * p1 + c["weight"] * p2
                check_finite(critic_loss, actor_loss, alpha_loss)
                opt_alpha.zero_grad(set_to_none=True)
                alpha_loss.backward()
                opt_alpha.step()
                opt_a.zero_grad(set_to_none=True)
                actor_loss.backward()  # also reaches the critic heads, discarded below
                opt_a.step()
                opt_c.zero_grad(set_to_none=True)
                critic_loss.backward()
                opt_c.step()
                target.soft_update(torch, critic, tau)

        else:
            raise SystemExit(f"unknown algo {algo}")
        results[algo] = {"params": params, "ms": _time_ms(update, updates, sync)}
        if emit:  # what is done so far, in case a later algorithm runs out of time
            emit(results)
    return results


def worker_main(spec):
    spec = json.loads(spec)
    emit = lambda res: print(RESULT_TAG + json.dumps(res), flush=True)
    if spec["task"] == "encoder":
        res = worker_encoder(spec["threads"], spec["n"], spec["size"], spec["iters"], spec["batch"],
                             spec.get("device", "cpu"))
    else:
        res = worker_agents(spec["threads"], spec["preset"], spec["algos"], spec["updates"],
                            spec.get("kind", "equivariant"), spec.get("device", "cpu"), emit)
    emit(res)


# --------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------


class Budget:
    def __init__(self, total):
        self.deadline = time.monotonic() + total

    def left(self):
        return self.deadline - time.monotonic()


def run_bounded(argv, env, budget, limit):
    """Runs argv under coreutils `timeout`; returns (stdout, error or None)."""
    secs = int(min(limit, budget.left()))
    if secs < 5:
        return "", "skipped: total time budget spent"
    full = ["timeout", "--kill-after=10", str(secs)] + argv
    print(f"  $ {' '.join(shlex.quote(a) for a in full)}", file=sys.stderr, flush=True)
    try:
        p = subprocess.run(full, env=env, capture_output=True, text=True, timeout=secs + 30)
    except subprocess.TimeoutExpired:
        return "", f"timeout after {secs} s"
    if p.returncode == 124 or p.returncode == 137:
        return p.stdout, f"timeout after {secs} s"
    if p.returncode != 0:
        tail = (p.stderr or p.stdout).strip().splitlines()[-3:]
        return p.stdout, f"exit {p.returncode}: {' / '.join(tail)}"
    return p.stdout, None


OMP_WAIT_POLICY = "PASSIVE"


def torch_worker(spec, threads, budget, limit):
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    env.pop("OMP_WAIT_POLICY", None)
    if OMP_WAIT_POLICY != "default":
        env["OMP_WAIT_POLICY"] = OMP_WAIT_POLICY
    out, err = run_bounded([sys.executable, __file__, "--worker", json.dumps(spec)], env, budget, limit)
    # The worker prints its results so far after each algorithm: the last line is the most complete
    # (a worker stopped by its timeout still gives the algorithms it finished, and the error).
    found = [line for line in out.splitlines() if line.startswith(RESULT_TAG)]
    if found:
        return json.loads(found[-1][len(RESULT_TAG):]), err
    return None, err or "no result printed"


def equirl_env(threads):
    return dict(os.environ, RAYON_NUM_THREADS=str(threads))


def parse_bench_nn(text):
    """{(n, size): {params, train, inference, exported}} from `equirl bench nn`."""
    out = {}
    for line in text.splitlines():
        if not line.startswith("C8 encoder n_hidden="):
            continue
        head, _, rest = line.partition(",")
        n = int(head.split("=")[1])
        fields = rest.split()
        size = int(fields[0].split("x")[-1])
        nums = [float(v) for v in fields[1:]]
        # params, build s, GFLOP fwd, train ms, GFLOP/s, inference ms, GFLOP/s, exported ms
        out[(n, size)] = dict(params=int(nums[0]), train=nums[3], inference=nums[5], exported=nums[7])
    return out


def parse_bench_agents(text):
    """{(preset, algo, kind): {params, med_ms, min_ms}} from `equirl bench agents`.

    Its wall columns are seconds to 3 decimals; below 1 s the median is taken
    from its upd/s column (1 / median, 3 decimals: more digits for fast
    updates), the minimum stays at 1 ms resolution."""
    out = {}
    for line in text.splitlines():
        f = line.split()
        if len(f) >= 13 and f[2] in ("equivariant", "cnn") and f[1] in ("cql", "iql", "bc"):
            med_s, min_s, per_s = float(f[5]), float(f[6]), float(f[9])
            med_ms = 1e3 / per_s if med_s < 1.0 and per_s > 0 else med_s * 1e3
            out[(f[0], f[1], f[2])] = dict(params=int(f[3]), med_ms=med_ms, min_ms=min_s * 1e3)
    return out


def equirl_device_line(text):
    """The `device: …` line `equirl bench agents` prints (its device as burn names it)."""
    for line in text.splitlines():
        if line.startswith("device:"):
            return line[len("device:"):].strip()
    return None


def fmt_cell(med, mn):
    if med is None:
        return "—"
    return f"{med:.1f} ({mn:.1f})"


def fmt_rate(ms):
    """Repetitions per second from a median in ms (updates/s on update rows)."""
    if ms is None or ms <= 0:
        return "—"
    v = 1e3 / ms
    return f"{v:.0f}" if v >= 100 else f"{v:.1f}" if v >= 10 else f"{v:.2f}" if v >= 1 else f"{v:.3f}"


KIND_LABEL = {"equivariant": "Equi-", "cnn": "CNN "}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--threads", default="1,2",
                    help="thread counts, comma separated, each at most this machine's cores (default 1,2)")
    ap.add_argument("--presets", default="cpu,paper", help="agent presets, comma separated (default cpu,paper)")
    ap.add_argument("--algos", default="iql,cql", help="algorithms of the update rows (default iql,cql)")
    ap.add_argument("--kinds", default="equivariant",
                    help="network kinds of the update rows, comma separated: equivariant (e2cnn vs equirl's "
                         "steerable nets), cnn (plain PyTorch vs equirl's CNN baselines) (default equivariant)")
    ap.add_argument("--encoders", default="16@32,64@128",
                    help="encoder rows as n_hidden@side, comma separated; sides of equirl bench nn "
                         "(64@128, 32@64, 16@32); empty for none (default 16@32,64@128)")
    ap.add_argument("--iters", type=int, default=5,
                    help="timed repetitions per encoder measurement (equirl: that many `bench nn "
                         "--iters 1` processes) (default 5)")
    ap.add_argument("--updates", type=int, default=10, help="timed updates at non-paper presets (default 10)")
    ap.add_argument("--paper-iters", type=int, default=2, help="timed updates at the paper preset (default 2)")
    ap.add_argument("--skip-paper", action="store_true", help="leave the paper preset out")
    ap.add_argument("--torch-device", default="cpu",
                    help="where PyTorch runs: cpu or cuda[:i] (timed regions then bracketed by "
                         "torch.cuda.synchronize) (default cpu)")
    ap.add_argument("--equirl-device", default=None,
                    help="passed as `--device D` to equirl's bench commands, e.g. vulkan, vulkan:0, wgpu, "
                         "cuda (the binary must be built with that feature); unset: equirl's default, cpu")
    ap.add_argument("--json", default=None, metavar="PATH",
                    help="also write every sample, row and note as JSON to PATH")
    ap.add_argument("--equirl", default=os.environ.get("EQUIRL", str(REPO / "target/release/equirl")),
                    help="equirl binary (default $EQUIRL or target/release/equirl; never built here)")
    ap.add_argument("--total-timeout", type=float, default=1500, help="seconds for everything (default 1500)")
    ap.add_argument("--call-timeout", type=float, default=900, help="seconds per child process (default 900)")
    ap.add_argument("--omp-wait-policy", default="PASSIVE", choices=["PASSIVE", "ACTIVE", "default"],
                    help="OMP_WAIT_POLICY of the PyTorch children; default leaves it unset (default PASSIVE)")
    args = ap.parse_args()
    global OMP_WAIT_POLICY
    OMP_WAIT_POLICY = args.omp_wait_policy
    if args.worker:
        return worker_main(args.worker)

    threads = [int(t) for t in args.threads.split(",") if t]
    cores = os.cpu_count() or 1
    if any(t < 1 or t > cores for t in threads):
        sys.exit(f"--threads: 1 to {cores} (this machine's cores)")
    presets = [p for p in args.presets.split(",") if p and not (args.skip_paper and p == "paper")]
    algos = [a for a in args.algos.split(",") if a]
    kinds = [k for k in args.kinds.split(",") if k]
    if not kinds or any(k not in KIND_LABEL for k in kinds):
        sys.exit("--kinds: equivariant and/or cnn, comma separated")
    tdev = args.torch_device
    if not (tdev == "cpu" or tdev == "cuda" or (tdev.startswith("cuda:") and tdev[5:].isdigit())):
        sys.exit("--torch-device: cpu, cuda or cuda:N")
    encoders = [tuple(int(v) for v in e.split("@")) for e in args.encoders.split(",") if e]
    if not Path(args.equirl).is_file():
        sys.exit(f"equirl binary not found at {args.equirl} (set --equirl or EQUIRL; this script builds nothing)")
    device_args = ["--device", args.equirl_device] if args.equirl_device else []
    budget = Budget(args.total_timeout)
    rows, notes, records, raw = [], [], [], []
    devices = {"torch": set(), "equirl": set()}

    def add(what, t, pt, eq, **record):
        ratio = "—"
        if pt and eq:
            ratio = f"{pt[0] / eq[0]:.2f} ({pt[1] / eq[1]:.2f})"
        rows.append((what, t, fmt_cell(*(pt or (None, None))), fmt_cell(*(eq or (None, None))),
                     fmt_rate(pt[0] if pt else None), fmt_rate(eq[0] if eq else None), ratio))
        records.append(dict(what=what, threads=t,
                            pytorch_ms_median=pt[0] if pt else None, pytorch_ms_min=pt[1] if pt else None,
                            equirl_ms_median=eq[0] if eq else None, equirl_ms_min=eq[1] if eq else None,
                            **record))

    def stats(samples):
        return (statistics.median(samples), min(samples)) if samples else None

    for t in threads:
        # ---- encoders
        if encoders:
            print(f"[threads {t}] encoders", file=sys.stderr, flush=True)
            eq_samples = {}
            eq_err = None
            small = any(size != 128 for _, size in encoders)
            for _ in range(max(1, args.iters)):
                out, err = run_bounded([args.equirl, "bench", "nn", "--iters", "1", "--batch", "8",
                                        "--small", "true" if small else "false",
                                        "--layers", "false"] + device_args,
                                       equirl_env(t), budget, args.call_timeout)
                if err:
                    eq_err = err
                    break
                for key, v in parse_bench_nn(out).items():
                    eq_samples.setdefault(key, []).append(v)
            if eq_err:
                notes.append(f"equirl bench nn, {t} thread(s): {eq_err}")
            for n, size in encoders:
                pt, err = torch_worker(dict(task="encoder", threads=t, n=n, size=size, iters=args.iters, batch=8,
                                            device=tdev),
                                       t, budget, args.call_timeout)
                if err:
                    notes.append(f"PyTorch encoder n={n} {size}px, {t} thread(s): {err}")
                eq = eq_samples.get((n, size), [])
                if pt:
                    devices["torch"].add(pt["device"])
                    notes.append(f"encoder n={n} {size}px, {t} thread(s): params PyTorch {pt['params']}, "
                                 f"equirl {eq[0]['params'] if eq else '?'}; load1 at PyTorch start {pt['load']:.2f}")
                label = f"enc n={n} {size}x{size} b8"
                for what, key in (("fwd+bwd", "train"), ("fwd+bwd+Adam", None),
                                  ("inference", "inference"), ("exported", "exported")):
                    add(f"{label} {what}", t, stats(pt[what]) if pt else None,
                        stats([s[key] for s in eq]) if key and eq else None,
                        kind="equivariant", n=n, size=size, measurement=what,
                        pytorch_samples_ms=pt[what] if pt else None,
                        equirl_samples_ms=[s[key] for s in eq] if key and eq else None,
                        pytorch_params=pt["params"] if pt else None,
                        equirl_params=eq[0]["params"] if eq else None)
        # ---- updates
        for preset in presets:
            updates = args.paper_iters if preset == "paper" else args.updates
            print(f"[threads {t}] preset {preset}", file=sys.stderr, flush=True)
            out, err = run_bounded([args.equirl, "bench", "agents", "--preset", preset, "--algo", ",".join(algos),
                                    "--kind", ",".join(kinds), "--updates", str(updates)] + device_args,
                                   equirl_env(t), budget, args.call_timeout)
            eq = parse_bench_agents(out)
            raw.append(dict(preset=preset, threads=t, equirl_bench_agents_stdout=out))
            if err:
                notes.append(f"equirl bench agents {preset}, {t} thread(s): {err}")
            if equirl_device_line(out):
                devices["equirl"].add(equirl_device_line(out))
            for line in out.splitlines():
                if line.startswith("one update") and "load average" in line:
                    notes.append(f"equirl bench agents {preset}, {t} thread(s): load average at start "
                                 f"{line.rsplit('load average at start', 1)[1].strip()}")
            stem = Path(preset).stem
            for kind in kinds:
                pt, err = torch_worker(dict(task="agents", threads=t, preset=preset, algos=algos, updates=updates,
                                            kind=kind, device=tdev),
                                       t, budget, args.call_timeout)
                if err:
                    notes.append(f"PyTorch {preset} {kind} updates, {t} thread(s): {err}")
                if pt:
                    devices["torch"].add(pt["device"])
                # Equivariant rows keep their plain labels unless CNN rows stand beside them.
                prefix = KIND_LABEL[kind] if (kind == "cnn" or len(kinds) > 1) else ""
                for algo in algos:
                    e = eq.get((stem, algo, kind))
                    p = pt.get(algo) if pt else None
                    if p or e:
                        notes.append(f"{stem} {prefix}{algo.upper()}, {t} thread(s): params PyTorch "
                                     f"{p['params'] if p else '?'}, equirl {e['params'] if e else '?'}"
                                     + (f"; load1 at PyTorch start {pt['load']:.2f}" if pt else ""))
                    add(f"{stem} {prefix}{algo.upper()} update ({updates} timed)", t,
                        stats(p["ms"]) if p else None, (e["med_ms"], e["min_ms"]) if e else None,
                        kind=kind, preset=stem, algo=algo, updates=updates,
                        pytorch_samples_ms=p["ms"] if p else None,
                        pytorch_params=p["params"] if p else None,
                        equirl_params=e["params"] if e else None)

    print()
    print("| what | threads | PyTorch ms (median, min) | equirl ms (median, min) | PyTorch /s | equirl /s "
          "| PyTorch/equirl ratio |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(str(c) for c in r) + " |")
    print()
    import torch

    torch_devices = "; ".join(sorted(devices["torch"])) or "?"
    equirl_devices = "; ".join(sorted(devices["equirl"])) or (args.equirl_device or "cpu")
    print(f"torch {torch.__version__} (OMP_WAIT_POLICY {OMP_WAIT_POLICY}), --torch-device {tdev}: {torch_devices}; "
          f"equirl {args.equirl}, --device {args.equirl_device or '(default, cpu)'}: {equirl_devices}; "
          "PyTorch = e2cnn 0.2.3 on equivariant rows, plain torch.nn on CNN rows; "
          "/s = 1000 / median ms (updates/s on update rows); "
          "ratio = median ratio (min ratio), > 1: equirl faster; "
          f"equirl encoder samples = separate `bench nn --iters 1` processes; '—' = not measured by that system.")
    for n in notes:
        print(f"- {n}")
    if args.json:
        doc = dict(argv=sys.argv, torch=torch.__version__, torch_device=tdev, torch_devices=sorted(devices["torch"]),
                   equirl=args.equirl, equirl_device=args.equirl_device, equirl_devices=sorted(devices["equirl"]),
                   omp_wait_policy=OMP_WAIT_POLICY, rows=records, notes=notes, raw=raw)
        Path(args.json).write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main()
