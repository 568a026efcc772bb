//! Which device a run's tensors live on, as `--device` spells it.
//!
//! The default build has burn's Flex backend only (`cpu`). The GPU backends
//! are cargo features of this crate (and of the binary): `wgpu` (WGSL through
//! wgpu: Vulkan, Metal, DX12, or Mesa's lavapipe on a CPU), `vulkan` (wgpu
//! pinned to Vulkan, SPIR-V kernels) and `cuda`. A device whose feature was not
//! compiled in is an error that names the feature, never a silent fallback.
//!
//! Enabling a GPU feature changes what burn's `Device::flex()` returns (the
//! GPU comes first), so equirl never asks for the default device: `cpu` is
//! [`Device::flex`] whatever the build.

use std::fmt;
use std::str::FromStr;

use burn::tensor::Device;

/// A wgpu adapter: the runtime's pick, the N-th discrete GPU, or a CPU
/// implementation (lavapipe).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Adapter {
    /// wgpu's own choice (high-power GPU first; `CUBECL_WGPU_DEFAULT_DEVICE`
    /// overrides it).
    Default,
    /// The discrete GPU of this index.
    Gpu(usize),
    /// A CPU adapter (Mesa's lavapipe): what CI tests the GPU path on.
    Cpu,
}

/// A device named on the command line: `cpu`, `wgpu[:N|:cpu]`,
/// `vulkan[:N|:cpu]` or `cuda[:N]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeviceSpec {
    /// burn's Flex backend on this machine's cores (the default).
    #[default]
    Cpu,
    /// burn's cubecl runtime over wgpu, shader language chosen by wgpu.
    Wgpu(Adapter),
    /// The same pinned to Vulkan (SPIR-V).
    Vulkan(Adapter),
    /// burn's CUDA backend on the GPU of this index.
    Cuda(usize),
}

/// A device that cannot be had: misspelled, or its backend not compiled in.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DeviceError {
    /// The text names no device.
    #[error("device `{0}`: expected cpu, wgpu[:N|:cpu], vulkan[:N|:cpu] or cuda[:N]")]
    Unknown(String),
    /// The device's backend is a cargo feature this build lacks.
    #[error(
        "device `{device}` needs equirl built with the cargo feature `{feature}` \
         (cargo build --release --features {feature}); this build has: {built}"
    )]
    NotBuilt {
        /// The device asked for.
        device: String,
        /// The feature that provides it.
        feature: &'static str,
        /// The devices this build has.
        built: String,
    },
}

impl DeviceSpec {
    /// The cargo feature this device needs (`None` for `cpu`).
    pub fn feature(self) -> Option<&'static str> {
        match self {
            DeviceSpec::Cpu => None,
            DeviceSpec::Wgpu(_) => Some("wgpu"),
            DeviceSpec::Vulkan(_) => Some("vulkan"),
            DeviceSpec::Cuda(_) => Some("cuda"),
        }
    }

    /// Whether this build can make the device.
    pub fn is_built(self) -> bool {
        match self {
            DeviceSpec::Cpu => true,
            DeviceSpec::Wgpu(_) => cfg!(feature = "wgpu"),
            DeviceSpec::Vulkan(_) => cfg!(feature = "vulkan"),
            DeviceSpec::Cuda(_) => cfg!(feature = "cuda"),
        }
    }

    /// Whether the device is burn's Flex backend, on which equirl's own
    /// convolution and pooling kernels run and runs are bitwise reproducible.
    pub fn is_cpu(self) -> bool {
        self == DeviceSpec::Cpu
    }

    /// The burn device (lazy for the GPU backends: the adapter is opened at
    /// the first tensor).
    pub fn device(self) -> Result<Device, DeviceError> {
        if !self.is_built() {
            return Err(DeviceError::NotBuilt {
                device: self.to_string(),
                feature: self.feature().expect("cpu is always built"),
                built: built_devices().join(", "),
            });
        }
        Ok(match self {
            DeviceSpec::Cpu => Device::flex(),
            #[cfg(feature = "wgpu")]
            DeviceSpec::Wgpu(adapter) => Device::wgpu(device_kind(adapter)),
            #[cfg(feature = "vulkan")]
            DeviceSpec::Vulkan(adapter) => Device::vulkan(device_kind(adapter)),
            #[cfg(feature = "cuda")]
            DeviceSpec::Cuda(index) => Device::cuda(index),
            #[allow(unreachable_patterns)]
            _ => unreachable!("checked by is_built"),
        })
    }
}

#[cfg(any(feature = "wgpu", feature = "vulkan"))]
fn device_kind(adapter: Adapter) -> burn::tensor::DeviceKind {
    use burn::tensor::DeviceKind;
    match adapter {
        Adapter::Default => DeviceKind::DefaultDevice,
        Adapter::Gpu(i) => DeviceKind::DiscreteGpu(i),
        Adapter::Cpu => DeviceKind::Cpu,
    }
}

/// The device names this build accepts, for messages and `--help`.
pub fn built_devices() -> Vec<&'static str> {
    let mut out = vec!["cpu"];
    if cfg!(feature = "wgpu") {
        out.push("wgpu");
    }
    if cfg!(feature = "vulkan") {
        out.push("vulkan");
    }
    if cfg!(feature = "cuda") {
        out.push("cuda");
    }
    out
}

/// The device label of runs recorded before devices were (all on Flex).
pub fn cpu_label() -> String {
    "cpu".to_string()
}

/// Whether `device` is burn's Flex backend (the CPU), with or without
/// autodiff.
pub fn is_flex(device: &Device) -> bool {
    format!("{device:?}").contains("Flex")
}

/// How a run directory records the device it ran on: `cpu` for Flex, else
/// burn's own description of the device (adapter kind and index), so a
/// resume can tell whether it continues where the run started.
pub fn device_label(device: &Device) -> String {
    if is_flex(device) {
        cpu_label()
    } else {
        format!("{device:?}")
    }
}

impl fmt::Display for DeviceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let adapter = |f: &mut fmt::Formatter<'_>, name: &str, a: &Adapter| match a {
            Adapter::Default => write!(f, "{name}"),
            Adapter::Gpu(i) => write!(f, "{name}:{i}"),
            Adapter::Cpu => write!(f, "{name}:cpu"),
        };
        match self {
            DeviceSpec::Cpu => write!(f, "cpu"),
            DeviceSpec::Wgpu(a) => adapter(f, "wgpu", a),
            DeviceSpec::Vulkan(a) => adapter(f, "vulkan", a),
            DeviceSpec::Cuda(i) => write!(f, "cuda:{i}"),
        }
    }
}

impl FromStr for DeviceSpec {
    type Err = DeviceError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let unknown = || DeviceError::Unknown(s.to_string());
        let lower = s.trim().to_ascii_lowercase();
        let (name, index) = match lower.split_once(':') {
            Some((name, index)) => (name, Some(index)),
            None => (lower.as_str(), None),
        };
        let adapter = |index: Option<&str>| match index {
            None => Ok(Adapter::Default),
            Some("cpu") => Ok(Adapter::Cpu),
            Some(i) => i.parse().map(Adapter::Gpu).map_err(|_| unknown()),
        };
        match name {
            "cpu" | "flex" if index.is_none() => Ok(DeviceSpec::Cpu),
            "wgpu" => adapter(index).map(DeviceSpec::Wgpu),
            "vulkan" => adapter(index).map(DeviceSpec::Vulkan),
            "cuda" => match index {
                None => Ok(DeviceSpec::Cuda(0)),
                Some(i) => i.parse().map(DeviceSpec::Cuda).map_err(|_| unknown()),
            },
            _ => Err(unknown()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_names_round_trip() {
        for (text, spec) in [
            ("cpu", DeviceSpec::Cpu),
            ("wgpu", DeviceSpec::Wgpu(Adapter::Default)),
            ("wgpu:1", DeviceSpec::Wgpu(Adapter::Gpu(1))),
            ("wgpu:cpu", DeviceSpec::Wgpu(Adapter::Cpu)),
            ("vulkan", DeviceSpec::Vulkan(Adapter::Default)),
            ("vulkan:0", DeviceSpec::Vulkan(Adapter::Gpu(0))),
            ("cuda:2", DeviceSpec::Cuda(2)),
        ] {
            assert_eq!(text.parse::<DeviceSpec>().unwrap(), spec);
            assert_eq!(spec.to_string(), text);
        }
        assert_eq!("CUDA".parse::<DeviceSpec>().unwrap(), DeviceSpec::Cuda(0));
        assert_eq!("flex".parse::<DeviceSpec>().unwrap(), DeviceSpec::Cpu);
        for bad in ["gpu", "cpu:1", "wgpu:x", "cuda:-1", ""] {
            let e = bad.parse::<DeviceSpec>().unwrap_err().to_string();
            assert!(e.contains("expected cpu, wgpu"), "{bad}: {e}");
        }
    }

    #[test]
    fn cpu_is_flex_and_a_missing_backend_names_its_feature() {
        let cpu = DeviceSpec::Cpu.device().unwrap();
        assert_eq!(device_label(&cpu), "cpu");
        for spec in [
            DeviceSpec::Wgpu(Adapter::Default),
            DeviceSpec::Vulkan(Adapter::Cpu),
            DeviceSpec::Cuda(0),
        ] {
            if spec.is_built() {
                continue;
            }
            let e = spec.device().unwrap_err().to_string();
            let feature = spec.feature().unwrap();
            assert!(e.contains(&format!("--features {feature}")), "{e}");
            assert!(e.contains("this build has: cpu"), "{e}");
        }
    }
}

#[cfg(all(test, feature = "wgpu"))]
mod gpu_tests;
