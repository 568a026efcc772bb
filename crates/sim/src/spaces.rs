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

/// Which camera an environment observes through.
///
/// The top-down heightmap is the paper's main setting: centred on the gripper and
/// world-aligned, so a rotation of the scene about the gripper rotates the image and the
/// networks' C_N symmetry is exact. The side view is the appendix's "latent symmetry"
/// setting: a fixed, skewed RGB-D camera ([`crate::side_view`]), on whose images SO(2)
/// acts only through the world, not as an image rotation.
///
/// Serialized as `"top-down"` / `"side"`; a config that leaves it out gets the top-down view,
/// and a top-down [`crate::EnvConfig`] serializes without the field, as before it existed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ObsView {
    /// Gripper-centred top-down depth heightmap: channels depth, holding (default).
    #[default]
    TopDown,
    /// Fixed side-view RGB-D camera: channels R, G, B, depth, holding.
    Side,
}

impl ObsView {
    /// Both views.
    pub const ALL: [ObsView; 2] = [Self::TopDown, Self::Side];

    /// The name used in configs and on the command line (`top-down`, `side`).
    pub fn name(self) -> &'static str {
        match self {
            Self::TopDown => "top-down",
            Self::Side => "side",
        }
    }

    /// Channels of an observation in this view: 2 (top-down) or 5 (side).
    pub fn channels(self) -> usize {
        self.channel_names().len()
    }

    /// The channels' names, in [`Observation::write_channels`] order.
    pub fn channel_names(self) -> &'static [&'static str] {
        match self {
            Self::TopDown => &["depth", "holding"],
            Self::Side => &["r", "g", "b", "depth", "holding"],
        }
    }

    /// Whether this is the top-down view (serde skips the default when serializing).
    pub fn is_top_down(&self) -> bool {
        *self == Self::TopDown
    }
}

impl std::fmt::Display for ObsView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ObsView {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|v| v.name() == s)
            .ok_or_else(|| SimError::InvalidConfig {
                field: "view",
                value: format!("{s:?}"),
                expected: "top-down or side",
            })
    }
}

/// One observation: an `H × H` depth image, the holding flag and, in the side view, an
/// `H × H` colour image.
///
/// Top-down ([`ObsView::TopDown`]): `depth` is metres below the camera plane, clipped to
/// [0, 0.32]; `rgb` is `None`. Side ([`ObsView::Side`]): `depth` is the distance along the
/// camera's optical axis (m, not the ray length; `far` = 3 m where no surface is hit) and
/// `rgb` holds the colour image; see [`crate::side_view`] for the camera and pixel layout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// Image side `H` in pixels.
    pub size: usize,
    /// Depth, `H·H` values, row 0 at the top. Top-down: column index along world +x, row
    /// index along world −y. Side: as the camera sees it (column along world +y).
    pub depth: Vec<f32>,
    /// Whether the gripper holds an object.
    pub holding: bool,
    /// Side view only: colour, `3·H·H` values in [0, 1], channel-major (all of R, then G,
    /// then B), each channel laid out as `depth`; `None` in the top-down view.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rgb: Option<Vec<f32>>,
}

impl Observation {
    /// The view this observation was rendered in: side if it carries colour.
    pub fn view(&self) -> ObsView {
        if self.rgb.is_some() {
            ObsView::Side
        } else {
            ObsView::TopDown
        }
    }

    /// Channels of [`Observation::write_channels`]: 2 (depth, holding) top-down, 5 (R, G, B,
    /// depth, holding) in the side view.
    pub fn channels(&self) -> usize {
        self.view().channels()
    }

    /// Writes the `C × H × H` channel layout (`C` = [`Observation::channels`]) into `out`
    /// (length `C·H·H`). Top-down: channel 0 depth, channel 1 the holding flag (0.0 or 1.0)
    /// tiled. Side: channels 0–2 R, G, B, channel 3 depth, channel 4 the holding flag.
    pub fn write_channels(&self, out: &mut [f32]) {
        let n = self.size * self.size;
        let c = self.channels();
        assert_eq!(
            out.len(),
            c * n,
            "output buffer must hold {c}·H·H values ({} view)",
            self.view()
        );
        let mut at = 0;
        if let Some(rgb) = &self.rgb {
            out[..3 * n].copy_from_slice(rgb);
            at = 3 * n;
        }
        out[at..at + n].copy_from_slice(&self.depth);
        out[at + n..].fill(if self.holding { 1.0 } else { 0.0 });
    }

    /// Writes `obs` one after another into `out` (resized to fit) in the
    /// `[n, C, H, H]` layout of a batch, each as [`Observation::write_channels`]
    /// lays it out, and returns C (0 for no observations): what every batched
    /// forward pass over observations (evaluation, online acting, analyses)
    /// feeds its network.
    ///
    /// # Panics
    /// If the observations do not all share one view and size.
    pub fn stack<'a>(obs: impl IntoIterator<Item = &'a Observation>, out: &mut Vec<f32>) -> usize {
        let mut obs = obs.into_iter().peekable();
        let Some(first) = obs.peek() else {
            out.clear();
            return 0;
        };
        let (c, size, view) = (first.channels(), first.size, first.view());
        let frame = c * size * size;
        out.clear();
        for o in obs {
            assert!(
                o.size == size && o.view() == view,
                "stacked observations must share one view and size: {view} {size} px, got {} {} px",
                o.view(),
                o.size
            );
            let at = out.len();
            out.resize(at + frame, 0.0);
            o.write_channels(&mut out[at..]);
        }
        c
    }

    /// The `C × H × H` channel layout as a new vector.
    pub fn to_channels(&self) -> Vec<f32> {
        let mut out = vec![0.0; self.channels() * self.size * self.size];
        self.write_channels(&mut out);
        out
    }

    /// The `size × size` window of this observation whose top-left pixel is `(row0, col0)`
    /// (every image channel cut alike, the holding flag kept).
    ///
    /// The latent-symmetry paper's side-view pipeline renders 152 px, trains on random
    /// 128 px crops and acts on the centre crop ([`Observation::centre_crop`]): run the env
    /// at `obs_size` 152 and crop here (the crop's field of view is then 128/152 of the
    /// camera's). Works on top-down observations too.
    ///
    /// # Panics
    /// If the window does not fit in the image.
    #[must_use]
    pub fn crop(&self, row0: usize, col0: usize, size: usize) -> Self {
        let n = self.size;
        assert!(
            row0 + size <= n && col0 + size <= n,
            "a {size} px window at ({row0}, {col0}) does not fit in {n} px"
        );
        let cut = |plane: &[f32]| -> Vec<f32> {
            (row0..row0 + size)
                .flat_map(|r| plane[r * n + col0..r * n + col0 + size].iter().copied())
                .collect()
        };
        Self {
            size,
            depth: cut(&self.depth),
            holding: self.holding,
            rgb: self
                .rgb
                .as_ref()
                .map(|rgb| rgb.chunks(n * n).flat_map(cut).collect()),
        }
    }

    /// The centred `size × size` window ([`Observation::crop`] at `((H − size)/2, (H −
    /// size)/2)`, rounded down).
    ///
    /// # Panics
    /// If `size` exceeds the image side.
    #[must_use]
    pub fn centre_crop(&self, size: usize) -> Self {
        assert!(
            size <= self.size,
            "a {size} px crop of a {} px image",
            self.size
        );
        let at = (self.size - size) / 2;
        self.crop(at, at, size)
    }

    /// The depth channel in the reference 8-bit encoding ([`crate::render::encode_depth`]);
    /// meant for the top-down view (side-view depths, 0.5–1 m, all encode to 204).
    pub fn depth_u8(&self) -> Vec<u8> {
        self.depth
            .iter()
            .map(|&d| crate::render::encode_depth(d))
            .collect()
    }
}
