//! Soft (Polyak) target-network updates, θ' ← τ θ + (1 − τ) θ', for any module.
//!
//! Written once for every network: a `ModuleVisitor` reads the online
//! network's float parameters by module path, then a `ModuleMapper` blends
//! them into the target's parameters with the same paths. Target networks are
//! kept without autodiff (`module.valid()`), so the blend and every target
//! forward pass record nothing on the tape.

use std::collections::HashMap;

use burn::module::{Module, Param};
use burn::tensor::Tensor;

use crate::paths::{MapAtPath, ReadAtPath, map_by_path, read_by_path};

/// Blends `online` into `target`: every float parameter becomes
/// `tau · online + (1 − tau) · target`. Parameters are matched by module path,
/// so the two must have the same architecture.
///
/// # Panics
/// If a target parameter has no online counterpart of the same shape (the
/// modules differ in architecture — a programming error).
pub fn soft_update<M: Module>(online: &M, target: M, tau: f64) -> M {
    let mut reader = ParamReader::default();
    read_by_path(online, &mut reader);
    let mut blender = Blender {
        online: reader.params,
        tau,
    };
    let target = map_by_path(target, &mut blender);
    assert!(
        blender.online.is_empty(),
        "soft_update: online parameters without a target counterpart: {:?}",
        blender.online.keys().collect::<Vec<_>>()
    );
    target
}

/// Collects every float parameter, flattened and without autodiff, by path.
#[derive(Default)]
struct ParamReader {
    params: HashMap<String, Tensor<1>>,
}

impl ReadAtPath for ParamReader {
    fn read<const D: usize>(&mut self, path: &str, param: &Param<Tensor<D>>) {
        let value = param.val().inner();
        let n = value.shape().num_elements();
        self.params.insert(path.to_string(), value.reshape([n]));
    }
}

/// Replaces each target parameter by its blend with the online one.
struct Blender {
    online: HashMap<String, Tensor<1>>,
    tau: f64,
}

impl MapAtPath for Blender {
    fn map<const D: usize>(&mut self, path: &str, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, target, mapper) = param.consume();
        let shape = target.shape();
        let online = self
            .online
            .remove(path)
            .unwrap_or_else(|| panic!("soft_update: no online parameter `{path}`"));
        assert_eq!(
            online.shape().num_elements(),
            shape.num_elements(),
            "soft_update: parameter `{path}` differs in size"
        );
        let online = online.reshape(shape).to_device(&target.device());
        let blended = target.mul_scalar(1.0 - self.tau) + online.mul_scalar(self.tau);
        Param::from_mapped_value(id, blended, mapper)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::{CnnValue, NetShape};
    use crate::rng::AgentRng;
    use burn::tensor::Device;

    fn params(m: &impl Module) -> Vec<Vec<f32>> {
        crate::paths::param_values(m)
            .into_iter()
            .map(|(_, v)| v)
            .collect()
    }

    #[test]
    fn blends_every_parameter_and_leaves_the_online_net_alone() {
        let device = Device::flex().autodiff();
        let shape = NetShape {
            obs_size: 16,
            n_hidden: 8,
            critic_head: 8,
            actor_width: 8,
            ..NetShape::paper()
        };
        let online = CnnValue::new(shape, &mut AgentRng::seed_from_u64(1), &device).unwrap();
        let target = CnnValue::new(shape, &mut AgentRng::seed_from_u64(2), &device)
            .unwrap()
            .valid();
        let (on, tg) = (params(&online), params(&target));
        let tau = 0.25;
        let blended = soft_update(&online, target, tau);
        let bl = params(&blended);
        assert_eq!(bl.len(), on.len());
        let mut n = 0;
        for ((o, t), b) in on.iter().zip(&tg).zip(&bl) {
            for ((o, t), b) in o.iter().zip(t).zip(b) {
                let expected = tau as f32 * o + (1.0 - tau as f32) * t;
                assert!((b - expected).abs() <= 1e-6, "{b} vs {expected}");
                n += 1;
            }
        }
        assert_eq!(n, online.num_params());
        assert_eq!(params(&online), on);
        // τ = 1 copies the online network exactly.
        assert_eq!(params(&soft_update(&online, blended, 1.0)), on);
    }

    #[test]
    fn repeated_updates_converge_to_the_online_net() {
        let device = Device::flex();
        let shape = NetShape {
            obs_size: 8,
            n_hidden: 8,
            critic_head: 8,
            actor_width: 8,
            ..NetShape::paper()
        };
        let online = CnnValue::new(shape, &mut AgentRng::seed_from_u64(3), &device).unwrap();
        let mut target = CnnValue::new(shape, &mut AgentRng::seed_from_u64(4), &device).unwrap();
        let gap0: f32 = params(&online)
            .iter()
            .flatten()
            .zip(params(&target).iter().flatten())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        for _ in 0..100 {
            target = soft_update(&online, target, 0.05);
        }
        let gap: f32 = params(&online)
            .iter()
            .flatten()
            .zip(params(&target).iter().flatten())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        // (1 − 0.05)^100 ≈ 0.0059.
        assert!(
            gap <= gap0 * 0.0062 && gap >= gap0 * 0.0055,
            "{gap} vs {gap0}"
        );
    }
}
