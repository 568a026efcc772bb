//! Writes the sampled steerable bases of a few representation pairs as JSON,
//! for `tools/e2cnn_basis_span.py` to compare with e2cnn 0.2.3's:
//!
//! ```sh
//! cargo run --release -p equirl-nn --example dump_basis -- /tmp/equirl_basis.json
//! /work/venvs/e2cnn/bin/python tools/e2cnn_basis_span.py /tmp/equirl_basis.json
//! ```

use equirl_nn::basis::{RingParams, block_basis};
use equirl_nn::{GSpace, Group};

/// (group, input representation, output representation, kernel size).
const CASES: &[(&str, &str, &str, usize)] = &[
    ("C4", "regular", "regular", 3),
    ("C8", "trivial", "regular", 5),
    ("C8", "regular", "irrep1", 3),
    ("C8", "irrep2", "irrep3", 7),
    ("D4", "trivial", "regular", 3),
    ("D4", "regular", "regular", 5),
    ("D4", "regular", "irrep1,0", 3),
    ("D4", "irrep1,1", "regular", 3),
    ("D4", "regular", "irrep1,1", 5),
    ("D4", "irrep1,1", "irrep1,1", 7),
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args()
        .nth(1)
        .ok_or("usage: dump_basis OUT.json")?;
    let mut cases = Vec::new();
    for &(g, a, b, k) in CASES {
        let gs = GSpace::new(g.parse::<Group>()?);
        let input = gs.parse_type(a)?.reprs()[0].clone();
        let output = gs.parse_type(b)?.reprs()[0].clone();
        let basis = block_basis(&input, &output, &RingParams::e2cnn_default(k)?)
            .ok_or_else(|| format!("{g}: empty basis {a} -> {b}"))?;
        let data: Vec<String> = basis.data.iter().map(|v| format!("{v:.12e}")).collect();
        cases.push(format!(
            "{{\"group\":\"{g}\",\"in\":\"{a}\",\"out\":\"{b}\",\"k\":{k},\"dim\":{},\"out_size\":{},\"in_size\":{},\"data\":[{}]}}",
            basis.dim(),
            basis.out_size,
            basis.in_size,
            data.join(",")
        ));
    }
    // atomic write: temp file in the same folder, then rename
    let tmp = format!("{path}.tmp");
    std::fs::write(&tmp, format!("[{}]\n", cases.join(",\n")))?;
    std::fs::rename(&tmp, &path)?;
    println!("wrote {} bases to {path}", CASES.len());
    Ok(())
}
