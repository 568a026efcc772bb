//! `R2Conv`: the steerable convolution between two field types.
//!
//! The filter is a learnable linear combination of the fixed steerable basis
//! ([`crate::basis`]): for each pair of (input, output) representations the
//! coefficients of all field pairs of that kind are one matrix, and one matmul
//! with the sampled basis expands them, followed by a plain `conv2d`. Biases
//! exist only on trivial irreps of the output (anything else would break
//! equivariance) and are mapped to channels through the change of basis.
//!
//! On a device that tracks gradients the filter is expanded in every forward
//! pass; otherwise (after `valid()`, or on a plain device) it is expanded once
//! and cached until the parameters change. [`R2Conv::export`] turns a trained
//! layer into a plain burn `Conv2d`.

use std::collections::BTreeMap;
use std::sync::{Arc, OnceLock};

use burn::config::Config;
use burn::module::{
    Content, Devices, Module, ModuleDisplay, ModuleDisplayDefault, ModuleMapper, ModuleVisitor,
    Param,
};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};

use crate::basis::{BasisElement, RingParams, block_basis};
use crate::error::NnError;
use crate::field::{FieldType, GeometricTensor};
use crate::group::IrrepId;
use crate::repr::Representation;
use crate::rng::SplitMix64;

/// Configuration of an [`R2Conv`].
#[derive(Config, Debug)]
pub struct R2ConvConfig {
    /// Field type of the input.
    pub in_type: FieldType,
    /// Field type of the output.
    pub out_type: FieldType,
    /// Side of the square filter: odd, e.g. 1, 3, 5, 7.
    pub kernel_size: usize,
    /// Zero padding on every side (default: 0).
    #[config(default = 0)]
    pub padding: usize,
    /// Stride (default: 1).
    #[config(default = 1)]
    pub stride: usize,
    /// Whether to learn biases on the output's trivial irreps (default: true).
    #[config(default = true)]
    pub bias: bool,
    /// Seed of the coefficient initialisation; `None` draws from the
    /// device's generator (set by `device.seed(s)`, shared by all threads)
    /// (default: None).
    #[config(default = "None")]
    pub seed: Option<u64>,
}

/// A group of fields of one representation inside a field type.
#[derive(Clone, Debug)]
struct ReprGroup {
    repr: Representation,
    /// Positions of the fields in the type.
    fields: Vec<usize>,
}

/// One non-empty (input representation, output representation) block.
#[derive(Clone, Debug)]
struct Pair {
    in_group: usize,
    out_group: usize,
    elements: Vec<BasisElement>,
}

/// Static description of a layer: types, hyper-parameters and where each
/// block of the expanded filter goes.
#[derive(Clone, Debug)]
struct Layout {
    in_type: FieldType,
    out_type: FieldType,
    kernel_size: usize,
    padding: usize,
    stride: usize,
    in_groups: Vec<ReprGroup>,
    out_groups: Vec<ReprGroup>,
    pairs: Vec<Pair>,
    /// For each actual input channel, its index in the grouped order; `None`
    /// when the grouped order is the actual one.
    in_index: Option<Vec<i64>>,
    /// Same for output channels.
    out_index: Option<Vec<i64>>,
}

/// Size of one (input repr, output repr) block of the basis, for inspection.
#[derive(Clone, Debug, PartialEq)]
pub struct BlockSummary {
    /// Input representation name.
    pub in_repr: String,
    /// Output representation name.
    pub out_repr: String,
    /// How many input fields of that representation.
    pub in_fields: usize,
    /// How many output fields of that representation.
    pub out_fields: usize,
    /// Basis elements per field pair.
    pub basis_dim: usize,
    /// Basis elements per (input irrep, output irrep) pair within the block.
    pub per_irrep_pair: Vec<(IrrepId, IrrepId, usize)>,
}

/// The largest expanded filter a layer may have (2^28 f32 values, 1 GiB):
/// beyond it the basis and the expansion would not fit in memory, so
/// [`R2ConvConfig::init`] refuses it before allocating anything.
pub const MAX_FILTER_ELEMENTS: u128 = 1 << 28;

/// A steerable convolution: equivariant map between two field types.
#[derive(Module, Debug)]
pub struct R2Conv {
    /// Expansion coefficients, one `[out_fields, in_fields, basis_dim]`
    /// tensor per non-empty representation pair.
    weights: Vec<Param<Tensor<3>>>,
    /// One bias per trivial irrep of the output type.
    bias: Option<Param<Tensor<1>>>,
    /// Sampled basis per pair, `[basis_dim, out_size·in_size·k·k]`; a
    /// constant: not a parameter, not trained, not saved.
    basis: Vec<Tensor<2>>,
    /// Maps the trivial-irrep biases to output channels, `[out_channels, n_bias]`.
    bias_expansion: Option<Tensor<2>>,
    /// The filter expanded once for inference.
    cache: FilterCache,
    #[module(skip)]
    layout: Arc<Layout>,
}

impl R2ConvConfig {
    /// Builds the layer: samples the basis for every pair of representations
    /// and draws the coefficients with e2cnn's generalised He initialisation
    /// (variance-preserving for the normalised basis), biases zero. The draws
    /// come from `seed` if set (same seed, same layer, whatever else runs),
    /// else from the device's generator.
    pub fn init(&self, device: &Device) -> crate::Result<R2Conv> {
        let ctx = "R2ConvConfig::init";
        if self.in_type.gspace() != self.out_type.gspace() {
            return Err(NnError::GroupMismatch {
                context: format!("{ctx}: input and output types"),
                expected: self.in_type.group().to_string(),
                found: self.out_type.group().to_string(),
            });
        }
        if self.stride == 0 {
            return Err(NnError::InvalidArgument {
                context: ctx.into(),
                name: "stride".into(),
                value: "0".into(),
                expected: "a stride ≥ 1".into(),
            });
        }
        for (name, ty) in [("in_type", &self.in_type), ("out_type", &self.out_type)] {
            if ty.is_empty() {
                return Err(NnError::InvalidArgument {
                    context: ctx.into(),
                    name: name.into(),
                    value: ty.to_string(),
                    expected: "at least one field".into(),
                });
            }
        }
        let filter = (self.out_type.size() as u128)
            * (self.in_type.size() as u128)
            * (self.kernel_size as u128).pow(2);
        if filter > MAX_FILTER_ELEMENTS {
            return Err(NnError::InvalidArgument {
                context: ctx.into(),
                name: "in_type × out_type × kernel²".into(),
                value: format!(
                    "{} × {} × {}² = {filter} filter elements",
                    self.in_type.size(),
                    self.out_type.size(),
                    self.kernel_size
                ),
                expected: format!("at most {MAX_FILTER_ELEMENTS} (a 1 GiB filter)"),
            });
        }
        let rings = RingParams::e2cnn_default(self.kernel_size)?;
        let in_groups = group_fields(&self.in_type);
        let out_groups = group_fields(&self.out_type);
        let k2 = self.kernel_size * self.kernel_size;

        let mut pairs = Vec::new();
        let mut bases = Vec::new();
        for (go, og) in out_groups.iter().enumerate() {
            for (gi, ig) in in_groups.iter().enumerate() {
                if let Some(b) = block_basis(&ig.repr, &og.repr, &rings) {
                    let data: Vec<f32> = b.data.iter().map(|&v| v as f32).collect();
                    let cols = b.out_size * b.in_size * k2;
                    bases.push(Tensor::<2>::from_data(
                        TensorData::new(data, [b.dim(), cols]),
                        device,
                    ));
                    pairs.push(Pair {
                        in_group: gi,
                        out_group: go,
                        elements: b.elements,
                    });
                }
            }
        }
        if pairs.is_empty() {
            return Err(NnError::EmptyBasis {
                in_type: self.in_type.to_string(),
                out_type: self.out_type.to_string(),
                kernel: self.kernel_size,
            });
        }

        let stds = he_stds(&pairs, &in_groups);
        let mut rng = self.seed.map(SplitMix64::new);
        let weights = pairs
            .iter()
            .zip(&stds)
            .map(|(p, std)| {
                let shape = [
                    out_groups[p.out_group].fields.len(),
                    in_groups[p.in_group].fields.len(),
                    p.elements.len(),
                ];
                let std = Tensor::<1>::from_data(TensorData::new(std.clone(), [std.len()]), device)
                    .reshape([1, 1, std.len()]);
                let noise = match rng.as_mut() {
                    Some(rng) => {
                        let n: usize = shape.iter().product();
                        let v: Vec<f32> = (0..n).map(|_| rng.normal() as f32).collect();
                        Tensor::<3>::from_data(TensorData::new(v, shape), device)
                    }
                    None => Tensor::<3>::random(shape, Distribution::Normal(0.0, 1.0), device),
                };
                let w = noise * std;
                Param::from_tensor(w)
            })
            .collect();

        let (bias, bias_expansion) = if self.bias && self.out_type.trivial_count() > 0 {
            let n = self.out_type.trivial_count();
            let expansion = bias_expansion(&self.out_type);
            (
                Some(Param::from_tensor(Tensor::<1>::zeros([n], device))),
                Some(Tensor::<2>::from_data(
                    TensorData::new(expansion, [self.out_type.size(), n]),
                    device,
                )),
            )
        } else {
            (None, None)
        };

        let in_index = channel_index(&self.in_type, &in_groups);
        let out_index = channel_index(&self.out_type, &out_groups);
        Ok(R2Conv {
            weights,
            bias,
            basis: bases,
            bias_expansion,
            cache: FilterCache::default(),
            layout: Arc::new(Layout {
                in_type: self.in_type.clone(),
                out_type: self.out_type.clone(),
                kernel_size: self.kernel_size,
                padding: self.padding,
                stride: self.stride,
                in_groups,
                out_groups,
                pairs,
                in_index,
                out_index,
            }),
        })
    }
}

impl R2Conv {
    /// Convolves with the expanded filter.
    ///
    /// # Shapes
    /// - input: `[batch, in_type.size(), H, W]`
    /// - output: `[batch, out_type.size(), (H + 2p − k)/s + 1, (W + 2p − k)/s + 1]`
    pub fn forward(&self, input: GeometricTensor) -> crate::Result<GeometricTensor> {
        input.expect_type(&self.layout.in_type, "R2Conv::forward")?;
        let [_, _, h, w] = input.tensor().dims();
        let (k, p) = (self.layout.kernel_size, self.layout.padding);
        if h + 2 * p < k || w + 2 * p < k {
            return Err(NnError::Shape {
                context: "R2Conv::forward".into(),
                shape: input.tensor().dims().to_vec(),
                expected: format!(
                    "a spatial size of at least {k} − 2·{p} for a {k}x{k} filter with padding {p}"
                ),
            });
        }
        let (filter, bias) = self.filter_and_bias();
        let s = self.layout.stride;
        let out = crate::kernels::conv2d(input.into_tensor(), filter, bias, s, p);
        GeometricTensor::new(out, self.layout.out_type.clone())
    }

    /// The filter `[out_channels, in_channels, k, k]` and bias
    /// `[out_channels]`, cached when no gradient flows to the coefficients.
    pub fn filter_and_bias(&self) -> (Tensor<4>, Option<Tensor<1>>) {
        let tracked = self.weights.iter().any(|w| w.val().is_require_grad())
            || self
                .bias
                .as_ref()
                .is_some_and(|b| b.val().is_require_grad());
        if tracked {
            self.expand()
        } else {
            self.cache.0.get_or_init(|| self.expand()).clone()
        }
    }

    /// Expands coefficients × basis into the full filter and bias (always
    /// recomputed; differentiable).
    pub fn expand(&self) -> (Tensor<4>, Option<Tensor<1>>) {
        let l = &self.layout;
        let k = l.kernel_size;
        let device = self.basis[0].device();
        // one matmul per representation pair
        let mut blocks: BTreeMap<(usize, usize), Tensor<4>> = BTreeMap::new();
        for ((pair, w), basis) in l.pairs.iter().zip(&self.weights).zip(&self.basis) {
            let (ig, og) = (&l.in_groups[pair.in_group], &l.out_groups[pair.out_group]);
            let (ni, no) = (ig.fields.len(), og.fields.len());
            let (si, so) = (ig.repr.size(), og.repr.size());
            let d = pair.elements.len();
            let block = w
                .val()
                .reshape([no * ni, d])
                .matmul(basis.clone())
                .reshape([no, ni, so, si * k * k])
                .swap_dims(1, 2)
                .reshape([no * so, ni * si, k, k]);
            blocks.insert((pair.out_group, pair.in_group), block);
        }
        let filter = if l.in_groups.len() == 1 && l.out_groups.len() == 1 {
            blocks.into_values().next().expect("a non-empty basis")
        } else {
            let rows: Vec<Tensor<4>> = l
                .out_groups
                .iter()
                .enumerate()
                .map(|(go, og)| {
                    let cols: Vec<Tensor<4>> = l
                        .in_groups
                        .iter()
                        .enumerate()
                        .map(|(gi, ig)| {
                            blocks.remove(&(go, gi)).unwrap_or_else(|| {
                                Tensor::zeros(
                                    [
                                        og.fields.len() * og.repr.size(),
                                        ig.fields.len() * ig.repr.size(),
                                        k,
                                        k,
                                    ],
                                    &device,
                                )
                            })
                        })
                        .collect();
                    Tensor::cat(cols, 1)
                })
                .collect();
            Tensor::cat(rows, 0)
        };
        let filter = match &l.out_index {
            Some(idx) => filter.select(0, index_tensor(idx, &device)),
            None => filter,
        };
        let filter = match &l.in_index {
            Some(idx) => filter.select(1, index_tensor(idx, &device)),
            None => filter,
        };
        let bias = match (&self.bias, &self.bias_expansion) {
            (Some(b), Some(e)) => {
                let n = b.val().dims()[0];
                Some(
                    e.clone()
                        .matmul(b.val().reshape([n, 1]))
                        .reshape([l.out_type.size()]),
                )
            }
            _ => None,
        };
        (filter, bias)
    }

    /// The equivalent plain convolution (filter and bias expanded, detached):
    /// same outputs on the same device, no basis expansion left. Call it on
    /// `model.valid()` for inference.
    pub fn export(&self) -> Conv2d {
        let (filter, bias) = self.expand();
        let (k, p, s) = (
            self.layout.kernel_size,
            self.layout.padding,
            self.layout.stride,
        );
        Conv2d {
            weight: Param::from_tensor(filter.detach()),
            bias: bias.map(|b| Param::from_tensor(b.detach())),
            stride: [s, s],
            kernel_size: [k, k],
            dilation: [1, 1],
            groups: 1,
            padding: PaddingConfig2d::Explicit(p, p, p, p),
        }
    }

    /// Input field type.
    pub fn in_type(&self) -> &FieldType {
        &self.layout.in_type
    }

    /// Output field type.
    pub fn out_type(&self) -> &FieldType {
        &self.layout.out_type
    }

    /// Filter side.
    pub fn kernel_size(&self) -> usize {
        self.layout.kernel_size
    }

    /// Zero padding.
    pub fn padding(&self) -> usize {
        self.layout.padding
    }

    /// Stride.
    pub fn stride(&self) -> usize {
        self.layout.stride
    }

    /// Spatial output size for an input of side `size`.
    pub fn output_size(&self, size: usize) -> usize {
        (size + 2 * self.layout.padding - self.layout.kernel_size) / self.layout.stride + 1
    }

    /// Number of learnable scalars: expansion coefficients plus biases (what
    /// e2cnn's `sum(p.numel() for p in conv.parameters())` counts).
    pub fn param_count(&self) -> usize {
        Module::num_params(self)
    }

    /// The basis size of each (input representation, output representation) block.
    pub fn block_summaries(&self) -> Vec<BlockSummary> {
        let l = &self.layout;
        l.pairs
            .iter()
            .map(|p| {
                let (ig, og) = (&l.in_groups[p.in_group], &l.out_groups[p.out_group]);
                let mut per: BTreeMap<(IrrepId, IrrepId), usize> = BTreeMap::new();
                for e in &p.elements {
                    *per.entry((e.in_irrep, e.out_irrep)).or_default() += 1;
                }
                BlockSummary {
                    in_repr: ig.repr.name().to_string(),
                    out_repr: og.repr.name().to_string(),
                    in_fields: ig.fields.len(),
                    out_fields: og.fields.len(),
                    basis_dim: p.elements.len(),
                    per_irrep_pair: per.into_iter().map(|((a, b), n)| (a, b, n)).collect(),
                }
            })
            .collect()
    }

    /// Floating-point operations of one forward convolution (multiply–adds
    /// counted as 2) for a batch of `batch` inputs of side `size`.
    pub fn forward_flops(&self, batch: usize, size: usize) -> f64 {
        let out = self.output_size(size);
        let k = self.layout.kernel_size;
        2.0 * (batch * self.layout.out_type.size() * self.layout.in_type.size() * k * k * out * out)
            as f64
    }
}

/// Fields grouped by representation, in order of first appearance.
fn group_fields(ty: &FieldType) -> Vec<ReprGroup> {
    let mut groups: Vec<ReprGroup> = Vec::new();
    for (i, r) in ty.reprs().iter().enumerate() {
        match groups.iter_mut().find(|g| &g.repr == r) {
            Some(g) => g.fields.push(i),
            None => groups.push(ReprGroup {
                repr: r.clone(),
                fields: vec![i],
            }),
        }
    }
    groups
}

/// For each actual channel, its position in the grouped order, or `None` if
/// the two orders agree.
fn channel_index(ty: &FieldType, groups: &[ReprGroup]) -> Option<Vec<i64>> {
    let offsets = ty.offsets();
    let mut grouped_pos = vec![0i64; ty.size()];
    let mut pos = 0i64;
    for g in groups {
        for &f in &g.fields {
            for c in 0..g.repr.size() {
                grouped_pos[offsets[f] + c] = pos;
                pos += 1;
            }
        }
    }
    let identity = grouped_pos.iter().enumerate().all(|(i, &p)| p == i as i64);
    (!identity).then_some(grouped_pos)
}

fn index_tensor(idx: &[i64], device: &Device) -> Tensor<1, Int> {
    Tensor::<1, Int>::from_data(TensorData::new(idx.to_vec(), [idx.len()]), device)
}

/// Column c of the result holds, on the channels of the field owning the
/// c-th trivial irrep, the matching column of that field's change of basis.
fn bias_expansion(out_type: &FieldType) -> Vec<f32> {
    let n = out_type.trivial_count();
    let rows = out_type.size();
    let mut m = vec![0f32; rows * n];
    let mut c = 0;
    for (r, off) in out_type.reprs().iter().zip(out_type.offsets()) {
        let mut irrep_off = 0;
        let q = r.change_of_basis();
        for &id in r.irreps() {
            if id == IrrepId::TRIVIAL {
                for i in 0..r.size() {
                    m[(off + i) * n + c] = q[i * r.size() + irrep_off] as f32;
                }
                c += 1;
            }
            irrep_off += r.group().irrep_size(id);
        }
    }
    m
}

/// e2cnn's `generalized_he_init` standard deviations, per pair and element:
/// 1/√(n_in_irreps(o) · n_basis(in irrep, o)), where o is an output irrep,
/// n_basis counts the basis elements reaching o from input irreps of one kind
/// (over all input fields) and n_in_irreps the kinds reaching o. With unit-
/// energy basis elements this keeps the output variance equal to the input's.
fn he_stds(pairs: &[Pair], in_groups: &[ReprGroup]) -> Vec<Vec<f32>> {
    // key: (output group, output irrep index, input irrep) → count
    let mut basis_count: BTreeMap<(usize, usize, IrrepId), usize> = BTreeMap::new();
    for p in pairs {
        let n_in = in_groups[p.in_group].fields.len();
        for e in &p.elements {
            *basis_count
                .entry((p.out_group, e.out_irrep_index, e.in_irrep))
                .or_default() += n_in;
        }
    }
    let mut kinds: BTreeMap<(usize, usize), usize> = BTreeMap::new();
    for &(go, oo, _) in basis_count.keys() {
        *kinds.entry((go, oo)).or_default() += 1;
    }
    pairs
        .iter()
        .map(|p| {
            p.elements
                .iter()
                .map(|e| {
                    let n = basis_count[&(p.out_group, e.out_irrep_index, e.in_irrep)];
                    let k = kinds[&(p.out_group, e.out_irrep_index)];
                    (1.0 / ((n * k) as f64).sqrt()) as f32
                })
                .collect()
        })
        .collect()
}

/// The expanded filter and bias of an [`R2Conv`], kept while its parameters
/// are unchanged. Any module mapping (optimizer step, loading, soft update),
/// device move or mode change returns an empty cache, so a stale filter can
/// never be used; clones share the cache because they share the parameters.
#[derive(Clone, Debug, Default)]
pub struct FilterCache(Arc<OnceLock<(Tensor<4>, Option<Tensor<1>>)>>);

impl Module for FilterCache {
    fn collect_devices(&self, devices: Devices) -> Devices {
        devices
    }

    fn fork(self, _device: &Device) -> Self {
        Self::default()
    }

    fn to_device(self, _device: &Device) -> Self {
        Self::default()
    }

    fn train(self) -> Self {
        Self::default()
    }

    fn valid(&self) -> Self {
        Self::default()
    }

    fn materialize(self) -> Self {
        Self::default()
    }

    fn visit<V: ModuleVisitor>(&self, _visitor: &mut V) {}

    fn map<M: ModuleMapper>(self, _mapper: &mut M) -> Self {
        Self::default()
    }
}

impl ModuleDisplayDefault for FilterCache {
    fn content(&self, content: Content) -> Option<Content> {
        let state = if self.0.get().is_some() {
            "filled"
        } else {
            "empty"
        };
        content
            .add_formatted(&format!("FilterCache({state})"))
            .optional()
    }
}

impl ModuleDisplay for FilterCache {}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gspace::GSpace;

    fn c8() -> GSpace {
        GSpace::rot2d_on_r2(8).unwrap()
    }

    #[test]
    fn config_round_trips_through_json() {
        let gs = GSpace::flip_rot2d_on_r2(4).unwrap();
        let cfg = R2ConvConfig::new(
            gs.parse_type("2xregular+1xirrep1,1").unwrap(),
            gs.parse_type("3xtrivial+1xregular").unwrap(),
            5,
        )
        .with_padding(2)
        .with_seed(Some(9));
        let json = burn::config::config_to_json(&cfg);
        let back = R2ConvConfig::load_binary(json.as_bytes()).unwrap();
        assert_eq!(back.in_type, cfg.in_type);
        assert_eq!(back.out_type, cfg.out_type);
        assert_eq!((back.kernel_size, back.padding, back.seed), (5, 2, Some(9)));
        let device = Device::flex();
        let (a, _) = cfg.init(&device).unwrap().expand();
        let (b, _) = back.init(&device).unwrap().expand();
        assert_eq!((a - b).abs().max().into_scalar::<f32>(), 0.0);
    }

    #[test]
    fn biases_live_only_on_trivial_irreps() {
        let device = Device::flex();
        let gs = c8();
        let out = gs
            .parse_type("1xtrivial+1xregular+1xirrep1+1xtrivial")
            .unwrap();
        let mut layer = R2ConvConfig::new(FieldType::regular(gs, 1), out, 1)
            .init(&device)
            .unwrap();
        // one bias per trivial irrep: two trivial fields and the regular field's
        assert_eq!(layer.bias.as_ref().unwrap().val().dims(), [3]);
        let values = Tensor::<1>::from_data(TensorData::new(vec![1.0f32, 2.0, 3.0], [3]), &device);
        layer.bias = Some(Param::from_tensor(values));
        let (_, bias) = layer.expand();
        let bias = bias.unwrap().into_data().try_into_vec_as::<f32>().unwrap();
        let r8 = 1.0 / 8f32.sqrt();
        let mut expected = vec![1.0];
        expected.extend([2.0 * r8; 8]);
        expected.extend([0.0, 0.0, 3.0]);
        for (a, b) in bias.iter().zip(&expected) {
            assert!((a - b).abs() < 1e-6, "{bias:?} vs {expected:?}");
        }
        // no trivial irrep in the output: no bias at all
        let no_bias = R2ConvConfig::new(
            FieldType::regular(gs, 1),
            gs.parse_type("2xirrep3").unwrap(),
            3,
        )
        .init(&device)
        .unwrap();
        assert!(no_bias.bias.is_none());
        assert_eq!(
            Module::num_params(&no_bias),
            no_bias.weights[0].val().dims().iter().product::<usize>()
        );
    }

    #[test]
    fn rejects_bad_configurations_and_inputs() {
        let device = Device::flex();
        let gs = c8();
        let t = FieldType::trivial(gs, 2);
        let r = FieldType::regular(gs, 1);
        let c4_type = FieldType::trivial(GSpace::rot2d_on_r2(4).unwrap(), 1);
        let msg = |e: NnError| e.to_string();
        assert!(
            msg(R2ConvConfig::new(t.clone(), c4_type, 3)
                .init(&device)
                .unwrap_err())
            .contains("group mismatch")
        );
        assert!(
            msg(R2ConvConfig::new(t.clone(), r.clone(), 3)
                .with_stride(0)
                .init(&device)
                .unwrap_err())
            .contains("stride")
        );
        let empty = FieldType::new(gs, vec![]).unwrap();
        assert!(
            msg(R2ConvConfig::new(empty, r.clone(), 3)
                .init(&device)
                .unwrap_err())
            .contains("at least one field")
        );
        let layer = R2ConvConfig::new(t, r.clone(), 3).init(&device).unwrap();
        let wrong = GeometricTensor::new(Tensor::zeros([1, 8, 5, 5], &device), r).unwrap();
        let err = msg(layer.forward(wrong).unwrap_err());
        assert!(
            err.contains("R2Conv::forward") && err.contains("expected 2xtrivial, found 1xregular"),
            "{err}"
        );
        let small = GeometricTensor::new(
            Tensor::zeros([1, 2, 2, 2], &device),
            layer.in_type().clone(),
        )
        .unwrap();
        assert!(msg(layer.forward(small).unwrap_err()).contains("spatial size"));
    }
}

#[cfg(test)]
mod init_tests {
    use super::*;
    use crate::gspace::GSpace;

    /// e2cnn's generalised He initialisation on unit-energy basis elements
    /// keeps the output variance of a linear convolution near the input's.
    #[test]
    fn initialisation_preserves_variance() {
        let device = Device::flex();
        for (g, i, o, k) in [
            ("C8", "16xregular", "16xregular", 3),
            ("C4", "8xtrivial", "12xregular", 5),
            ("D4", "6xregular+4xirrep1,1", "8xregular+2xtrivial", 3),
        ] {
            let gs = GSpace::new(g.parse().unwrap());
            let layer = R2ConvConfig::new(gs.parse_type(i).unwrap(), gs.parse_type(o).unwrap(), k)
                .with_seed(Some(11))
                .init(&device)
                .unwrap();
            let c = layer.in_type().size();
            let x = Tensor::<4>::random([4, c, 20, 20], Distribution::Normal(0.0, 1.0), &device);
            let y = layer
                .forward(GeometricTensor::new(x, layer.in_type().clone()).unwrap())
                .unwrap()
                .into_tensor();
            let var = y.powi_scalar(2).mean().into_scalar::<f32>();
            println!("{g} {i} -> {o}: output variance {var}");
            assert!(
                (0.8..1.25).contains(&var),
                "{g} {i} -> {o}: output variance {var}"
            );
        }
    }
}
