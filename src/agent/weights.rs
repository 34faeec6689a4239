//! Plain named f32 tensors (row-major) and their safetensors encoding: the form in which
//! weights leave the trainer, travel in an artifact and reach the inference policy.
//!
//! Invariants: each [`WeightTensor`] holds exactly `shape.iter().product()` values; names are
//! the tch variable paths (`actor.l1.weight`, `critic0.observation.bias`, …); encoding is
//! deterministic (safetensors orders tensors by name), so equal weights give equal files and
//! equal checksums.

use std::collections::BTreeMap;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

/// One tensor: shape and row-major values.
#[derive(Clone, Debug, PartialEq)]
pub struct WeightTensor {
    /// Dimensions, outermost first (a linear layer's weight is `[outputs, inputs]`).
    pub shape: Vec<usize>,
    /// Row-major values.
    pub values: Vec<f32>,
}

/// Tensors by name.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct NamedWeights {
    /// The tensors, ordered by name.
    pub tensors: BTreeMap<String, WeightTensor>,
}

/// Why weights could not be encoded, decoded or used.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The bytes are not a safetensors file (truncated, bad header, bad offsets).
    #[error("weights: not a valid safetensors file ({0})")]
    Format(#[from] safetensors::SafeTensorError),
    /// A tensor is stored with a dtype other than f32.
    #[error("weights: tensor {name} has dtype {dtype}, expected F32")]
    Dtype {
        /// Tensor name.
        name: String,
        /// Dtype found, as safetensors names it.
        dtype: String,
    },
    /// A tensor's value count does not match its shape.
    #[error("weights: tensor {name} has {values} values for shape {shape:?}")]
    ValueCount {
        /// Tensor name.
        name: String,
        /// Declared shape.
        shape: Vec<usize>,
        /// Values held.
        values: usize,
    },
    /// A tensor the network needs is absent.
    #[error("weights: tensor {0} is missing")]
    Missing(String),
    /// A tensor has a shape other than the network needs.
    #[error("weights: tensor {name} has shape {got:?}, expected {expected:?}")]
    Shape {
        /// Tensor name.
        name: String,
        /// Shape found.
        got: Vec<usize>,
        /// Shape needed.
        expected: Vec<usize>,
    },
}

impl NamedWeights {
    /// Adds or replaces a tensor.
    pub fn insert(&mut self, name: impl Into<String>, shape: Vec<usize>, values: Vec<f32>) {
        self.tensors
            .insert(name.into(), WeightTensor { shape, values });
    }

    /// The tensor `name` with shape `expected`.
    pub fn get(&self, name: &str, expected: &[usize]) -> Result<&WeightTensor, WeightsError> {
        let tensor = self
            .tensors
            .get(name)
            .ok_or_else(|| WeightsError::Missing(name.to_owned()))?;
        if tensor.shape != expected {
            return Err(WeightsError::Shape {
                name: name.to_owned(),
                got: tensor.shape.clone(),
                expected: expected.to_vec(),
            });
        }
        Ok(tensor)
    }

    /// The tensors whose names start with `prefix`.
    pub fn with_prefix(&self, prefix: &str) -> NamedWeights {
        NamedWeights {
            tensors: self
                .tensors
                .iter()
                .filter(|(name, _)| name.starts_with(prefix))
                .map(|(name, tensor)| (name.clone(), tensor.clone()))
                .collect(),
        }
    }

    /// The first non-finite value: tensor name, flat index and value.
    pub fn first_non_finite(&self) -> Option<(&str, usize, f32)> {
        self.tensors.iter().find_map(|(name, tensor)| {
            tensor
                .values
                .iter()
                .position(|v| !v.is_finite())
                .map(|index| (name.as_str(), index, tensor.values[index]))
        })
    }

    /// The safetensors encoding (f32, little endian).
    pub fn to_safetensors(&self) -> Result<Vec<u8>, WeightsError> {
        let mut bytes: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (name, tensor) in &self.tensors {
            if tensor.values.len() != tensor.shape.iter().product::<usize>() {
                return Err(WeightsError::ValueCount {
                    name: name.clone(),
                    shape: tensor.shape.clone(),
                    values: tensor.values.len(),
                });
            }
            let data = tensor.values.iter().flat_map(|v| v.to_le_bytes()).collect();
            bytes.push((name.clone(), tensor.shape.clone(), data));
        }
        let mut views = Vec::with_capacity(bytes.len());
        for (name, shape, data) in &bytes {
            views.push((
                name.as_str(),
                TensorView::new(Dtype::F32, shape.clone(), data)?,
            ));
        }
        Ok(safetensors::tensor::serialize(views, &None)?)
    }

    /// Decodes a safetensors file; every tensor must be f32.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, WeightsError> {
        let file = SafeTensors::deserialize(bytes)?;
        let mut weights = NamedWeights::default();
        for (name, view) in file.tensors() {
            if view.dtype() != Dtype::F32 {
                return Err(WeightsError::Dtype {
                    name,
                    dtype: format!("{:?}", view.dtype()),
                });
            }
            let values = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            weights.insert(name, view.shape().to_vec(), values);
        }
        Ok(weights)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panicking unwrap is how a test reports failure
mod tests {
    use super::*;

    #[test]
    fn safetensors_round_trip_is_exact_and_deterministic() {
        let mut weights = NamedWeights::default();
        weights.insert("b", vec![2, 2], vec![1.0, -2.5, f32::MIN_POSITIVE, 3.0e7]);
        weights.insert("a", vec![3], vec![0.1, 0.2, 0.3]);
        let bytes = weights.to_safetensors().unwrap();
        assert_eq!(weights.to_safetensors().unwrap(), bytes);
        assert_eq!(NamedWeights::from_safetensors(&bytes).unwrap(), weights);
        assert!(NamedWeights::from_safetensors(&bytes[..bytes.len() - 3]).is_err());
        assert_eq!(
            weights.get("a", &[4]).unwrap_err().to_string(),
            "weights: tensor a has shape [3], expected [4]"
        );
        assert!(weights.first_non_finite().is_none());
        weights.insert("c", vec![2], vec![0.0, f32::INFINITY]);
        assert_eq!(weights.first_non_finite(), Some(("c", 1, f32::INFINITY)));
    }
}
