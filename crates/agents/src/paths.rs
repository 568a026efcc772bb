//! Visiting and mapping a module's float parameters by module path.
//!
//! burn's [`ModuleVisitor`] / [`ModuleMapper`] report entering and leaving
//! submodules separately from the parameters; the soft target update and the
//! checkpoint id bookkeeping both need each parameter's dotted path
//! (`Cnn.encoder.convs.0.weight`), so the path stack lives here once.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::Tensor;

/// Reads each float parameter together with its dotted module path.
pub(crate) trait ReadAtPath {
    /// Called once per float parameter.
    fn read<const D: usize>(&mut self, path: &str, param: &Param<Tensor<D>>);
}

/// Replaces each float parameter, given its dotted module path.
pub(crate) trait MapAtPath {
    /// Called once per float parameter; returns its replacement.
    fn map<const D: usize>(&mut self, path: &str, param: Param<Tensor<D>>) -> Param<Tensor<D>>;
}

struct Pathed<'a, T> {
    path: Vec<String>,
    inner: &'a mut T,
}

impl<T: ReadAtPath> ModuleVisitor for Pathed<'_, T> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.inner.read(&self.path.join("."), param);
    }
}

impl<T: MapAtPath> ModuleMapper for Pathed<'_, T> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        self.inner.map(&self.path.join("."), param)
    }
}

/// Runs `reader` over every float parameter of `module`.
pub(crate) fn read_by_path<M: Module, R: ReadAtPath>(module: &M, reader: &mut R) {
    module.visit(&mut Pathed {
        path: Vec::new(),
        inner: reader,
    });
}

/// Rebuilds `module` with every float parameter passed through `mapper`.
pub(crate) fn map_by_path<M: Module, F: MapAtPath>(module: M, mapper: &mut F) -> M {
    module.map(&mut Pathed {
        path: Vec::new(),
        inner: mapper,
    })
}

/// Every float parameter's path and values (for tests and diagnostics).
#[cfg(test)]
pub(crate) fn param_values<M: Module>(module: &M) -> Vec<(String, Vec<f32>)> {
    struct All(Vec<(String, Vec<f32>)>);
    impl ReadAtPath for All {
        fn read<const D: usize>(&mut self, path: &str, param: &Param<Tensor<D>>) {
            let values = param.val().into_data().try_to_vec::<f32>().unwrap();
            self.0.push((path.to_string(), values));
        }
    }
    let mut all = All(Vec::new());
    read_by_path(module, &mut all);
    all.0
}
