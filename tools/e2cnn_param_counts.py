"""Reference parameter counts of e2cnn 0.2.3 layers, for equirl-nn's parity tests.

Prints, for each case of CASES (group, input type, output type, kernel size),
the number of learnable scalars of `e2cnn.nn.R2Conv(in, out, k)` with all
defaults (bias included), and the totals of the paper's reference networks
(SPEC.md §3): C8 with the top-down view's 2 input channels, and D4
(`FlipRot2dOnR2(4)`, default reflection axis π/2) with the side view's 5.
The Rust test `param_counts_match_e2cnn` in crates/nn/tests/layers.rs holds
the same table, and `paper_preset_parameter_counts_match_the_reference` /
`d4_side_view_parameter_counts_match_e2cnn` in crates/agents/src/nets/equi.rs
the totals.

Setup (scratch virtualenv, not needed by the build or the tests):

    python3 -m venv /work/venvs/e2cnn
    /work/venvs/e2cnn/bin/pip install e2cnn==0.2.3 torch numpy scipy sympy

e2cnn 0.2.3 predates torch 2 / numpy 2; apply three mechanical fixes in the
installed package: in nn/modules/r2_conv/basisexpansion_singleblock.py cast
the mask to bool (`mask.astype(bool)`, `norms.to(torch.bool)`); replace
`.tostring()` by `.tobytes()`; replace `np.array(x, copy=False)` by
`np.asarray(x)`. Then run:

    /work/venvs/e2cnn/bin/python tools/e2cnn_param_counts.py

Type descriptions use equirl's grammar: `NxNAME` terms joined by `+`, NAME in
trivial, regular, irrepK (C_N) or irrepJ,K (D_N).
"""

from e2cnn import gspaces, nn

CASES = [
    ("C8", "2xtrivial", "8xregular", 3),
    ("C8", "8xregular", "16xregular", 3),
    ("C8", "64xregular", "1xirrep1+8xtrivial", 1),
    ("C8", "64xregular+3xtrivial+1xirrep1", "64xregular", 1),
    ("C8", "2xirrep2+1xirrep4+1xtrivial", "2xirrep3+1xregular", 5),
    ("C8", "4xregular", "4xregular", 7),
    ("C4", "3xtrivial", "4xregular", 5),
    ("C4", "2xregular+1xirrep1", "3xregular+2xirrep1+1xirrep2", 3),
    ("C4", "4xregular", "2xirrep1+1xtrivial", 5),
    ("C4", "1xtrivial", "1xtrivial", 1),
    ("C4", "2xregular+1xtrivial+1xregular", "1xirrep2+2xregular", 3),
    ("D4", "2xtrivial", "4xregular", 3),
    ("D4", "2xregular", "2xregular+1xirrep1,1", 5),
    ("D4", "1xirrep1,1+1xirrep1,0+1xirrep0,2", "2xregular+1xirrep1,2", 3),
    ("D4", "3xregular", "4xtrivial", 1),
    ("D4", "2xregular", "2xregular", 7),
    ("C1", "2xtrivial", "3xtrivial", 3),
    ("D1", "1xregular+1xtrivial", "2xregular", 5),
    ("D1", "1xregular", "2xregular+1xirrep1,0", 3),
    ("C2", "1xregular+1xirrep1", "1xregular", 5),
    ("C3", "2xregular+1xirrep1", "1xirrep1+2xtrivial", 7),
    ("C5", "1xregular+1xirrep2", "2xregular", 3),
    ("D3", "2xregular+1xirrep1,1", "1xregular+1xirrep1,0", 5),
    ("D5", "1xregular+1xirrep1,2", "2xregular", 3),
    # D4 nets of the side-view experiment: 5 input channels, and the action
    # (p, dx, dy, dz, dθ) = trivial + irrep1,1 + trivial + irrep1,0.
    ("D4", "5xtrivial", "8xregular", 3),
    ("D4", "8xregular", "1xtrivial+1xirrep1,1+1xtrivial+1xirrep1,0", 1),
    ("D4", "8xregular+1xtrivial+1xirrep1,1+1xtrivial+1xirrep1,0", "8xregular", 1),
]


def gspace(name):
    n = int(name[1:])
    if name[0] == "C":
        return gspaces.Rot2dOnR2(n) if n > 1 else gspaces.TrivialOnR2()
    return gspaces.FlipRot2dOnR2(n) if n > 1 else gspaces.Flip2dOnR2()


def field_type(gs, spec):
    reprs = []
    for term in spec.split("+"):
        count, name = term.split("x", 1)
        if name == "trivial":
            r = gs.trivial_repr
        elif name == "regular":
            r = gs.regular_repr
        elif "," in name:
            j, k = name[len("irrep"):].split(",")
            # D1 is e2cnn's Flip2dOnR2 on C2, whose irrep(j) is equirl's (j, 0)
            r = gs.irrep(int(j)) if isinstance(gs, gspaces.Flip2dOnR2) else gs.irrep(int(j), int(k))
        else:
            r = gs.irrep(int(name[len("irrep"):]))
        reprs += int(count) * [r]
    return nn.FieldType(gs, reprs)


def count(module):
    return sum(p.numel() for p in module.parameters())


def paper_networks(group="C8", in_channels=2, n=64):
    """Totals of the paper's networks (SPEC.md §3) for C_N or D_N.

    The action (p, dx, dy, dz, dθ) is typed trivial + ρ1 + trivial + dθ's
    type: ρ1 is irrep(1) of C_N, irrep(1, 1) of D_N; dθ is trivial for C_N
    and irrep(1, 0) for D_N (rotations act trivially, the mirror by -1).
    """
    gs = gspace(group)
    reg = lambda k: nn.FieldType(gs, k * [gs.regular_repr])
    triv = lambda k: nn.FieldType(gs, k * [gs.trivial_repr])
    dihedral = group[0] == "D"
    rho1 = gs.irrep(1, 1) if dihedral else gs.irrep(1)
    dtheta = gs.irrep(1, 0) if dihedral else gs.trivial_repr
    action = nn.FieldType(gs, [gs.trivial_repr, rho1, gs.trivial_repr, dtheta])
    chain = [(triv(in_channels), reg(n // 8), 1), (reg(n // 8), reg(n // 4), 1), (reg(n // 4), reg(n // 2), 1),
             (reg(n // 2), reg(n), 1), (reg(n), reg(2 * n), 1), (reg(2 * n), reg(n), 0), (reg(n), reg(n), 0)]
    encoder = sum(count(nn.R2Conv(i, o, 3, padding=p)) for i, o, p in chain)
    iql_head = count(nn.R2Conv(reg(n), action, 1))
    sac_head = count(nn.R2Conv(reg(n), action + triv(5), 1))
    q1 = count(nn.R2Conv(reg(n) + action, reg(n), 1))
    q2 = count(nn.R2Conv(triv(n), triv(1), 1))
    v = count(nn.R2Conv(reg(n), reg(n), 1)) + count(nn.R2Conv(reg(n), triv(1), 1))
    name = f"{group}, {in_channels} input channels, n={n}"
    if (group, in_channels) == ("C8", 2):
        name = f"C8, n={n}"  # the original line, unchanged
    print(f"paper encoder ({name}): {encoder}")
    print(f"paper SAC/CQL actor: {encoder + sac_head}")
    print(f"paper IQL actor (+5 log-std): {encoder + iql_head + 5}")
    print(f"paper critic (2 heads): {encoder + 2 * (q1 + q2)}")
    print(f"paper value: {encoder + v}")


if __name__ == "__main__":
    for g, i, o, k in CASES:
        gs = gspace(g)
        conv = nn.R2Conv(field_type(gs, i), field_type(gs, o), k)
        print(f'("{g}", "{i}", "{o}", {k}, {count(conv)}),')
    paper_networks()
    # the latent-symmetry paper's side-view nets: D4, R, G, B, depth, holding flag
    paper_networks("D4", in_channels=5)
