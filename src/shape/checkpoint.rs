//! Loading and saving VAE weights: the original SDFEst PyTorch state dicts (method §1.2, §6) through
//! burn-store's `PytorchStore`, our own weights as SafeTensors, and the deterministic weight rule of
//! method §3.6 that stands in for the published checkpoints in tests.
//!
//! PyTorch key ↔ burn module path: `encoder._features.{0,2,4}` ↔ `encoder.features.{0,1,2}`,
//! `decoder._fc_layers.i` ↔ `decoder.fc_layers.i`, `decoder._conv_layers.i` ↔ `decoder.conv_layers.i`;
//! `linear_*` keep their names. Linear weights are `(out, in)` in PyTorch and `(in, out)` in burn; the
//! store's PyTorch adapter transposes them.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::prelude::Device;
use burn::store::pytorch_reader::{DType as TorchDType, PytorchReader};
use burn::store::{ModuleSnapshot, PytorchStore, SafetensorsStore};
use burn::tensor::{Tensor, TensorData};

use super::vae::{
    DECODER_CONV_CHANNELS, DECODER_CONV_KERNELS, DECODER_FC_SIZES, DECODER_START_CHANNELS,
    ENCODER_CONV_CHANNELS, SdfDecoder, SdfEncoder, SdfVae, VaeConfig, VaeError, set_param,
};

/// Amplitude of the deterministic weight rule (method §3.6): `v = 0.3·sin(0.37·j + 0.9·k)`.
pub const DETERMINISTIC_AMPLITUDE: f64 = 0.3;
/// Per-element frequency of the deterministic weight rule.
pub const DETERMINISTIC_ELEMENT_FREQ: f64 = 0.37;
/// Per-entry phase step of the deterministic weight rule.
pub const DETERMINISTIC_ENTRY_PHASE: f64 = 0.9;

/// PyTorch state-dict prefix of the encoder in a full-VAE checkpoint.
const ENCODER_PREFIX: &str = "encoder.";
/// PyTorch state-dict prefix of the decoder in a full-VAE checkpoint.
const DECODER_PREFIX: &str = "decoder.";

/// Errors loading or saving weights. Each names the file and, where it applies, the state-dict key.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// The file could not be read or parsed as a PyTorch checkpoint.
    #[error("cannot read PyTorch checkpoint: {message}: {}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A key the model needs is not in the state dict.
    #[error("state dict has no key `{key}` (the SDFEst VAE needs it, method §1.2): {}", path.display())]
    MissingKey {
        /// The PyTorch key.
        key: String,
        /// The file.
        path: PathBuf,
    },
    /// A tensor has the wrong shape.
    #[error("state dict key `{key}` has shape {found:?} where {expected:?} is required: {}", path.display())]
    WrongShape {
        /// The PyTorch key.
        key: String,
        /// Required shape.
        expected: Vec<usize>,
        /// Shape in the file.
        found: Vec<usize>,
        /// The file.
        path: PathBuf,
    },
    /// A tensor is not float32.
    #[error("state dict key `{key}` has dtype {found} where float32 is required: {}", path.display())]
    WrongDtype {
        /// The PyTorch key.
        key: String,
        /// Dtype in the file.
        found: String,
        /// The file.
        path: PathBuf,
    },
    /// burn-store failed to apply or write the tensors.
    #[error("{action} weights failed: {message}: {}", path.display())]
    Store {
        /// "loading" or "saving".
        action: &'static str,
        /// The store's message.
        message: String,
        /// The file.
        path: PathBuf,
    },
    /// An in-memory state dict entry is missing or malformed.
    #[error("state dict entry `{key}`: {message}")]
    Entry {
        /// The PyTorch key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] VaeError),
}

/// One state-dict entry in PyTorch layout (Linear weights `(out, in)`, C order).
#[derive(Debug, Clone, PartialEq)]
pub struct StateEntry {
    /// PyTorch key, e.g. `decoder._fc_layers.0.weight`.
    pub key: String,
    /// PyTorch shape.
    pub shape: Vec<usize>,
    /// Values, C order.
    pub values: Vec<f32>,
}

/// An ordered PyTorch-layout state dict held in memory.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StateDict {
    /// Entries in state-dict order.
    pub entries: Vec<StateEntry>,
}

impl StateDict {
    /// The entry with this key.
    pub fn get(&self, key: &str) -> Option<&StateEntry> {
        self.entries.iter().find(|e| e.key == key)
    }
}

/// The keys and PyTorch shapes of the `SDFEncoder` state dict (without the `encoder.` prefix), in
/// state-dict order (method §1.2).
pub fn encoder_keys(config: &VaeConfig) -> Vec<(String, Vec<usize>)> {
    let mut keys = Vec::new();
    let mut c_in = 1;
    for (i, &c_out) in ENCODER_CONV_CHANNELS.iter().enumerate() {
        keys.push((
            format!("_features.{}.weight", 2 * i),
            vec![c_out, c_in, 3, 3, 3],
        ));
        keys.push((format!("_features.{}.bias", 2 * i), vec![c_out]));
        c_in = c_out;
    }
    let n = config.encoder_feature_len();
    for head in ["linear_means", "linear_log_var"] {
        keys.push((format!("{head}.weight"), vec![config.latent_size, n]));
        keys.push((format!("{head}.bias"), vec![config.latent_size]));
    }
    keys
}

/// The keys and PyTorch shapes of the `SDFDecoder` state dict (without the `decoder.` prefix), in
/// state-dict order (method §1.2).
pub fn decoder_keys(config: &VaeConfig) -> Vec<(String, Vec<usize>)> {
    let mut keys = Vec::new();
    let mut n_in = config.latent_size;
    for (i, &n_out) in DECODER_FC_SIZES.iter().enumerate() {
        keys.push((format!("_fc_layers.{i}.weight"), vec![n_out, n_in]));
        keys.push((format!("_fc_layers.{i}.bias"), vec![n_out]));
        n_in = n_out;
    }
    let mut c_in = DECODER_START_CHANNELS;
    for (i, (&c_out, &k)) in DECODER_CONV_CHANNELS
        .iter()
        .zip(&DECODER_CONV_KERNELS)
        .enumerate()
    {
        keys.push((
            format!("_conv_layers.{i}.weight"),
            vec![c_out, c_in, k, k, k],
        ));
        keys.push((format!("_conv_layers.{i}.bias"), vec![c_out]));
        c_in = c_out;
    }
    keys
}

/// The keys and shapes of the whole `SDFVAE` state dict, encoder first (method §1.2).
pub fn vae_keys(config: &VaeConfig) -> Vec<(String, Vec<usize>)> {
    let enc = encoder_keys(config)
        .into_iter()
        .map(|(k, s)| (format!("{ENCODER_PREFIX}{k}"), s));
    let dec = decoder_keys(config)
        .into_iter()
        .map(|(k, s)| (format!("{DECODER_PREFIX}{k}"), s));
    enc.chain(dec).collect()
}

/// The full-VAE state dict with every weight set by the deterministic rule of method §3.6: for entry
/// index `k` (encoder keys first) and flat C-order index `j`, `v = 0.3·sin(0.37·j + 0.9·k)`.
pub fn deterministic_state_dict(config: &VaeConfig) -> Result<StateDict, CheckpointError> {
    config.validate()?;
    let entries = vae_keys(config)
        .into_iter()
        .enumerate()
        .map(|(k, (key, shape))| {
            let n: usize = shape.iter().product();
            let values = (0..n)
                .map(|j| {
                    (DETERMINISTIC_AMPLITUDE
                        * (DETERMINISTIC_ELEMENT_FREQ * j as f64
                            + DETERMINISTIC_ENTRY_PHASE * k as f64)
                            .sin()) as f32
                })
                .collect();
            StateEntry { key, shape, values }
        })
        .collect();
    Ok(StateDict { entries })
}

fn entry<'a>(
    dict: &'a StateDict,
    key: &str,
    shape: &[usize],
) -> Result<&'a StateEntry, CheckpointError> {
    let e = dict.get(key).ok_or_else(|| CheckpointError::Entry {
        key: key.to_string(),
        message: "missing".into(),
    })?;
    if e.shape != shape || e.values.len() != shape.iter().product::<usize>() {
        return Err(CheckpointError::Entry {
            key: key.to_string(),
            message: format!(
                "shape {:?} with {} values where {shape:?} is required",
                e.shape,
                e.values.len()
            ),
        });
    }
    Ok(e)
}

fn tensor<const D: usize>(e: &StateEntry, device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(e.values.clone(), e.shape.clone()), device)
}

fn set_conv(
    conv: &mut burn::nn::conv::Conv3d,
    dict: &StateDict,
    prefix: &str,
    shape: &[usize],
    device: &Device,
) -> Result<(), CheckpointError> {
    let w = entry(dict, &format!("{prefix}.weight"), shape)?;
    let b = entry(dict, &format!("{prefix}.bias"), &shape[..1])?;
    set_param(&mut conv.weight, tensor::<5>(w, device));
    if let Some(bias) = conv.bias.as_mut() {
        set_param(bias, tensor::<1>(b, device));
    }
    Ok(())
}

fn set_linear(
    linear: &mut burn::nn::Linear,
    dict: &StateDict,
    prefix: &str,
    shape: &[usize],
    device: &Device,
) -> Result<(), CheckpointError> {
    let w = entry(dict, &format!("{prefix}.weight"), shape)?;
    let b = entry(dict, &format!("{prefix}.bias"), &shape[..1])?;
    // PyTorch (out, in) → burn (in, out).
    set_param(&mut linear.weight, tensor::<2>(w, device).transpose());
    if let Some(bias) = linear.bias.as_mut() {
        set_param(bias, tensor::<1>(b, device));
    }
    Ok(())
}

impl SdfEncoder {
    /// An encoder from an in-memory PyTorch-layout state dict whose keys carry `prefix` (`"encoder."`
    /// for a full-VAE dict, `""` for an encoder dict).
    pub fn from_state_dict(
        dict: &StateDict,
        prefix: &str,
        config: &VaeConfig,
        device: &Device,
    ) -> Result<Self, CheckpointError> {
        let mut enc = SdfEncoder::new(config, device)?;
        let keys = encoder_keys(config);
        for (i, conv) in enc.features.iter_mut().enumerate() {
            set_conv(
                conv,
                dict,
                &format!("{prefix}_features.{}", 2 * i),
                &keys[2 * i].1,
                device,
            )?;
        }
        let n = ENCODER_CONV_CHANNELS.len() * 2;
        set_linear(
            &mut enc.linear_means,
            dict,
            &format!("{prefix}linear_means"),
            &keys[n].1,
            device,
        )?;
        set_linear(
            &mut enc.linear_log_var,
            dict,
            &format!("{prefix}linear_log_var"),
            &keys[n + 2].1,
            device,
        )?;
        Ok(enc)
    }
}

impl SdfDecoder {
    /// A decoder from an in-memory PyTorch-layout state dict whose keys carry `prefix` (`"decoder."`
    /// for a full-VAE dict, `""` for a decoder dict).
    pub fn from_state_dict(
        dict: &StateDict,
        prefix: &str,
        config: &VaeConfig,
        device: &Device,
    ) -> Result<Self, CheckpointError> {
        let mut dec = SdfDecoder::new(config, device)?;
        let keys = decoder_keys(config);
        for (i, fc) in dec.fc_layers.iter_mut().enumerate() {
            set_linear(
                fc,
                dict,
                &format!("{prefix}_fc_layers.{i}"),
                &keys[2 * i].1,
                device,
            )?;
        }
        let n = DECODER_FC_SIZES.len() * 2;
        for (i, conv) in dec.conv_layers.iter_mut().enumerate() {
            set_conv(
                conv,
                dict,
                &format!("{prefix}_conv_layers.{i}"),
                &keys[n + 2 * i].1,
                device,
            )?;
        }
        Ok(dec)
    }

    /// The method §3.6 test decoder: [`deterministic_state_dict`] applied to the whole VAE, decoder part.
    pub fn deterministic(config: &VaeConfig, device: &Device) -> Result<Self, CheckpointError> {
        Self::from_state_dict(
            &deterministic_state_dict(config)?,
            DECODER_PREFIX,
            config,
            device,
        )
    }
}

impl SdfVae {
    /// A VAE from an in-memory full-VAE PyTorch-layout state dict (`encoder.*`, `decoder.*`).
    pub fn from_state_dict(
        dict: &StateDict,
        config: &VaeConfig,
        device: &Device,
    ) -> Result<Self, CheckpointError> {
        Ok(Self {
            encoder: SdfEncoder::from_state_dict(dict, ENCODER_PREFIX, config, device)?,
            decoder: SdfDecoder::from_state_dict(dict, DECODER_PREFIX, config, device)?,
        })
    }

    /// The method §3.6 test VAE (every weight from [`deterministic_state_dict`]).
    pub fn deterministic(config: &VaeConfig, device: &Device) -> Result<Self, CheckpointError> {
        Self::from_state_dict(&deterministic_state_dict(config)?, config, device)
    }
}

/// Checks that the checkpoint holds every `expected` key with the right shape and dtype, so that
/// problems are reported with the PyTorch key rather than as a store-internal module path.
fn validate_pytorch(
    path: &Path,
    expected: &[(String, Vec<usize>)],
    prefix: &str,
) -> Result<(), CheckpointError> {
    let reader = PytorchReader::new(path).map_err(|e| CheckpointError::Read {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let tensors: HashMap<&str, _> = reader
        .tensors()
        .iter()
        .map(|(k, v)| (k.as_str(), v))
        .collect();
    for (key, shape) in expected {
        let key = format!("{prefix}{key}");
        let t = tensors
            .get(key.as_str())
            .ok_or_else(|| CheckpointError::MissingKey {
                key: key.clone(),
                path: path.to_path_buf(),
            })?;
        if t.shape() != shape.as_slice() {
            return Err(CheckpointError::WrongShape {
                key,
                expected: shape.clone(),
                found: t.shape().to_vec(),
                path: path.to_path_buf(),
            });
        }
        if t.dtype() != TorchDType::F32 {
            return Err(CheckpointError::WrongDtype {
                key,
                found: format!("{:?}", t.dtype()),
                path: path.to_path_buf(),
            });
        }
    }
    Ok(())
}

/// Whether the checkpoint's decoder keys carry the `decoder.` prefix (a full-VAE file) or none (a
/// decoder-only state dict).
fn decoder_prefix(path: &Path) -> Result<&'static str, CheckpointError> {
    let reader = PytorchReader::new(path).map_err(|e| CheckpointError::Read {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let bare = reader
        .tensors()
        .keys()
        .any(|k| k.starts_with("_fc_layers."));
    let full = reader.tensors().keys().any(|k| k.starts_with("decoder."));
    Ok(if bare && !full { "" } else { DECODER_PREFIX })
}

fn store_error(action: &'static str, path: &Path, e: impl std::fmt::Display) -> CheckpointError {
    CheckpointError::Store {
        action,
        message: e.to_string(),
        path: path.to_path_buf(),
    }
}

/// Loads an original SDFEst VAE checkpoint (`torch.save(SDFVAE.state_dict())`, method §6) from `path`.
pub fn load_pytorch_vae(
    path: impl AsRef<Path>,
    config: &VaeConfig,
    device: &Device,
) -> Result<SdfVae, CheckpointError> {
    let path = path.as_ref();
    config.validate()?;
    validate_pytorch(path, &vae_keys(config), "")?;
    load_pytorch(
        SdfVae::new(config, device)?,
        path,
        &[
            (r"^encoder\._features\.", "encoder.features."),
            (r"^decoder\._fc_layers\.", "decoder.fc_layers."),
            (r"^decoder\._conv_layers\.", "decoder.conv_layers."),
        ],
    )
}

/// Loads only the decoder from an original SDFEst checkpoint: a full-VAE file (`decoder.*` keys; the
/// encoder keys are ignored) or a decoder-only state dict (`_fc_layers.*`, `_conv_layers.*`).
pub fn load_pytorch_decoder(
    path: impl AsRef<Path>,
    config: &VaeConfig,
    device: &Device,
) -> Result<SdfDecoder, CheckpointError> {
    let path = path.as_ref();
    config.validate()?;
    let prefix = decoder_prefix(path)?;
    validate_pytorch(path, &decoder_keys(config), prefix)?;
    load_pytorch(
        SdfDecoder::new(config, device)?,
        path,
        &[
            (r"^(decoder\.)?_fc_layers\.", "fc_layers."),
            (r"^(decoder\.)?_conv_layers\.", "conv_layers."),
        ],
    )
}

/// Loads `module`'s weights from a PyTorch checkpoint whose keys are mapped to burn's module paths by
/// `remaps` (regex, replacement), in order. The one loader behind the PyTorch entry points.
fn load_pytorch<M: Module>(
    mut module: M,
    path: &Path,
    remaps: &[(&str, &str)],
) -> Result<M, CheckpointError> {
    let mut store = remaps
        .iter()
        .fold(PytorchStore::from_file(path), |store, &(from, to)| {
            store.with_key_remapping(from, to)
        });
    module
        .load_from(&mut store)
        .map_err(|e| store_error("loading", path, e))?;
    Ok(module)
}

/// Loads `module`'s weights from a file written by [`save_safetensors`]. The one loader behind the
/// SafeTensors entry points.
fn load_safetensors<M: Module>(mut module: M, path: &Path) -> Result<M, CheckpointError> {
    let mut store = SafetensorsStore::from_file(path);
    module
        .load_from(&mut store)
        .map_err(|e| store_error("loading", path, e))?;
    Ok(module)
}

/// Saves a module's weights (burn layout, burn module paths) as SafeTensors.
pub fn save_safetensors<M: Module>(
    module: &M,
    path: impl AsRef<Path>,
) -> Result<(), CheckpointError> {
    let path = path.as_ref();
    let mut store = SafetensorsStore::from_file(path);
    module
        .save_into(&mut store)
        .map_err(|e| store_error("saving", path, e))
}

/// Loads a VAE saved with [`save_safetensors`].
pub fn load_vae_safetensors(
    path: impl AsRef<Path>,
    config: &VaeConfig,
    device: &Device,
) -> Result<SdfVae, CheckpointError> {
    load_safetensors(SdfVae::new(config, device)?, path.as_ref())
}

/// Loads a decoder saved with [`save_safetensors`].
pub fn load_decoder_safetensors(
    path: impl AsRef<Path>,
    config: &VaeConfig,
    device: &Device,
) -> Result<SdfDecoder, CheckpointError> {
    load_safetensors(SdfDecoder::new(config, device)?, path.as_ref())
}

/// Every float32 tensor of a PyTorch checkpoint as an in-memory state dict (file order is not kept:
/// entries are sorted by key). Non-float tensors (such as `num_batches_tracked`) are skipped.
pub fn read_pytorch_state_dict(path: impl AsRef<Path>) -> Result<StateDict, CheckpointError> {
    let path = path.as_ref();
    let reader = PytorchReader::new(path).map_err(|e| CheckpointError::Read {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let mut entries = Vec::new();
    let mut keys: Vec<&String> = reader.tensors().keys().collect();
    keys.sort();
    for key in keys {
        let t = &reader.tensors()[key];
        if t.dtype() != TorchDType::F32 {
            continue;
        }
        let bytes = t.read().map_err(|e| CheckpointError::Read {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let values = bytes
            .chunks_exact(4)
            .map(|b| f32::from_ne_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        entries.push(StateEntry {
            key: key.clone(),
            shape: t.shape().to_vec(),
            values,
        });
    }
    Ok(StateDict { entries })
}

/// Writes a PyTorch-layout state dict as SafeTensors (PyTorch keys and layouts, float32, little endian),
/// with string `metadata` in the header; written to a temporary name and renamed.
pub fn save_state_dict_safetensors(
    dict: &StateDict,
    metadata: HashMap<String, String>,
    path: impl AsRef<Path>,
) -> Result<(), CheckpointError> {
    let path = path.as_ref();
    let bytes: Vec<Vec<u8>> = dict
        .entries
        .iter()
        .map(|e| e.values.iter().flat_map(|v| v.to_le_bytes()).collect())
        .collect();
    let views = dict
        .entries
        .iter()
        .zip(&bytes)
        .map(|(e, b)| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, e.shape.clone(), b)
                .map(|v| (e.key.clone(), v))
                .map_err(|err| store_error("saving", path, err))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let data = safetensors::serialize(views, Some(metadata))
        .map_err(|e| store_error("saving", path, e))?;
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, data).map_err(|e| store_error("saving", &tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| store_error("saving", path, e))
}

/// Reads a file written by [`save_state_dict_safetensors`]: the state dict (file order) and the metadata.
pub fn load_state_dict_safetensors(
    path: impl AsRef<Path>,
) -> Result<(StateDict, HashMap<String, String>), CheckpointError> {
    let path = path.as_ref();
    let data = std::fs::read(path).map_err(|e| store_error("loading", path, e))?;
    let st = safetensors::SafeTensors::deserialize(&data)
        .map_err(|e| store_error("loading", path, e))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&data)
        .map_err(|e| store_error("loading", path, e))?;
    let mut entries = Vec::new();
    for (key, view) in st.iter() {
        if view.dtype() != safetensors::Dtype::F32 {
            return Err(CheckpointError::WrongDtype {
                key: key.to_string(),
                found: format!("{:?}", view.dtype()),
                path: path.to_path_buf(),
            });
        }
        let values = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        entries.push(StateEntry {
            key: key.to_string(),
            shape: view.shape().to_vec(),
            values,
        });
    }
    Ok((
        StateDict { entries },
        meta.metadata().clone().unwrap_or_default(),
    ))
}

fn read_tensor<const D: usize>(key: &str, t: Tensor<D>) -> Result<Vec<f32>, CheckpointError> {
    t.into_data()
        .try_into_vec::<f32>()
        .map_err(|e| CheckpointError::Entry {
            key: key.to_string(),
            message: format!("{e:?}"),
        })
}

impl SdfVae {
    /// The weights as a full-VAE PyTorch-layout state dict (keys and order of [`vae_keys`]), the inverse of
    /// [`SdfVae::from_state_dict`].
    pub fn to_state_dict(&self, config: &VaeConfig) -> Result<StateDict, CheckpointError> {
        let mut values: Vec<Vec<f32>> = Vec::new();
        let conv = |c: &burn::nn::conv::Conv3d,
                    key: &str,
                    out: &mut Vec<Vec<f32>>|
         -> Result<(), CheckpointError> {
            out.push(read_tensor(key, c.weight.val())?);
            let b = c.bias.as_ref().ok_or_else(|| CheckpointError::Entry {
                key: key.to_string(),
                message: "no bias".into(),
            })?;
            out.push(read_tensor(key, b.val())?);
            Ok(())
        };
        let linear = |l: &burn::nn::Linear,
                      key: &str,
                      out: &mut Vec<Vec<f32>>|
         -> Result<(), CheckpointError> {
            // burn (in, out) → PyTorch (out, in).
            out.push(read_tensor(key, l.weight.val().transpose())?);
            let b = l.bias.as_ref().ok_or_else(|| CheckpointError::Entry {
                key: key.to_string(),
                message: "no bias".into(),
            })?;
            out.push(read_tensor(key, b.val())?);
            Ok(())
        };
        for c in &self.encoder.features {
            conv(c, "encoder._features", &mut values)?;
        }
        linear(
            &self.encoder.linear_means,
            "encoder.linear_means",
            &mut values,
        )?;
        linear(
            &self.encoder.linear_log_var,
            "encoder.linear_log_var",
            &mut values,
        )?;
        for l in &self.decoder.fc_layers {
            linear(l, "decoder._fc_layers", &mut values)?;
        }
        for c in &self.decoder.conv_layers {
            conv(c, "decoder._conv_layers", &mut values)?;
        }
        let keys = vae_keys(config);
        if keys.len() != values.len() {
            return Err(CheckpointError::Entry {
                key: "state dict".into(),
                message: format!("{} tensors for {} keys", values.len(), keys.len()),
            });
        }
        let entries = keys
            .into_iter()
            .zip(values)
            .map(|((key, shape), values)| {
                if values.len() == shape.iter().product::<usize>() {
                    Ok(StateEntry { key, shape, values })
                } else {
                    Err(CheckpointError::Entry {
                        key,
                        message: format!("{} values for shape {shape:?}", values.len()),
                    })
                }
            })
            .collect::<Result<_, _>>()?;
        Ok(StateDict { entries })
    }
}
