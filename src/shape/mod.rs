//! Signed distance field grids in the normalized object frame, and the SDFEst shape VAE.

pub mod aspect;
pub mod checkpoint;
pub mod fast_decoder;
pub mod fast_vae;
mod grid;
mod kernels;
pub mod prototypes;
pub mod registry;
pub mod vae;

pub use checkpoint::{
    CheckpointError, StateDict, StateEntry, load_decoder_safetensors, load_pytorch_decoder,
    load_pytorch_vae, load_vae_safetensors, save_safetensors,
};
pub use fast_decoder::{ConvKernel, DecoderTape, FastDecoder, FastDecoderError, LinearizedDecoder};
pub use fast_vae::{FastVae, FastVaeError, VaeLossTerms, VaeSample};
pub use grid::{GridError, SdfGrid, TrilinearSample};
pub use prototypes::{LatentPrototypes, PrototypeError};
pub use vae::{LATENT_SIZE, SdfDecoder, SdfEncoder, SdfVae, VaeConfig, VaeError, VaeOutput};
