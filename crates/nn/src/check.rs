//! Equivariance checks usable from any crate's tests: compare f(g·x) with
//! g·f(x) for every testing element g.
//!
//! Rotations by multiples of 90° and mirrors permute pixels exactly, so they
//! are checked on i.i.d. Gaussian inputs over the whole output map and should
//! agree to float precision. Other angles (45° in C8) need interpolation,
//! which only approximates the continuous rotation: they are checked on
//! smooth inputs that fade to zero outside a centred disk, comparing the
//! outputs on a smaller centred disk, as e2cnn's own `check_equivariance`
//! does with its smooth test image.

use std::fmt;

use burn::tensor::{Device, Tensor, TensorData};

use crate::error::{NnError, Result};
use crate::field::{FieldType, GeometricTensor};
use crate::group::{Group, GroupElement};
use crate::rng::SplitMix64;

/// Settings of an equivariance check.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckOptions {
    /// Side of the square random inputs (default: 32). Choose it so that
    /// every stride and pooling window tiles the map symmetrically (e.g. a
    /// multiple of 2^pools), or 90° rotations will not commute exactly.
    pub size: usize,
    /// Batch size (default: 2).
    pub batch: usize,
    /// Seed of the input generator (default: 0).
    pub seed: u64,
    /// Radius of the compared disk for interpolated elements, as a fraction
    /// of half the output side (default: 0.5).
    pub disk_fraction: f64,
}

impl Default for CheckOptions {
    fn default() -> Self {
        Self {
            size: 32,
            batch: 2,
            seed: 0,
            disk_fraction: 0.5,
        }
    }
}

/// One input of the function under test.
#[derive(Clone, Debug)]
pub struct InputSpec {
    /// Its field type.
    pub ty: FieldType,
    /// Its spatial side (1 for a vector such as an action).
    pub size: usize,
}

/// The measured error of one group element.
#[derive(Clone, Debug, PartialEq)]
pub struct ElementError {
    /// The element.
    pub element: GroupElement,
    /// Whether it maps the pixel grid onto itself (no interpolation).
    pub exact: bool,
    /// max |f(gx) − g f(x)| / max |g f(x)| over the compared region.
    pub max_rel: f64,
    /// ‖f(gx) − g f(x)‖₂ / ‖g f(x)‖₂ over the compared region.
    pub rms_rel: f64,
    /// max |f(gx) − g f(x)|.
    pub max_abs: f64,
}

/// Errors of all testing elements.
#[derive(Clone, Debug, PartialEq)]
pub struct EquivarianceReport {
    /// The group.
    pub group: Group,
    /// One entry per testing element, in [`Group::testing_elements`] order.
    pub errors: Vec<ElementError>,
}

impl EquivarianceReport {
    /// Largest `max_rel` over the grid-exact elements.
    pub fn max_exact_rel(&self) -> f64 {
        self.errors
            .iter()
            .filter(|e| e.exact)
            .map(|e| e.max_rel)
            .fold(0.0, f64::max)
    }

    /// Largest `rms_rel` over the interpolated elements (0 if there are none).
    pub fn max_interpolated_rms_rel(&self) -> f64 {
        self.errors
            .iter()
            .filter(|e| !e.exact)
            .map(|e| e.rms_rel)
            .fold(0.0, f64::max)
    }
}

impl fmt::Display for EquivarianceReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{:<12} {:>8} {:>11} {:>11} {:>11}  input",
            "element", "angle", "max_rel", "rms_rel", "max_abs"
        )?;
        for e in &self.errors {
            let deg = self.group.angle(e.element).to_degrees();
            writeln!(
                f,
                "{:<12} {:>7.1}° {:>11.3e} {:>11.3e} {:>11.3e}  {}",
                e.element.to_string(),
                deg,
                e.max_rel,
                e.rms_rel,
                e.max_abs,
                if e.exact {
                    "random, exact grid map"
                } else {
                    "smooth, disk-masked, interpolated"
                }
            )?;
        }
        Ok(())
    }
}

/// Checks a function of one geometric tensor. The function may be a layer, a
/// stack or a whole network; its output type is taken from its result.
pub fn check_equivariance<F>(
    f: F,
    in_type: &FieldType,
    options: &CheckOptions,
    device: &Device,
) -> Result<EquivarianceReport>
where
    F: Fn(GeometricTensor) -> Result<GeometricTensor>,
{
    let spec = [InputSpec {
        ty: in_type.clone(),
        size: options.size,
    }];
    check_equivariance_multi(
        |mut xs| f(xs.pop().expect("one input")),
        &spec,
        options,
        device,
    )
}

/// Checks a function of several geometric tensors (e.g. a critic taking an
/// image and an action given as a 1 × 1 map of trivial and ρ1 fields); all
/// inputs are transformed by the same element. `options.size` is ignored in
/// favour of each input's own size.
pub fn check_equivariance_multi<F>(
    f: F,
    inputs: &[InputSpec],
    options: &CheckOptions,
    device: &Device,
) -> Result<EquivarianceReport>
where
    F: Fn(Vec<GeometricTensor>) -> Result<GeometricTensor>,
{
    let group = match inputs.first() {
        Some(i) => i.ty.group(),
        None => {
            return Err(NnError::InvalidArgument {
                context: "check_equivariance".into(),
                name: "inputs".into(),
                value: "[]".into(),
                expected: "at least one input".into(),
            });
        }
    };
    if let Some(bad) = inputs.iter().find(|i| i.ty.group() != group) {
        return Err(NnError::GroupMismatch {
            context: "check_equivariance: inputs".into(),
            expected: group.to_string(),
            found: bad.ty.group().to_string(),
        });
    }
    let mut rng = SplitMix64::new(options.seed);
    let make = |smooth: bool, rng: &mut SplitMix64| -> Result<Vec<GeometricTensor>> {
        inputs
            .iter()
            .map(|spec| {
                let c = spec.ty.size();
                let data = if smooth {
                    smooth_input(rng, options.batch, c, spec.size)
                } else {
                    (0..options.batch * c * spec.size * spec.size)
                        .map(|_| rng.normal() as f32)
                        .collect()
                };
                let t = Tensor::<4>::from_data(
                    TensorData::new(data, [options.batch, c, spec.size, spec.size]),
                    device,
                );
                GeometricTensor::new(t, spec.ty.clone())
            })
            .collect()
    };
    let random = make(false, &mut rng)?;
    let smooth = make(true, &mut rng)?;
    let y_random = f(random.clone())?;
    let y_smooth = f(smooth.clone())?;

    let mut errors = Vec::new();
    for g in group.testing_elements() {
        let exact = group.is_grid_exact(g);
        let (xs, y) = if exact {
            (&random, &y_random)
        } else {
            (&smooth, &y_smooth)
        };
        let expected = y.transform(g)?;
        let moved: Vec<GeometricTensor> =
            xs.iter().map(|x| x.transform(g)).collect::<Result<_>>()?;
        let got = f(moved)?;
        got.expect_type(expected.ty(), "check_equivariance: output type of f(g·x)")?;
        let dims = expected.tensor().dims();
        let a = values(expected.into_tensor());
        let b = values(got.into_tensor());
        let mask = if exact {
            None
        } else {
            Some(disk_mask(dims[2], dims[3], options.disk_fraction))
        };
        errors.push(compare(
            g,
            exact,
            &a,
            &b,
            mask.as_deref(),
            dims[2] * dims[3],
        ));
    }
    Ok(EquivarianceReport { group, errors })
}

fn values(t: Tensor<4>) -> Vec<f32> {
    t.into_data()
        .try_into_vec_as::<f32>()
        .expect("float data converts to f32")
}

fn compare(
    g: GroupElement,
    exact: bool,
    a: &[f32],
    b: &[f32],
    mask: Option<&[bool]>,
    plane: usize,
) -> ElementError {
    let (mut max_d, mut max_a, mut sum_d, mut sum_a) = (0f64, 0f64, 0f64, 0f64);
    for (i, (&x, &y)) in a.iter().zip(b).enumerate() {
        if let Some(m) = mask
            && !m[i % plane]
        {
            continue;
        }
        let (x, d) = (f64::from(x), f64::from(x) - f64::from(y));
        max_d = max_d.max(d.abs());
        max_a = max_a.max(x.abs());
        sum_d += d * d;
        sum_a += x * x;
    }
    let rel = |num: f64, den: f64| if den > 1e-30 { num / den } else { num };
    ElementError {
        element: g,
        exact,
        max_rel: rel(max_d, max_a),
        rms_rel: rel(sum_d.sqrt(), sum_a.sqrt()),
        max_abs: max_d,
    }
}

/// Pixels within `fraction` of half the side from the centre; everything for
/// maps too small to have an interior.
fn disk_mask(h: usize, w: usize, fraction: f64) -> Vec<bool> {
    if h < 3 || w < 3 {
        return vec![true; h * w];
    }
    let (ch, cw) = ((h as f64 - 1.0) / 2.0, (w as f64 - 1.0) / 2.0);
    let radius = fraction * h.min(w) as f64 / 2.0;
    (0..h * w)
        .map(|p| {
            let (r, c) = ((p / w) as f64 - ch, (p % w) as f64 - cw);
            r.hypot(c) <= radius
        })
        .collect()
}

/// Per channel, a sum of Gaussian bumps (width side/8) centred inside half
/// the radius, faded to zero by a cos² window between 0.6 and 0.9 of the
/// radius: smooth enough for bilinear rotation to be accurate and zero where
/// a rotation would move content off the grid.
fn smooth_input(rng: &mut SplitMix64, batch: usize, channels: usize, size: usize) -> Vec<f32> {
    if size < 4 {
        // a vector-like input: constant per channel, rotation acts on the fibre only
        let per: Vec<f32> = (0..batch * channels).map(|_| rng.normal() as f32).collect();
        return per
            .iter()
            .flat_map(|&v| std::iter::repeat_n(v, size * size))
            .collect();
    }
    let c = (size as f64 - 1.0) / 2.0;
    let radius = size as f64 / 2.0;
    let sigma = (size as f64 / 8.0).max(1.0);
    let mut out = Vec::with_capacity(batch * channels * size * size);
    for _ in 0..batch * channels {
        let bumps: Vec<(f64, f64, f64)> = (0..8)
            .map(|_| {
                let (r, a) = (
                    0.5 * radius * rng.uniform().sqrt(),
                    2.0 * std::f64::consts::PI * rng.uniform(),
                );
                (c + r * a.cos(), c + r * a.sin(), rng.normal())
            })
            .collect();
        for p in 0..size * size {
            let (y, x) = ((p / size) as f64, (p % size) as f64);
            let d = (y - c).hypot(x - c) / radius;
            let window = if d <= 0.6 {
                1.0
            } else if d >= 0.9 {
                0.0
            } else {
                (std::f64::consts::FRAC_PI_2 * (d - 0.6) / 0.3)
                    .cos()
                    .powi(2)
            };
            let v: f64 = bumps
                .iter()
                .map(|&(by, bx, amp)| {
                    amp * (-((y - by).powi(2) + (x - bx).powi(2)) / (2.0 * sigma * sigma)).exp()
                })
                .sum();
            out.push((v * window) as f32);
        }
    }
    out
}
