//! Adam (PyTorch semantics, no weight decay) with its state in plain tensors, so a checkpoint
//! can store and restore the moments exactly (tch's built-in optimiser cannot export them).

use std::collections::BTreeMap;
use std::path::Path;

use tch::{Kind, Tensor};

use crate::TrainError;

/// Adam over named parameters.
#[derive(Debug)]
pub struct Adam {
    params: BTreeMap<String, Tensor>,
    exp_avg: BTreeMap<String, Tensor>,
    exp_avg_sq: BTreeMap<String, Tensor>,
    /// Steps taken (the bias-correction counter).
    pub steps: u64,
    /// Learning rate.
    pub lr: f64,
    /// β1, β2.
    pub betas: (f64, f64),
    /// ε.
    pub eps: f64,
}

/// The trainable variables of `vs` (those that require gradients), by name: what [`Adam::new`]
/// is given.
pub fn trainable(vs: &tch::nn::VarStore) -> BTreeMap<String, Tensor> {
    vs.variables()
        .into_iter()
        .filter(|(_, v)| v.requires_grad())
        .collect()
}

impl Adam {
    /// Adam over `params` (the trainable variables) with β = (0.9, 0.999), ε = 1e-8.
    pub fn new(params: BTreeMap<String, Tensor>, lr: f64) -> Self {
        let zeros = |m: &BTreeMap<String, Tensor>| {
            m.iter()
                .map(|(k, v)| (k.clone(), v.zeros_like().detach()))
                .collect::<BTreeMap<_, _>>()
        };
        Self {
            exp_avg: zeros(&params),
            exp_avg_sq: zeros(&params),
            params,
            steps: 0,
            lr,
            betas: (0.9, 0.999),
            eps: 1e-8,
        }
    }

    /// The moment tensors (both, in parameter name order), sharing storage with the optimiser:
    /// what a data-parallel start copies from rank 0.
    pub(crate) fn moments(&self) -> Vec<Tensor> {
        self.exp_avg
            .values()
            .chain(self.exp_avg_sq.values())
            .map(Tensor::shallow_clone)
            .collect()
    }

    /// The first parameter (by name) holding a NaN or infinite value, if any.
    pub fn first_non_finite(&self) -> Option<&str> {
        tch::no_grad(|| {
            self.params
                .iter()
                .find(|(_, p)| p.isfinite().all().int64_value(&[]) == 0)
                .map(|(k, _)| k.as_str())
        })
    }

    /// Clears the gradients.
    pub fn zero_grad(&mut self) {
        for p in self.params.values_mut() {
            let mut g = p.grad();
            if g.defined() {
                let _ = g.detach_().zero_();
            }
        }
    }

    /// One update from the current gradients.
    pub fn step(&mut self) {
        self.steps += 1;
        let (b1, b2) = self.betas;
        let bc1 = 1.0 - b1.powi(self.steps as i32);
        let bc2 = 1.0 - b2.powi(self.steps as i32);
        tch::no_grad(|| {
            for (k, p) in self.params.iter_mut() {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let (Some(m), Some(v)) = (self.exp_avg.get_mut(k), self.exp_avg_sq.get_mut(k))
                else {
                    continue;
                };
                // In-place and fused ops: two parameter-sized temporaries instead of about
                // eight (each is a fresh allocation and a memory pass over 49M floats).
                let _ = m.lerp_(&g, 1.0 - b1);
                let _ = v.g_mul_scalar_(b2).addcmul_(&(&g * (1.0 - b2)), &g);
                // p −= lr/bc1 · m / (√v/√bc2 + ε), written as p += m / (denom · −bc1/lr).
                let mut denom = v.sqrt();
                let _ = denom
                    .g_div_scalar_(bc2.sqrt())
                    .g_add_scalar_(self.eps)
                    .g_mul_scalar_(-bc1 / self.lr);
                let _ = p.addcdiv_(m, &denom);
            }
        });
    }

    /// Writes the moments to a safetensors file (keys `exp_avg.<name>`, `exp_avg_sq.<name>`).
    pub fn save(&self, path: &Path) -> Result<(), TrainError> {
        let mut named: Vec<(String, Tensor)> = Vec::new();
        for (k, t) in &self.exp_avg {
            named.push((
                format!("exp_avg.{k}"),
                t.to_kind(Kind::Float).to_device(tch::Device::Cpu),
            ));
        }
        for (k, t) in &self.exp_avg_sq {
            named.push((
                format!("exp_avg_sq.{k}"),
                t.to_kind(Kind::Float).to_device(tch::Device::Cpu),
            ));
        }
        Tensor::write_safetensors(&named, path)?;
        Ok(())
    }

    /// Restores moments written by [`Adam::save`]; every parameter must be present.
    pub fn load(&mut self, path: &Path) -> Result<(), TrainError> {
        let mut stored: BTreeMap<String, Tensor> =
            Tensor::read_safetensors(path)?.into_iter().collect();
        for (prefix, map) in [
            ("exp_avg", &mut self.exp_avg),
            ("exp_avg_sq", &mut self.exp_avg_sq),
        ] {
            for (k, t) in map.iter_mut() {
                let src = stored.remove(&format!("{prefix}.{k}")).ok_or_else(|| {
                    TrainError::Config(format!(
                        "{}: optimiser state lacks `{prefix}.{k}`",
                        path.display()
                    ))
                })?;
                if src.size() != t.size() {
                    return Err(TrainError::Config(format!(
                        "{}: `{prefix}.{k}` has shape {:?}, expected {:?}",
                        path.display(),
                        src.size(),
                        t.size()
                    )));
                }
                tch::no_grad(|| t.copy_(&src.to_device(t.device())));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_step_moves_each_weight_by_lr_against_the_gradient_sign() {
        let p = Tensor::from_slice(&[1.0f32, -2.0, 3.0]).set_requires_grad(true);
        let mut opt = Adam::new(BTreeMap::from([("w".to_owned(), p.shallow_clone())]), 0.1);
        let loss = (&p * Tensor::from_slice(&[2.0f32, -0.5, 0.0])).sum(Kind::Float);
        opt.zero_grad();
        loss.backward();
        opt.step();
        let v: Vec<f32> = Vec::try_from(p.detach()).unwrap();
        // Adam's first step is lr·sign(g) (g ≠ 0); zero gradient leaves the weight.
        assert!(
            (v[0] - 0.9).abs() < 1e-5 && (v[1] + 1.9).abs() < 1e-5 && v[2] == 3.0,
            "{v:?}"
        );
    }

    #[test]
    fn three_steps_match_the_adam_recurrence_in_f64() {
        let init = [0.5f64, -1.5, 2.0, 0.0];
        let p = Tensor::from_slice(&init.map(|x| x as f32)).set_requires_grad(true);
        let lr = 0.01;
        let mut opt = Adam::new(BTreeMap::from([("w".to_owned(), p.shallow_clone())]), lr);
        let coef = [
            [1.0f64, -2.0, 0.5, 3.0],
            [0.2, 1.0, -4.0, 0.0],
            [-1.0, 0.3, 2.0, 1e-3],
        ];
        let (mut w, mut m, mut v) = (init, [0.0f64; 4], [0.0f64; 4]);
        for (t, c) in coef.iter().enumerate() {
            // loss = Σ c·w², so g = 2·c·w.
            let ct = Tensor::from_slice(&c.map(|x| x as f32));
            let loss = (&p * &p * ct).sum(Kind::Float);
            opt.zero_grad();
            loss.backward();
            opt.step();
            let step = (t + 1) as i32;
            for i in 0..4 {
                let g = 2.0 * c[i] * w[i];
                m[i] = 0.9 * m[i] + 0.1 * g;
                v[i] = 0.999 * v[i] + 0.001 * g * g;
                let denom = (v[i] / (1.0 - 0.999f64.powi(step))).sqrt() + 1e-8;
                w[i] -= lr / (1.0 - 0.9f64.powi(step)) * m[i] / denom;
            }
        }
        let got: Vec<f32> = Vec::try_from(p.detach()).unwrap();
        for (g, e) in got.iter().zip(w) {
            assert!((f64::from(*g) - e).abs() < 1e-5, "{got:?} vs {w:?}");
        }
        assert!(got
            .iter()
            .zip(init)
            .any(|(g, i)| (f64::from(*g) - i).abs() > 1e-3));
    }
}
