//! Adam (Kingma & Ba 2015) over flat parameter tensors, as `torch.optim.Adam` with default betas and eps
//! (the optimizer of every SDFEst training script).

/// Default first-moment decay.
pub const BETA1: f64 = 0.9;
/// Default second-moment decay.
pub const BETA2: f64 = 0.999;
/// Default denominator epsilon.
pub const EPS: f64 = 1e-8;

/// Adam state for a list of parameter tensors.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    /// Learning rate.
    pub lr: f64,
    /// Steps taken.
    pub step: u64,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
}

/// Errors of the optimizer.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum AdamError {
    /// Parameters and gradients do not line up.
    #[error("tensor {index}: {params} parameters but {grads} gradient values")]
    Shape {
        /// Tensor index.
        index: usize,
        /// Parameter count.
        params: usize,
        /// Gradient count.
        grads: usize,
    },
    /// A gradient is NaN or infinite (the step is refused so the weights stay usable).
    #[error("tensor {index}: non-finite gradient")]
    NonFinite {
        /// Tensor index.
        index: usize,
    },
}

impl Adam {
    /// State for tensors of the given sizes.
    pub fn new(lr: f64, sizes: &[usize]) -> Self {
        Self {
            lr,
            step: 0,
            m: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            v: sizes.iter().map(|&n| vec![0.0; n]).collect(),
        }
    }

    /// The moment buffers as little-endian f32 (`m` then `v`, tensor by tensor), for checkpoints.
    pub fn to_bytes(&self) -> Vec<u8> {
        self.m
            .iter()
            .chain(&self.v)
            .flat_map(|t| t.iter().flat_map(|x| x.to_le_bytes()))
            .collect()
    }

    /// Restores state written by [`Adam::to_bytes`]; `None` if the sizes do not match.
    pub fn from_bytes(lr: f64, step: u64, sizes: &[usize], bytes: &[u8]) -> Option<Self> {
        let total: usize = sizes.iter().sum();
        if bytes.len() != 8 * total {
            return None;
        }
        let mut floats = bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]));
        let mut take = |n: usize| -> Vec<f32> { floats.by_ref().take(n).collect() };
        let m = sizes.iter().map(|&n| take(n)).collect();
        let v = sizes.iter().map(|&n| take(n)).collect();
        Some(Self { lr, step, m, v })
    }

    /// One update of `params` with `grads` (same tensor order and sizes).
    pub fn update(&mut self, params: &mut [&mut [f32]], grads: &[&[f32]]) -> Result<(), AdamError> {
        if params.len() != self.m.len() || grads.len() != self.m.len() {
            return Err(AdamError::Shape {
                index: params.len().min(grads.len()),
                params: params.len(),
                grads: grads.len(),
            });
        }
        for (index, (p, g)) in params.iter().zip(grads).enumerate() {
            if p.len() != g.len() || p.len() != self.m[index].len() {
                return Err(AdamError::Shape {
                    index,
                    params: p.len(),
                    grads: g.len(),
                });
            }
            if g.iter().any(|x| !x.is_finite()) {
                return Err(AdamError::NonFinite { index });
            }
        }
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - BETA1.powi(t);
        let bc2 = 1.0 - BETA2.powi(t);
        let step_size = self.lr / bc1;
        for (index, (p, g)) in params.iter_mut().zip(grads).enumerate() {
            let (m, v) = (&mut self.m[index], &mut self.v[index]);
            for i in 0..p.len() {
                let gi = g[i] as f64;
                let mi = BETA1 * m[i] as f64 + (1.0 - BETA1) * gi;
                let vi = BETA2 * v[i] as f64 + (1.0 - BETA2) * gi * gi;
                m[i] = mi as f32;
                v[i] = vi as f32;
                // PyTorch: p -= lr/bc1 · m / (sqrt(v/bc2) + eps)
                p[i] -= (step_size * mi / ((vi / bc2).sqrt() + EPS)) as f32;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_steps_match_pytorch_formula_and_minimize_a_quadratic() {
        // With constant gradient g, Adam's first step moves each parameter by exactly lr·sign(g).
        let mut p = vec![1.0f32, -2.0];
        let mut adam = Adam::new(0.1, &[2]);
        adam.update(&mut [&mut p], &[&[0.5, -3.0]]).unwrap();
        assert!(
            (p[0] - 0.9).abs() < 1e-6 && (p[1] + 1.9).abs() < 1e-6,
            "{p:?}"
        );
        // Minimize (x − 3)².
        let mut x = vec![0.0f32];
        let mut adam = Adam::new(0.05, &[1]);
        for _ in 0..2000 {
            let g = [2.0 * (x[0] - 3.0)];
            adam.update(&mut [&mut x], &[&g]).unwrap();
        }
        assert!((x[0] - 3.0).abs() < 1e-2, "{x:?}");
        assert!(matches!(
            adam.update(&mut [&mut x], &[&[f32::NAN]]),
            Err(AdamError::NonFinite { index: 0 })
        ));
        assert!(matches!(
            adam.update(&mut [&mut x], &[&[1.0, 2.0]]),
            Err(AdamError::Shape { .. })
        ));
    }
}
