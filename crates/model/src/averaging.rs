//! Checkpoint averaging: the mean of several checkpoints' weights, as one checkpoint.
//!
//! With a constant learning rate the weights keep moving around a good region, and
//! neighbouring checkpoints' validation scores swing by more than their standard error
//! (docs/learning.md). The mean of a few checkpoints of one run (stochastic weight
//! averaging, taken after the fact) sits nearer the middle of that region than any one of
//! them. It is a candidate like any checkpoint: it is chosen, or not, on validation homes.
//!
//! Every source must hold the same network; float tensors are averaged element by element
//! (in f64), any other tensor must be equal in all of them. The result is written as
//! `export_weights` writes (weights only, atomically), its meta that of the last source with
//! the sources listed under `extra.averaged_from`, and it is loaded once into the network
//! before anything is written, so a file that would not load is never made.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use burn::tensor::Device;
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

use crate::checkpoint::{
    WEIGHTS, model_from_weights, network_difference, read_verified, write_atomically,
};
use crate::error::{ModelError, Result};

/// Writes the mean of the weights of the checkpoints `sources` (at least two, each
/// verified) at `out`, which must not exist. Returns `out`.
pub fn average_weights(sources: &[PathBuf], out: &Path, device: &Device) -> Result<PathBuf> {
    if sources.len() < 2 {
        return Err(ModelError::Config(format!(
            "averaging needs at least two checkpoints, got {}",
            sources.len()
        )));
    }
    if out.exists() {
        return Err(ModelError::Config(format!(
            "{} already exists; remove it or average elsewhere",
            out.display()
        )));
    }
    let mut checkpoints = Vec::with_capacity(sources.len());
    for dir in sources {
        let mut checkpoint = read_verified(dir)?;
        let weights = checkpoint.files.remove(WEIGHTS).ok_or_else(|| {
            ModelError::checkpoint(dir.join(crate::checkpoint::META), "lists no weights")
        })?;
        checkpoints.push((dir, checkpoint.meta, weights));
    }
    let (first_dir, first_meta, _) = &checkpoints[0];
    for (dir, meta, _) in &checkpoints[1..] {
        if meta.network != first_meta.network {
            return Err(ModelError::Config(format!(
                "{} holds another network than {}: {}",
                dir.display(),
                first_dir.display(),
                network_difference(&first_meta.network, &meta.network)
            )));
        }
    }
    let weights: Vec<&[u8]> = checkpoints.iter().map(|(_, _, w)| &w[..]).collect();
    let origins: Vec<PathBuf> = checkpoints
        .iter()
        .map(|(d, _, _)| d.join(WEIGHTS))
        .collect();
    let averaged = mean_of_safetensors(&weights, &origins)?;
    // Loaded once, so that what is written is a checkpoint of this network.
    model_from_weights(&first_meta.network, averaged.clone(), device, out)?;
    let Some((_, last_meta, _)) = checkpoints.last() else {
        unreachable!("at least two checkpoints were read");
    };
    let mut meta = last_meta.clone();
    let listed: Vec<serde_json::Value> = checkpoints
        .iter()
        .map(|(dir, meta, _)| serde_json::json!({"step": meta.step, "dir": dir.display().to_string()}))
        .collect();
    match &mut meta.extra {
        serde_json::Value::Object(extra) => {
            extra.insert("averaged_from".into(), serde_json::Value::Array(listed));
        }
        other => *other = serde_json::json!({ "averaged_from": listed }),
    }
    meta.files.clear();
    write_atomically(out, &[(WEIGHTS, &averaged[..])], meta)?;
    Ok(out.to_path_buf())
}

/// The element-wise mean of safetensors files holding the same tensors (names, dtypes and
/// shapes); the first file's metadata is kept. `origins` name the files in errors.
pub fn mean_of_safetensors(files: &[&[u8]], origins: &[PathBuf]) -> Result<Vec<u8>> {
    let (Some(first), Some(first_origin)) = (files.first(), origins.first()) else {
        return Err(ModelError::Config("nothing to average".into()));
    };
    let metadata = SafeTensors::read_metadata(first)
        .map_err(|e| ModelError::checkpoint(first_origin, format!("invalid safetensors: {e}")))?
        .1
        .metadata()
        .clone();
    let parsed: Vec<SafeTensors<'_>> = files
        .iter()
        .zip(origins)
        .map(|(bytes, origin)| parse(bytes, origin))
        .collect::<Result<_>>()?;
    let mut names: Vec<String> = parsed[0].names().into_iter().map(String::from).collect();
    names.sort();
    let mut means: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::with_capacity(names.len());
    for name in &names {
        let views: Vec<TensorView<'_>> = parsed
            .iter()
            .zip(origins)
            .map(|(file, origin)| {
                file.tensor(name).map_err(|_| {
                    ModelError::checkpoint(origin, format!("holds no tensor {name:?}"))
                })
            })
            .collect::<Result<_>>()?;
        let reference = &views[0];
        for (view, origin) in views.iter().zip(origins).skip(1) {
            if view.dtype() != reference.dtype() || view.shape() != reference.shape() {
                return Err(ModelError::checkpoint(
                    origin,
                    format!(
                        "tensor {name:?} is {:?} {:?}, {} has {:?} {:?}",
                        view.dtype(),
                        view.shape(),
                        first_origin.display(),
                        reference.dtype(),
                        reference.shape()
                    ),
                ));
            }
        }
        let data = match reference.dtype() {
            Dtype::F32 => mean_f32(&views),
            Dtype::F64 => mean_f64(&views),
            _ => {
                if let Some((_, origin)) = views
                    .iter()
                    .zip(origins)
                    .find(|(view, _)| view.data() != reference.data())
                {
                    return Err(ModelError::checkpoint(
                        origin,
                        format!(
                            "tensor {name:?} ({:?}) differs from {}'s and cannot be averaged",
                            reference.dtype(),
                            first_origin.display()
                        ),
                    ));
                }
                reference.data().to_vec()
            }
        };
        means.push((
            name.clone(),
            reference.dtype(),
            reference.shape().to_vec(),
            data,
        ));
    }
    if let Some((file, origin)) = parsed
        .iter()
        .zip(origins)
        .find(|(f, _)| f.len() != names.len())
    {
        return Err(ModelError::checkpoint(
            origin,
            format!(
                "holds {} tensors, {} holds {}",
                file.len(),
                first_origin.display(),
                names.len()
            ),
        ));
    }
    let views: Vec<(String, TensorView<'_>)> = means
        .iter()
        .map(|(name, dtype, shape, data)| {
            TensorView::new(*dtype, shape.clone(), data)
                .map(|view| (name.clone(), view))
                .map_err(|e| ModelError::checkpoint(first_origin, format!("tensor {name:?}: {e}")))
        })
        .collect::<Result<_>>()?;
    let metadata: Option<HashMap<String, String>> = metadata;
    safetensors::serialize(views, metadata)
        .map_err(|e| ModelError::checkpoint(first_origin, format!("serialising the mean: {e}")))
}

fn parse<'a>(bytes: &'a [u8], origin: &Path) -> Result<SafeTensors<'a>> {
    SafeTensors::deserialize(bytes)
        .map_err(|e| ModelError::checkpoint(origin, format!("invalid safetensors: {e}")))
}

fn mean_f32(views: &[TensorView<'_>]) -> Vec<u8> {
    mean_of::<4>(
        views,
        |word| f32::from_le_bytes(word) as f64,
        |mean| (mean as f32).to_le_bytes().to_vec(),
    )
}

fn mean_f64(views: &[TensorView<'_>]) -> Vec<u8> {
    mean_of::<8>(views, f64::from_le_bytes, |mean| {
        mean.to_le_bytes().to_vec()
    })
}

/// The element-wise mean of tensors of `N`-byte little-endian floats, summed in f64.
fn mean_of<const N: usize>(
    views: &[TensorView<'_>],
    read: impl Fn([u8; N]) -> f64,
    write: impl Fn(f64) -> Vec<u8>,
) -> Vec<u8> {
    let mut sums = vec![0f64; views[0].data().len() / N];
    for view in views {
        for (sum, bytes) in sums.iter_mut().zip(view.data().chunks_exact(N)) {
            let mut word = [0u8; N];
            word.copy_from_slice(bytes);
            *sum += read(word);
        }
    }
    let n = views.len() as f64;
    sums.iter().flat_map(|sum| write(sum / n)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(tensors: &[(&str, Dtype, &[u8])]) -> Vec<u8> {
        let views: Vec<(String, TensorView<'_>)> = tensors
            .iter()
            .map(|(name, dtype, data)| {
                let elements = data.len() / dtype.bitsize().div_ceil(8).max(1);
                (
                    name.to_string(),
                    TensorView::new(*dtype, vec![elements], data).unwrap(),
                )
            })
            .collect();
        safetensors::serialize(views, None).unwrap()
    }

    fn f32s(values: &[f32]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    fn origins(n: usize) -> Vec<PathBuf> {
        (0..n).map(|i| PathBuf::from(format!("ckpt-{i}"))).collect()
    }

    #[test]
    fn floats_are_averaged_and_equal_integers_kept() {
        let a = file(&[
            ("w", Dtype::F32, &f32s(&[1.0, -2.0, 3.0])),
            ("n", Dtype::I64, &7i64.to_le_bytes()),
        ]);
        let b = file(&[
            ("w", Dtype::F32, &f32s(&[3.0, 2.0, 3.0])),
            ("n", Dtype::I64, &7i64.to_le_bytes()),
        ]);
        let mean = mean_of_safetensors(&[&a, &b], &origins(2)).unwrap();
        let parsed = SafeTensors::deserialize(&mean).unwrap();
        assert_eq!(
            parsed.tensor("w").unwrap().data(),
            &f32s(&[2.0, 0.0, 3.0])[..]
        );
        assert_eq!(parsed.tensor("n").unwrap().data(), &7i64.to_le_bytes()[..]);
    }

    #[test]
    fn files_that_do_not_match_are_refused_naming_the_file() {
        let a = file(&[("w", Dtype::F32, &f32s(&[1.0, 2.0]))]);
        let longer = file(&[("w", Dtype::F32, &f32s(&[1.0, 2.0, 3.0]))]);
        let other_name = file(&[("v", Dtype::F32, &f32s(&[1.0, 2.0]))]);
        let extra = file(&[
            ("w", Dtype::F32, &f32s(&[1.0, 2.0])),
            ("v", Dtype::F32, &f32s(&[1.0])),
        ]);
        let ints = |v: i64| file(&[("n", Dtype::I64, &v.to_le_bytes())]);
        for (second, expected) in [
            (longer, "tensor \"w\" is F32 [3]"),
            (other_name, "holds no tensor \"w\""),
            (extra, "holds 2 tensors"),
        ] {
            let err = mean_of_safetensors(&[&a, &second], &origins(2))
                .unwrap_err()
                .to_string();
            assert!(err.contains("ckpt-1") && err.contains(expected), "{err}");
        }
        let err = mean_of_safetensors(&[&ints(1), &ints(2)], &origins(2))
            .unwrap_err()
            .to_string();
        assert!(err.contains("cannot be averaged"), "{err}");
    }
}
