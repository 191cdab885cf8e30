//! The resumable checkpoint (weights, Adam moments and counters), and starting from
//! another run's weights.

use super::{Trainer, agent_config_of};
use crate::algo::agent::network::PolicyNet;
use anyhow::{Context, Result, bail};
use candle_core::{DType, Tensor};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

impl Trainer {
    /// Where the resumable checkpoint of `out` goes.
    pub fn checkpoint_path(out: &Path) -> PathBuf {
        out.with_extension("ckpt.safetensors")
    }

    /// Writes weights, Adam moments and counters for `--resume`.
    pub fn save_checkpoint(&self, path: &Path) -> Result<()> {
        let mut tensors: HashMap<String, Tensor> = HashMap::new();
        for (i, (name, var)) in self.vars.iter().enumerate() {
            tensors.insert(name.clone(), var.as_tensor().clone());
            tensors.insert(format!("adam.m.{name}"), self.adam_m[i].clone());
            tensors.insert(format!("adam.v.{name}"), self.adam_v[i].clone());
        }
        tensors.insert(
            "trainer.state".into(),
            Tensor::new(&[self.update as f64, self.best_val], &self.device)?,
        );
        candle_core::safetensors::save(&tensors, path)
            .with_context(|| format!("writing checkpoint {}", path.display()))
    }

    /// Starts from the weights of `path` (fine-tuning), with fresh Adam moments and
    /// counters. The file must hold a network of this run's shape, mode and head.
    pub fn init_from(&mut self, path: &Path) -> Result<()> {
        let (net, meta) = PolicyNet::load(path, &self.shape)?;
        let theirs = agent_config_of(&meta, path)?;
        let ours = &self.cfg.agent;
        if (theirs.mode, theirs.viewpoint, theirs.aux) != (ours.mode, ours.viewpoint, ours.aux) {
            bail!(
                "{}: its agent is {:?} mode, {:?} viewpoint, {:?} aux inputs; this run's is {:?}, {:?}, {:?}",
                path.display(),
                theirs.mode,
                theirs.viewpoint,
                theirs.aux,
                ours.mode,
                ours.viewpoint,
                ours.aux
            );
        }
        Ok(self.net.load_from(&net)?)
    }

    /// Restores weights, Adam moments and counters from a checkpoint of [`Self::save_checkpoint`].
    pub fn resume_from(&mut self, path: &Path) -> Result<()> {
        let t = candle_core::safetensors::load(path, &self.device)
            .with_context(|| format!("reading checkpoint {}", path.display()))?;
        let get = |name: &str| {
            t.get(name)
                .with_context(|| format!("checkpoint {}: no tensor `{name}`", path.display()))
        };
        for (i, (name, var)) in self.vars.iter().enumerate() {
            for (what, dst) in [
                (name.clone(), None),
                (format!("adam.m.{name}"), Some(0)),
                (format!("adam.v.{name}"), Some(1)),
            ] {
                let x = get(&what)?;
                if x.dims() != var.as_tensor().dims() || x.dtype() != DType::F32 {
                    bail!(
                        "checkpoint {}: `{what}` is {:?} {:?}, expected {:?} f32",
                        path.display(),
                        x.dims(),
                        x.dtype(),
                        var.as_tensor().dims()
                    );
                }
                match dst {
                    None => var.set(x)?,
                    Some(0) => self.adam_m[i] = x.clone(),
                    Some(_) => self.adam_v[i] = x.clone(),
                }
            }
        }
        let state = get("trainer.state")?.to_vec1::<f64>()?;
        if state.len() != 2 {
            bail!(
                "checkpoint {}: `trainer.state` must hold 2 values",
                path.display()
            );
        }
        self.update = state[0] as usize;
        self.best_val = state[1];
        Ok(())
    }
}
