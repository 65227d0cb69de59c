//! Adam, the optimiser of training, with moments that a checkpoint saves and restores,
//! so that a resumed run takes the same steps as one never stopped.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Tensor, Var};
use candle_nn::VarMap;

use super::candle;
use crate::LearnError;

/// Adam (β = 0.9, 0.999, ε = 1e-8) whose moments can be saved and restored.
pub(super) struct Adam {
    learning_rate: f64,
    pub(super) step: u64,
    vars: Vec<(String, Var)>,
    first: Vec<Tensor>,
    second: Vec<Tensor>,
}

impl Adam {
    const BETA1: f64 = 0.9;
    const BETA2: f64 = 0.999;
    const EPS: f64 = 1e-8;

    pub(super) fn new(varmap: &VarMap, learning_rate: f64) -> candle_core::Result<Self> {
        let mut vars: Vec<(String, Var)> = varmap
            .data()
            .lock()
            .expect("the var map lock")
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let zeros = |v: &Var| v.as_tensor().zeros_like();
        Ok(Self {
            first: vars
                .iter()
                .map(|(_, v)| zeros(v))
                .collect::<candle_core::Result<_>>()?,
            second: vars
                .iter()
                .map(|(_, v)| zeros(v))
                .collect::<candle_core::Result<_>>()?,
            vars,
            learning_rate,
            step: 0,
        })
    }

    pub(super) fn update(&mut self, loss: &Tensor) -> candle_core::Result<()> {
        let grads = loss.backward()?;
        self.step += 1;
        let t = self.step as i32;
        let (c1, c2) = (1.0 - Self::BETA1.powi(t), 1.0 - Self::BETA2.powi(t));
        for (i, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var) else { continue };
            self.first[i] = ((&self.first[i] * Self::BETA1)? + (g * (1.0 - Self::BETA1))?)?;
            self.second[i] =
                ((&self.second[i] * Self::BETA2)? + (g.sqr()? * (1.0 - Self::BETA2))?)?;
            let step = ((&self.first[i] / c1)? / ((&self.second[i] / c2)?.sqrt()? + Self::EPS)?)?;
            var.set(&(var.as_tensor() - (step * self.learning_rate)?)?)?;
        }
        Ok(())
    }

    pub(super) fn tensors(&self) -> HashMap<String, Tensor> {
        let mut out = HashMap::new();
        for (i, (name, var)) in self.vars.iter().enumerate() {
            out.insert(format!("param.{name}"), var.as_tensor().clone());
            out.insert(format!("adam_m.{name}"), self.first[i].clone());
            out.insert(format!("adam_v.{name}"), self.second[i].clone());
        }
        out
    }

    pub(super) fn restore(
        &mut self,
        tensors: &HashMap<String, Tensor>,
        path: &Path,
    ) -> Result<(), LearnError> {
        let get = |key: String| {
            tensors
                .get(&key)
                .cloned()
                .ok_or_else(|| LearnError::Corrupt {
                    path: path.to_path_buf(),
                    reason: format!("tensor `{key}` is missing"),
                })
        };
        for (i, (name, var)) in self.vars.iter().enumerate() {
            var.set(&get(format!("param.{name}"))?)
                .map_err(|e| candle(path, e))?;
            self.first[i] = get(format!("adam_m.{name}"))?;
            self.second[i] = get(format!("adam_v.{name}"))?;
        }
        Ok(())
    }
}
