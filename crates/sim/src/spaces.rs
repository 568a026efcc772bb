//! Action scaling and observation layout (docs/conventions.md).

use serde::{Deserialize, Serialize};

use crate::SimError;

/// Metres moved per unit of `dx`, `dy`, `dz` in network space.
pub const DPOS: f32 = 0.05;
/// Component names of an action, in order.
pub const ACTION_NAMES: [&str; 5] = ["p", "dx", "dy", "dz", "dtheta"];

/// An action in network space `(p, dx, dy, dz, dθ) ∈ [−1, 1]^5`.
///
/// Decoding policy: a NaN or infinite component is an error ([`SimError::NonFiniteAction`]);
/// a finite component outside [−1, 1] is clamped to it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Action(pub [f32; 5]);

/// An action decoded into physical units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Commanded open ratio in [0, 1] (0 closed, 1 open).
    pub open_ratio: f32,
    /// Displacement of the grasp point (m), world frame.
    pub delta: [f32; 3],
    /// Yaw change (rad).
    pub dyaw: f32,
}

impl Action {
    /// An action from its five components.
    pub fn new(p: f32, dx: f32, dy: f32, dz: f32, dtheta: f32) -> Self {
        Self([p, dx, dy, dz, dtheta])
    }

    /// An action from a slice of exactly five values.
    pub fn from_slice(values: &[f32]) -> Result<Self, SimError> {
        let arr: [f32; 5] = values
            .try_into()
            .map_err(|_| SimError::ActionLength { len: values.len() })?;
        Ok(Self(arr))
    }

    /// The components after the decoding policy: an error on NaN/∞, else clamped to [−1, 1].
    pub fn clamped(&self) -> Result<[f32; 5], SimError> {
        let mut out = self.0;
        for (index, v) in out.iter_mut().enumerate() {
            if !v.is_finite() {
                return Err(SimError::NonFiniteAction {
                    index,
                    name: ACTION_NAMES[index],
                    value: *v,
                });
            }
            *v = v.clamp(-1.0, 1.0);
        }
        Ok(out)
    }

    /// Physical command: p ↦ open ratio (p + 1)/2; dx, dy, dz × [`DPOS`]; dθ × `drot`.
    pub fn decode(&self, drot: f32) -> Result<Command, SimError> {
        let [p, dx, dy, dz, dt] = self.clamped()?;
        Ok(Command {
            open_ratio: 0.5 * (p + 1.0),
            delta: [dx * DPOS, dy * DPOS, dz * DPOS],
            dyaw: dt * drot,
        })
    }

    /// The network-space action for a physical command (no clamping beyond [−1, 1]).
    pub fn encode(open_ratio: f32, delta: [f32; 3], dyaw: f32, drot: f32) -> Self {
        let c = |v: f32| v.clamp(-1.0, 1.0);
        Self([
            c(2.0 * open_ratio - 1.0),
            c(delta[0] / DPOS),
            c(delta[1] / DPOS),
            c(delta[2] / DPOS),
            c(dyaw / drot),
        ])
    }
}

/// One observation: an `H × H` depth image (row-major, metres below the camera plane,
/// clipped to [0, 0.32]) and the holding flag.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// Image side `H` in pixels.
    pub size: usize,
    /// Depth, `H·H` values, row 0 at the top (world +y), column index along world +x.
    pub depth: Vec<f32>,
    /// Whether the gripper holds an object.
    pub holding: bool,
}

impl Observation {
    /// Writes the `2 × H × H` channel layout into `out` (length `2·H·H`): channel 0 depth,
    /// channel 1 the holding flag (0.0 or 1.0) tiled.
    pub fn write_channels(&self, out: &mut [f32]) {
        let n = self.size * self.size;
        assert_eq!(out.len(), 2 * n, "output buffer must hold 2·H·H values");
        out[..n].copy_from_slice(&self.depth);
        out[n..].fill(if self.holding { 1.0 } else { 0.0 });
    }

    /// The `2 × H × H` channel layout as a new vector.
    pub fn to_channels(&self) -> Vec<f32> {
        let mut out = vec![0.0; 2 * self.size * self.size];
        self.write_channels(&mut out);
        out
    }

    /// The depth channel in the reference 8-bit encoding ([`crate::render::encode_depth`]).
    pub fn depth_u8(&self) -> Vec<u8> {
        self.depth
            .iter()
            .map(|&d| crate::render::encode_depth(d))
            .collect()
    }
}
