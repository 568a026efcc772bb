"""Checks that equirl-nn's steerable bases span the same kernel spaces as e2cnn 0.2.3's.

Reads the JSON written by `cargo run --release -p equirl-nn --example dump_basis -- FILE`
and, for each (group, input repr, output repr, kernel) case, samples e2cnn's
default basis (`R2Conv(..., basisexpansion='blocks')`), then reports both
dimensions and the relative residual of projecting each basis onto the
other's span (≈ 1e-8, float32 precision, when the spaces agree).

D_N: equirl orders the mirrored half of a regular field as flip·rot^k, e2cnn
as rot^k·flip = flip·rot^(-k), so channel N + k is matched with e2cnn's
channel N + (-k mod N) before comparing; and equirl's 2-dim irreps act on
(x, y) while e2cnn's (mirror axis at 90°) act on (y, -x), so those fields are
mapped by R = rot(90°): K_equirl = R_out K_e2cnn R_in^T.

Setup of the virtualenv: see the docstring of tools/e2cnn_param_counts.py.
Run: /work/venvs/e2cnn/bin/python tools/e2cnn_basis_span.py FILE
"""

import json
import sys

import numpy as np
from e2cnn import gspaces, nn


def gspace(name):
    n = int(name[1:])
    return gspaces.Rot2dOnR2(n) if name[0] == "C" else gspaces.FlipRot2dOnR2(n)


def representation(gs, name):
    if name == "trivial":
        return gs.trivial_repr
    if name == "regular":
        return gs.regular_repr
    ids = name[len("irrep"):]
    return gs.irrep(*map(int, ids.split(","))) if "," in ids else gs.irrep(int(ids))


def e2cnn_basis(case):
    gs = gspace(case["group"])
    ri, ro = representation(gs, case["in"]), representation(gs, case["out"])
    conv = nn.R2Conv(nn.FieldType(gs, [ri]), nn.FieldType(gs, [ro]), case["k"])
    block = getattr(conv.basisexpansion, f"block_expansion_{(ri.name, ro.name)}")
    basis = block.sampled_basis.detach().numpy()  # (dim, out, in, k*k)
    if case["group"][0] == "D":
        n = int(case["group"][1:])

        def perm(size):
            if size != 2 * n:
                return np.arange(size)
            return np.array(list(range(n)) + [n + (-j) % n for j in range(n)])

        basis = basis[:, perm(basis.shape[1])][:, :, perm(basis.shape[2])]
        rot = np.array([[0.0, -1.0], [1.0, 0.0]])
        if case["out"].startswith("irrep") and ro.size == 2:
            basis = np.einsum("ab,dbip->daip", rot, basis)
        if case["in"].startswith("irrep") and ri.size == 2:
            basis = np.einsum("doap,ba->dobp", basis, rot)
    return basis.reshape(basis.shape[0], -1)


def residual(a, b):
    """Relative part of the rows of a outside the row space of b."""
    return np.linalg.norm(a - a @ np.linalg.pinv(b) @ b) / np.linalg.norm(a)


def main(path):
    worst = 0.0
    for case in json.load(open(path)):
        ours = np.array(case["data"]).reshape(case["dim"], -1)
        theirs = e2cnn_basis(case)
        r1, r2 = residual(theirs, ours), residual(ours, theirs)
        worst = max(worst, r1, r2)
        same_dim = ours.shape[0] == theirs.shape[0]
        print(f"{case['group']} {case['in']} -> {case['out']} k{case['k']}: dim {ours.shape[0]} "
              f"(e2cnn {theirs.shape[0]}{'' if same_dim else ' MISMATCH'}), "
              f"e2cnn outside ours {r1:.1e}, ours outside e2cnn {r2:.1e}")
        if not same_dim:
            worst = float("inf")
    print(f"worst residual {worst:.1e}: {'same spaces' if worst < 1e-5 else 'SPACES DIFFER'}")


if __name__ == "__main__":
    main(sys.argv[1])
