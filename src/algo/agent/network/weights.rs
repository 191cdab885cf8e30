//! Network weights in safetensors files and as named tensors: reading them (with every
//! check of [`super::validation`]) into a [`PolicyNet`], and writing them.

use super::architecture::TENSOR_NAMES;
use super::shape::tensor_shapes;
use super::validation::{check_finite, check_shape};
use super::{NetShape, PolicyNet, WeightsError};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::HashMap;
use std::path::Path;

/// Writes named f32 tensors (name, shape, row-major data) to a safetensors file, with
/// `metadata` in its header. The file is written to a sibling temporary file first and
/// then renamed, so an existing file is never left half-written.
pub fn write_safetensors(
    path: &Path,
    tensors: &[(&str, Vec<usize>, &[f32])],
    metadata: &HashMap<String, String>,
) -> Result<(), WeightsError> {
    let write_err = |source| WeightsError::Write {
        path: path.to_path_buf(),
        source,
    };
    let bytes: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(_, _, data)| data.iter().flat_map(|v| v.to_le_bytes()).collect())
        .collect();
    let views = tensors
        .iter()
        .zip(&bytes)
        .map(|((name, shape, _), b)| {
            TensorView::new(Dtype::F32, shape.clone(), b)
                .map(|v| (*name, v))
                .map_err(|e| write_err(std::io::Error::other(format!("tensor {name}: {e}"))))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let info = (!metadata.is_empty()).then(|| metadata.clone());
    safetensors::serialize_to_file(views, info, path).map_err(|e| match e {
        safetensors::SafeTensorError::IoError(io) => write_err(io),
        other => write_err(std::io::Error::other(other.to_string())),
    })
}

impl PolicyNet {
    /// Parses safetensors bytes holding exactly the tensors of [`TENSOR_NAMES`] (f32,
    /// finite, shaped for `expected`). Returns the network and the header metadata.
    pub fn from_safetensors(
        bytes: &[u8],
        expected: &NetShape,
    ) -> Result<(PolicyNet, HashMap<String, String>), WeightsError> {
        expected.validate()?;
        let malformed = |e: safetensors::SafeTensorError| WeightsError::Malformed(e.to_string());
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(malformed)?;
        let metadata = header.metadata().clone().unwrap_or_default();
        let file = SafeTensors::deserialize(bytes).map_err(malformed)?;
        let mut params: [Vec<f32>; 16] = Default::default();
        for (k, name) in TENSOR_NAMES.iter().enumerate() {
            let view = file.tensor(name).map_err(|_| WeightsError::Missing {
                tensor: name.to_string(),
            })?;
            if view.dtype() != Dtype::F32 {
                return Err(WeightsError::Dtype {
                    tensor: name.to_string(),
                    found: view.dtype().to_string(),
                });
            }
            check_shape(expected, k, view.shape())?;
            let (chunks, rest) = view.data().as_chunks::<4>();
            if !rest.is_empty() || chunks.len() != view.shape().iter().product::<usize>() {
                return Err(WeightsError::Malformed(format!(
                    "tensor {name}: {} data bytes do not fit its shape {:?}",
                    view.data().len(),
                    view.shape()
                )));
            }
            params[k] = chunks.iter().map(|b| f32::from_le_bytes(*b)).collect();
            check_finite(k, &params[k])?;
        }
        let mut extra: Vec<&str> = file
            .names()
            .into_iter()
            .filter(|n| !TENSOR_NAMES.contains(n))
            .collect();
        extra.sort_unstable();
        if let Some(name) = extra.first() {
            return Err(WeightsError::Unexpected {
                tensor: name.to_string(),
            });
        }
        Ok((PolicyNet::build(*expected, params), metadata))
    }

    /// Reads a safetensors weights file (see [`PolicyNet::from_safetensors`]); every
    /// error names the file.
    pub fn load(
        path: &Path,
        expected: &NetShape,
    ) -> Result<(PolicyNet, HashMap<String, String>), WeightsError> {
        let bytes = std::fs::read(path).map_err(|source| WeightsError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        PolicyNet::from_safetensors(&bytes, expected).map_err(|e| WeightsError::InFile {
            path: path.to_path_buf(),
            source: Box::new(e),
        })
    }

    /// Writes the weights to a safetensors file with `metadata` in its header.
    pub fn save(
        &self,
        path: &Path,
        metadata: &HashMap<String, String>,
    ) -> Result<(), WeightsError> {
        write_safetensors(path, &self.tensors(), metadata)
    }

    /// The weights as (name, shape, row-major data), in [`TENSOR_NAMES`] order: the
    /// f32 values loaded, whatever the [`Precision`].
    pub fn tensors(&self) -> Vec<(&'static str, Vec<usize>, &[f32])> {
        TENSOR_NAMES
            .into_iter()
            .zip(tensor_shapes(&self.shape))
            .zip(&self.params)
            .map(|((name, shape), data)| (name, shape, data.as_slice()))
            .collect()
    }

    /// Builds a network from named tensors (name, shape, row-major data), e.g. trained
    /// weights handed over by the candle side. The tensors may come in any order; all
    /// of [`TENSOR_NAMES`] and nothing else must be present, shaped for `expected` and
    /// finite.
    pub fn from_tensors(
        expected: &NetShape,
        tensors: &[(&str, Vec<usize>, &[f32])],
    ) -> Result<PolicyNet, WeightsError> {
        expected.validate()?;
        let mut params: [Option<Vec<f32>>; 16] = Default::default();
        for (name, shape, data) in tensors {
            let Some(k) = TENSOR_NAMES.iter().position(|n| n == name) else {
                return Err(WeightsError::Unexpected {
                    tensor: name.to_string(),
                });
            };
            if params[k].is_some() {
                return Err(WeightsError::Duplicate {
                    tensor: name.to_string(),
                });
            }
            check_shape(expected, k, shape)?;
            if data.len() != shape.iter().product::<usize>() {
                return Err(WeightsError::Malformed(format!(
                    "tensor {name}: {} values do not fit its shape {shape:?}",
                    data.len()
                )));
            }
            check_finite(k, data)?;
            params[k] = Some(data.to_vec());
        }
        let mut out: [Vec<f32>; 16] = Default::default();
        for (k, p) in params.into_iter().enumerate() {
            out[k] = p.ok_or_else(|| WeightsError::Missing {
                tensor: TENSOR_NAMES[k].to_string(),
            })?;
        }
        Ok(PolicyNet::build(*expected, out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::agent::network::architecture::{CONV2_B, STOP_FC1_W, VIEW_FC2_W};
    use crate::algo::agent::network::test_support::{SMALL, inputs, owned};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::path::PathBuf;

    /// Safetensors bytes of f32 tensors.
    fn to_bytes(tensors: &[(&str, Vec<usize>, Vec<f32>)]) -> Vec<u8> {
        let bytes: Vec<Vec<u8>> = tensors
            .iter()
            .map(|(_, _, d)| d.iter().flat_map(|v| v.to_le_bytes()).collect())
            .collect();
        let views = tensors.iter().zip(&bytes).map(|((n, s, _), b)| {
            (
                n.to_string(),
                TensorView::new(Dtype::F32, s.clone(), b).unwrap(),
            )
        });
        safetensors::serialize(views, None).unwrap()
    }

    fn load_err(tensors: &[(&str, Vec<usize>, Vec<f32>)], shape: &NetShape) -> WeightsError {
        PolicyNet::from_safetensors(&to_bytes(tensors), shape).unwrap_err()
    }

    fn temp_path(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("active-pose-{}-{name}", std::process::id()))
    }

    #[test]
    fn save_load_round_trip() {
        let mut net = PolicyNet::xavier(SMALL, 5);
        let path = temp_path("roundtrip.safetensors");
        let meta = HashMap::from([("episode".to_string(), "42".to_string())]);
        net.save(&path, &meta).unwrap();
        let (mut back, meta_back) = PolicyNet::load(&path, &SMALL).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(meta_back, meta);
        assert_eq!(back.params, net.params);
        let (f, v) = inputs(&SMALL, 9);
        assert_eq!(net.forward(&f, &v), back.forward(&f, &v));

        let mut shuffled = owned(&net);
        shuffled.reverse();
        let views: Vec<_> = shuffled
            .iter()
            .map(|(n, s, d)| (*n, s.clone(), d.as_slice()))
            .collect();
        let again = PolicyNet::from_tensors(&SMALL, &views).unwrap();
        assert_eq!(again.params, net.params);
    }

    #[test]
    fn missing_and_unexpected_tensors() {
        let good = owned(&PolicyNet::xavier(SMALL, 1));
        let mut t = good.clone();
        t.retain(|(n, _, _)| *n != "stop.fc2.bias");
        let e = load_err(&t, &SMALL);
        assert!(matches!(&e, WeightsError::Missing { tensor } if tensor == "stop.fc2.bias"));
        assert!(e.to_string().contains("stop.fc2.bias"), "{e}");

        let mut t = good.clone();
        t.push(("extra.weight", vec![2], vec![0.0, 1.0]));
        let e = load_err(&t, &SMALL);
        assert!(matches!(&e, WeightsError::Unexpected { tensor } if tensor == "extra.weight"));
        assert!(e.to_string().contains("extra.weight"), "{e}");

        let mut t: Vec<_> = good
            .iter()
            .map(|(n, s, d)| (*n, s.clone(), d.as_slice()))
            .collect();
        t.push(t[3].clone());
        let e = PolicyNet::from_tensors(&SMALL, &t).unwrap_err();
        assert!(matches!(&e, WeightsError::Duplicate { tensor } if tensor == "conv2.bias"));
    }

    #[test]
    fn wrong_shapes_and_state_mismatch() {
        let good = owned(&PolicyNet::xavier(SMALL, 1));
        let mut t = good.clone();
        t[VIEW_FC2_W] = ("view.fc2.weight", vec![512, 1000], vec![0.0; 512_000]);
        let e = load_err(&t, &SMALL);
        assert!(matches!(&e, WeightsError::Shape { tensor, expected, found }
            if tensor == "view.fc2.weight" && expected == &[512, 1024] && found == &[512, 1000]));
        let msg = e.to_string();
        assert!(
            msg.contains("view.fc2.weight") && msg.contains("[512, 1024]"),
            "{msg}"
        );

        // Weights made for 4 channels, state has 3.
        let other = NetShape {
            channels: 4,
            ..SMALL
        };
        let e = load_err(&owned(&PolicyNet::xavier(other, 1)), &SMALL);
        assert!(
            matches!(&e, WeightsError::StateMismatch { tensor, found: 4, expected: 3, .. }
            if tensor == "conv1.weight")
        );
        assert_eq!(
            e.to_string(),
            "conv1.weight has 4 input channels, the state has 3"
        );

        // Weights made for a longer vector.
        let other = NetShape { vector: 9, ..SMALL };
        let e = load_err(&owned(&PolicyNet::xavier(other, 1)), &SMALL);
        assert!(matches!(&e, WeightsError::StateMismatch { tensor, .. }
            if tensor == "view.fc1.weight"));
        assert_eq!(
            e.to_string(),
            "view.fc1.weight has 25 inputs, the state has 21 \
             (16 from the 9 x 10 feature map + 5 vector)"
        );
    }

    #[test]
    fn non_finite_and_dtype() {
        let good = owned(&PolicyNet::xavier(SMALL, 1));
        let mut t = good.clone();
        t[STOP_FC1_W].2[17] = f32::NAN;
        let e = load_err(&t, &SMALL);
        assert!(
            matches!(&e, WeightsError::NonFinite { tensor, index: 17, .. }
            if tensor == "stop.fc1.weight")
        );
        assert!(e.to_string().contains("stop.fc1.weight"), "{e}");
        let mut t = good.clone();
        t[CONV2_B].2[0] = f32::INFINITY;
        assert!(matches!(
            load_err(&t, &SMALL),
            WeightsError::NonFinite { index: 0, .. }
        ));

        // conv1.bias stored as f64.
        let bytes: Vec<Vec<u8>> = good
            .iter()
            .map(|(n, _, d)| {
                if *n == "conv1.bias" {
                    d.iter().flat_map(|v| f64::from(*v).to_le_bytes()).collect()
                } else {
                    d.iter().flat_map(|v| v.to_le_bytes()).collect()
                }
            })
            .collect();
        let views = good.iter().zip(&bytes).map(|((n, s, _), b)| {
            let dtype = if *n == "conv1.bias" {
                Dtype::F64
            } else {
                Dtype::F32
            };
            (n.to_string(), TensorView::new(dtype, s.clone(), b).unwrap())
        });
        let bytes = safetensors::serialize(views, None).unwrap();
        let e = PolicyNet::from_safetensors(&bytes, &SMALL).unwrap_err();
        assert!(
            matches!(&e, WeightsError::Dtype { tensor, found } if tensor == "conv1.bias" && found == "F64")
        );
        assert!(e.to_string().contains("conv1.bias"), "{e}");
    }

    #[test]
    fn malformed_bytes_never_panic() {
        let bytes = to_bytes(&owned(&PolicyNet::xavier(SMALL, 1)));
        for len in (0..bytes.len())
            .step_by(997)
            .chain([1, 7, 8, 9, bytes.len() - 1])
        {
            let e = PolicyNet::from_safetensors(&bytes[..len], &SMALL).unwrap_err();
            assert!(matches!(e, WeightsError::Malformed(_)), "{len}: {e}");
        }
        // Corrupt header bytes one at a time: an error or (if the JSON survives) a net.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for i in 0..400 {
            let mut b = bytes.clone();
            let at = if i < 200 {
                i % 300
            } else {
                rng.random_range(0..b.len())
            };
            b[at] = rng.random();
            let _ = PolicyNet::from_safetensors(&b, &SMALL);
        }
        let mut huge = bytes.clone();
        huge[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(PolicyNet::from_safetensors(&huge, &SMALL).is_err());
    }

    #[test]
    fn load_errors_name_the_file() {
        let path = temp_path("truncated.safetensors");
        let bytes = to_bytes(&owned(&PolicyNet::xavier(SMALL, 1)));
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let e = PolicyNet::load(&path, &SMALL).unwrap_err();
        std::fs::remove_file(&path).unwrap();
        assert!(matches!(&e, WeightsError::InFile { source, .. }
            if matches!(**source, WeightsError::Malformed(_))));
        assert!(e.to_string().contains("truncated.safetensors"), "{e}");
        let e = PolicyNet::load(&temp_path("absent.safetensors"), &SMALL).unwrap_err();
        assert!(matches!(e, WeightsError::Read { .. }));
        assert!(e.to_string().contains("absent.safetensors"), "{e}");
    }
}
