//! Adam over a group of parameters that live in one flat buffer, and the soft update of target
//! networks over the same buffers.
//!
//! libtorch's Adam (`torch::optim::Adam`, what `tch::nn::Adam` drives) updates each parameter
//! tensor with its own eight ops. The study's networks are small (64 units, 6 tensors in the
//! actor, 16 in the twin critics), so those op dispatches, not the arithmetic, were the largest
//! single cost of a gradient step. Here the tensors of a group (the actor; all critics) are
//! views into one buffer and their gradients views into another, and one step is the same ops
//! on the two buffers, writing its intermediates into two scratch buffers (nothing allocated
//! per step); a soft update is one `lerp_` per group.
//!
//! Invariants:
//! - the arithmetic is libtorch's Adam (β 0.9 / 0.999, ε 1e−8, no weight decay, bias
//!   corrected), op for op; on one libtorch thread every element gets what libtorch's per-tensor
//!   step gives it, bit for bit, when each tensor's elements fall on the same side of libtorch's
//!   vector-loop boundary in the buffer as in the tensor alone: [`FlatLayout`] puts tensors whose
//!   size is a multiple of [`ALIGNED_NUMEL`] first and the others (the one-value output biases)
//!   last, which holds for every width that is a multiple of 64, the study's 64 and the paper's
//!   256 (test: `the_flat_step_is_libtorchs_adam_bit_for_bit`); other widths get the same
//!   update to within the last bit;
//! - a parameter's `.grad` is a view of the gradient buffer from construction on: it is zeroed
//!   in place, never set to none, so the autograd engine accumulates into it in place;
//! - binding checks that every tensor's data really is the view it was given, and says which
//!   tensor it is when not.

use tch::{Device, Kind, Tensor};

use crate::agent::networks::NetworkError;

/// Tensors whose element count is a multiple of this come first in a buffer: at least twice the
/// widest vector loop of libtorch's CPU kernels (2 × 16 floats with AVX-512).
pub(crate) const ALIGNED_NUMEL: usize = 64;

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPSILON: f64 = 1e-8;

/// Where each tensor of a group sits in its buffer (slots in the group's own order).
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct FlatLayout {
    /// `(offset, shape)` per tensor.
    slots: Vec<(i64, Vec<i64>)>,
    numel: i64,
}

fn numel(shape: &[i64]) -> i64 {
    shape.iter().product()
}

impl FlatLayout {
    /// The layout of tensors with these shapes: those whose size is a multiple of
    /// [`ALIGNED_NUMEL`] first, in the given order, then the others, in the given order.
    pub(crate) fn of(shapes: &[Vec<i64>]) -> Self {
        let aligned = |shape: &Vec<i64>| numel(shape) % ALIGNED_NUMEL as i64 == 0;
        let order = (0..shapes.len())
            .filter(|&i| aligned(&shapes[i]))
            .chain((0..shapes.len()).filter(|&i| !aligned(&shapes[i])));
        let mut offsets = vec![0; shapes.len()];
        let mut next = 0;
        for i in order {
            offsets[i] = next;
            next += numel(&shapes[i]);
        }
        Self {
            slots: offsets.into_iter().zip(shapes.iter().cloned()).collect(),
            numel: next,
        }
    }

    /// The layout of these tensors.
    pub(crate) fn of_tensors(tensors: &[&Tensor]) -> Self {
        Self::of(&tensors.iter().map(|t| t.size()).collect::<Vec<_>>())
    }

    /// A float buffer holding the values of `tensors` in this layout; each tensor's data is then
    /// a view of it (the tensor keeps its identity: a leaf stays the same leaf).
    pub(crate) fn bind(&self, what: &str, tensors: &[&Tensor]) -> Result<Tensor, NetworkError> {
        let layout_error = |detail: String| NetworkError::FlatBuffer {
            what: what.to_owned(),
            detail,
        };
        if tensors.len() != self.slots.len() {
            return Err(layout_error(format!(
                "{} tensors for a layout of {}",
                tensors.len(),
                self.slots.len()
            )));
        }
        let buffer = Tensor::f_zeros([self.numel], (Kind::Float, Device::Cpu))?;
        tch::no_grad(|| -> Result<(), NetworkError> {
            for (index, (tensor, (offset, shape))) in tensors.iter().zip(&self.slots).enumerate() {
                if tensor.size() != *shape || tensor.kind() != Kind::Float {
                    return Err(layout_error(format!(
                        "tensor {index} is {:?} {:?}, the layout has {shape:?} floats",
                        tensor.kind(),
                        tensor.size()
                    )));
                }
                let mut view = buffer
                    .f_narrow(0, *offset, numel(shape))?
                    .f_reshape(shape.as_slice())?;
                view.f_copy_(tensor)?;
                tensor.shallow_clone().f_set_data(&view)?;
                if tensor.data_ptr() != view.data_ptr() {
                    return Err(layout_error(format!(
                        "tensor {index} did not take the buffer as its data"
                    )));
                }
            }
            Ok(())
        })?;
        Ok(buffer)
    }
}

/// A buffer holding `tensors` in their own layout, each tensor's data then a view of it.
pub(crate) fn bind_in_buffer(what: &str, tensors: &[&Tensor]) -> Result<Tensor, NetworkError> {
    FlatLayout::of_tensors(tensors).bind(what, tensors)
}

/// Adam over one group of leaf tensors kept in a flat buffer.
pub(crate) struct FlatAdam {
    parameters: Tensor,
    gradients: Tensor,
    first_moment: Tensor,
    second_moment: Tensor,
    /// 1 − β₁ as a 0-dim tensor: `addcmul_` by it is libtorch's fused `add_(grad, 1 − β₁)`.
    one_minus_beta1: Tensor,
    /// Two buffers of the layout's size for the step's intermediates (no allocation per step).
    scratch: [Tensor; 2],
    steps: i32,
    learning_rate: f64,
}

impl FlatAdam {
    /// An optimiser over `parameters` (float leaves that require gradients), which from now on
    /// live in its buffer, as their gradients do; `what` names the group in errors.
    pub(crate) fn new(
        what: &str,
        parameters: &[&Tensor],
        learning_rate: f64,
    ) -> Result<Self, NetworkError> {
        if let Some(index) = parameters.iter().position(|p| !p.requires_grad()) {
            return Err(NetworkError::FlatBuffer {
                what: what.to_owned(),
                detail: format!("tensor {index} does not require gradients"),
            });
        }
        let layout = FlatLayout::of_tensors(parameters);
        let flat_parameters = layout.bind(what, parameters)?;
        // Every parameter gets a gradient tensor (a backward of Σ sum(p)), which then becomes a
        // view of the gradient buffer.
        tch::with_grad(|| -> Result<(), NetworkError> {
            let mut total = Tensor::f_zeros([], (Kind::Float, Device::Cpu))?;
            for parameter in parameters {
                total = total.f_add(&parameter.f_sum(Kind::Float)?)?;
            }
            Ok(total.f_backward()?)
        })?;
        let gradients = parameters
            .iter()
            .map(|p| p.f_grad())
            .collect::<Result<Vec<_>, _>>()?;
        if let Some(index) = gradients.iter().position(|g| !g.defined()) {
            return Err(NetworkError::FlatBuffer {
                what: what.to_owned(),
                detail: format!("tensor {index} got no gradient"),
            });
        }
        let mut flat_gradients = layout.bind(
            &format!("{what} gradients"),
            &gradients.iter().collect::<Vec<_>>(),
        )?;
        let _ = flat_gradients.f_zero_()?;
        let zeros = || Tensor::f_zeros([layout.numel], (Kind::Float, Device::Cpu));
        Ok(Self {
            parameters: flat_parameters,
            gradients: flat_gradients,
            first_moment: zeros()?,
            second_moment: zeros()?,
            one_minus_beta1: Tensor::f_from_slice(&[(1.0 - BETA1) as f32])?.f_reshape([])?,
            scratch: [zeros()?, zeros()?],
            steps: 0,
            learning_rate,
        })
    }

    /// The buffer the parameters live in.
    pub(crate) fn parameters(&self) -> &Tensor {
        &self.parameters
    }

    /// Zeroes the gradients, back-propagates `loss` and takes one Adam step.
    pub(crate) fn backward_step(&mut self, loss: &Tensor) -> Result<(), NetworkError> {
        let _ = self.gradients.f_zero_()?;
        loss.f_backward()?;
        self.step()
    }

    /// libtorch's Adam step (`torch/csrc/api/src/optim/adam.cpp`), op for op, on the buffers.
    fn step(&mut self) -> Result<(), NetworkError> {
        self.steps += 1;
        let bias_correction1 = 1.0 - BETA1.powf(f64::from(self.steps));
        let bias_correction2 = 1.0 - BETA2.powf(f64::from(self.steps));
        let step_size = self.learning_rate / bias_correction1;
        tch::no_grad(|| -> Result<(), NetworkError> {
            // m = β₁·m + (1 − β₁)·g
            let _ = self.first_moment.f_mul_scalar_(BETA1)?;
            let _ = self
                .first_moment
                .f_addcmul_(&self.gradients, &self.one_minus_beta1)?;
            // v = β₂·v + (1 − β₂)·g²
            let _ = self.second_moment.f_mul_scalar_(BETA2)?;
            let _ = self
                .gradients
                .f_mul_scalar_out(&self.scratch[0], 1.0 - BETA2)?;
            let _ = self
                .second_moment
                .f_addcmul_(&self.scratch[0], &self.gradients)?;
            // p = p − step_size · m / (√v / √(1 − β₂ᵗ) + ε)
            let _ = self.second_moment.f_sqrt_out(&self.scratch[1])?;
            let _ = self.scratch[1].f_div_scalar_(bias_correction2.sqrt())?;
            let _ = self.scratch[1].f_add_scalar_(EPSILON)?;
            let _ = self
                .first_moment
                .f_mul_scalar_out(&self.scratch[0], -step_size)?;
            let _ = self
                .parameters
                .f_addcdiv_(&self.scratch[0], &self.scratch[1])?;
            Ok(())
        })
    }
}

/// `target ← target + τ·(online − target)` over two buffers of one layout.
pub(crate) fn soft_update(target: &Tensor, online: &Tensor, tau: f64) -> Result<(), NetworkError> {
    tch::no_grad(|| {
        let _ = target.shallow_clone().f_lerp_(online, tau)?;
        Ok(())
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panicking unwrap is how a test reports failure
mod tests {
    use tch::nn::{self, OptimizerConfig, VarStore};

    use super::*;

    fn float(values: usize, seed: f32) -> Vec<f32> {
        (0..values)
            .map(|i| ((i as f32 * 0.618 + seed) % 1.0 - 0.5) * 0.2)
            .collect()
    }

    /// The residual preset's actor shapes (64 units, 12 inputs), a critic's odd one-value
    /// output bias among them; and the paper's widths.
    fn shapes(hidden: i64) -> Vec<Vec<i64>> {
        vec![
            vec![hidden, 12],
            vec![hidden],
            vec![1],
            vec![hidden, hidden],
            vec![hidden],
            vec![1, hidden],
            vec![1],
        ]
    }

    #[test]
    fn a_layout_puts_the_odd_sized_tensors_last() {
        let layout = FlatLayout::of(&shapes(64));
        let offsets: Vec<i64> = layout.slots.iter().map(|(o, _)| *o).collect();
        assert_eq!(offsets, vec![0, 768, 5056, 832, 4928, 4992, 5057]);
        assert_eq!(layout.numel, 5058);
    }

    #[test]
    fn the_flat_step_is_libtorchs_adam_bit_for_bit() {
        tch::set_num_threads(1);
        for hidden in [64, 256] {
            let shapes = shapes(hidden);
            let store = VarStore::new(Device::Cpu);
            let mut reference = Vec::new();
            let mut flat = Vec::new();
            for (i, shape) in shapes.iter().enumerate() {
                let values = float(numel(shape) as usize, i as f32 * 0.37);
                let initial = Tensor::from_slice(&values).reshape(shape.as_slice());
                reference.push(store.root().var_copy(&format!("p{i}"), &initial));
                flat.push(initial.copy().set_requires_grad(true));
            }
            let mut libtorch = nn::Adam::default().build(&store, 3e-4).unwrap();
            let mut ours = FlatAdam::new("test", &flat.iter().collect::<Vec<_>>(), 3e-4).unwrap();
            let targets: Vec<Tensor> = flat.iter().map(|p| p.detach().copy()).collect();
            let target_buffer =
                bind_in_buffer("targets", &targets.iter().collect::<Vec<_>>()).unwrap();
            let reference_targets: Vec<Tensor> = targets.iter().map(|t| t.copy()).collect();
            for step in 0..300 {
                // A loss whose gradient changes every step and has exact zeros.
                let loss = |params: &[Tensor]| {
                    params
                        .iter()
                        .enumerate()
                        .map(|(i, p)| {
                            let weights =
                                Tensor::from_slice(&float(p.numel(), (step * 7 + i) as f32 * 0.13))
                                    .reshape(p.size().as_slice());
                            (p * &weights).relu().sum(Kind::Float) + (p * p).sum(Kind::Float)
                        })
                        .fold(Tensor::zeros([], (Kind::Float, Device::Cpu)), |a, b| a + b)
                };
                libtorch.backward_step(&loss(&reference));
                ours.backward_step(&loss(&flat)).unwrap();
                tch::no_grad(|| {
                    for (t, o) in reference_targets.iter().zip(&reference) {
                        let _ = t.shallow_clone().lerp_(o, 0.005);
                    }
                });
                soft_update(&target_buffer, ours.parameters(), 0.005).unwrap();
            }
            for (i, (r, f)) in reference.iter().zip(&flat).enumerate() {
                let r = Vec::<f32>::try_from(r.detach().flatten(0, -1)).unwrap();
                let f = Vec::<f32>::try_from(f.detach().flatten(0, -1)).unwrap();
                assert!(
                    r.iter().zip(&f).all(|(a, b)| a.to_bits() == b.to_bits()),
                    "width {hidden}, tensor {i}: the flat Adam differs from libtorch's"
                );
                assert_ne!(r, float(r.len(), i as f32 * 0.37), "tensor {i} moved");
            }
            for (i, (r, t)) in reference_targets.iter().zip(&targets).enumerate() {
                let r = Vec::<f32>::try_from(r.flatten(0, -1)).unwrap();
                let t = Vec::<f32>::try_from(t.flatten(0, -1)).unwrap();
                assert!(
                    r.iter().zip(&t).all(|(a, b)| a.to_bits() == b.to_bits()),
                    "width {hidden}, target {i}: the flat soft update differs"
                );
            }
            // The gradients stayed in the buffer.
            for p in &flat {
                let grad = p.grad();
                assert!(grad.data_ptr() >= ours.gradients.data_ptr());
                assert!(
                    (grad.data_ptr() as usize)
                        < ours.gradients.data_ptr() as usize + 4 * ours.gradients.numel()
                );
            }
        }
    }

    #[test]
    fn a_tensor_without_gradients_or_of_another_shape_is_refused_by_name() {
        let frozen = Tensor::from_slice(&[1.0f32, 2.0]);
        let err = FlatAdam::new("critic", &[&frozen], 1e-3).err().unwrap();
        assert!(
            err.to_string().contains("critic") && err.to_string().contains("tensor 0"),
            "{err}"
        );
        let layout = FlatLayout::of(&[vec![2]]);
        let wrong = Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
        let err = layout.bind("targets", &[&wrong]).unwrap_err();
        assert!(err.to_string().contains("targets"), "{err}");
    }
}
