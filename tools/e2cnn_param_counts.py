"""Reference parameter counts of e2cnn 0.2.3 layers, for equirl-nn's parity tests.

Prints, for each case of CASES (group, input type, output type, kernel size),
the number of learnable scalars of `e2cnn.nn.R2Conv(in, out, k)` with all
defaults (bias included), and the totals of the paper's reference networks
(SPEC.md §3). The Rust test `param_counts_match_e2cnn` in
crates/nn/tests/layers.rs holds the same table.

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


def paper_networks(n=64):
    gs = gspaces.Rot2dOnR2(8)
    reg = lambda k: nn.FieldType(gs, k * [gs.regular_repr])
    triv = lambda k: nn.FieldType(gs, k * [gs.trivial_repr])
    chain = [(triv(2), reg(n // 8), 1), (reg(n // 8), reg(n // 4), 1), (reg(n // 4), reg(n // 2), 1),
             (reg(n // 2), reg(n), 1), (reg(n), reg(2 * n), 1), (reg(2 * n), reg(n), 0), (reg(n), reg(n), 0)]
    encoder = sum(count(nn.R2Conv(i, o, 3, padding=p)) for i, o, p in chain)
    rho1 = [gs.irrep(1)]
    iql_head = count(nn.R2Conv(reg(n), nn.FieldType(gs, rho1 + 3 * [gs.trivial_repr]), 1))
    sac_head = count(nn.R2Conv(reg(n), nn.FieldType(gs, rho1 + 8 * [gs.trivial_repr]), 1))
    q1 = count(nn.R2Conv(reg(n) + nn.FieldType(gs, 3 * [gs.trivial_repr] + rho1), reg(n), 1))
    q2 = count(nn.R2Conv(triv(n), triv(1), 1))
    v = count(nn.R2Conv(reg(n), reg(n), 1)) + count(nn.R2Conv(reg(n), triv(1), 1))
    print(f"paper encoder (C8, n={n}): {encoder}")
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
