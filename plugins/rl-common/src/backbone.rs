//! What the estimator backbones (cnn, gcn) share: Glorot initialisation, the optimiser choice,
//! one gradient step from the host's d loss / d logits, and checkpoints. Each backbone plugin
//! only writes its network.
use plugin_api::{Backbone, BackbonePlugin, BackboneSpec, EnvSpec, Manifest, PluginError, Stat, UpdateReport};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use tch::{Device, Kind, Tensor};

use crate::checkpoint;
use crate::nn::Params;
use crate::optim::{AdamTf1, RmsPropTf1};

/// A network from a batch of states `[B, nodes, features]` to logits `[B, K]`.
pub trait Network: Send + 'static {
    fn forward(&self, x: &Tensor) -> Tensor;
}

/// A backbone plugin's network: how it is described and built. `export_backbone!` on
/// `TrainedBackbone<N>` then exports it.
pub trait NetworkPlugin: Network + Sized {
    fn manifest() -> Manifest;
    fn build(
        spec: &EnvSpec,
        input: &BackboneSpec,
        config: &str,
        seed: u64,
    ) -> Result<TrainedBackbone<Self>, PluginError>;
}

impl<N: NetworkPlugin> Backbone for TrainedBackbone<N> {
    fn forward(&mut self, states: &[f32], batch: usize) -> Result<Vec<f32>, PluginError> {
        TrainedBackbone::forward(self, states, batch)
    }
    fn apply_gradient(&mut self, states: &[f32], batch: usize, grad: &[f32]) -> Result<UpdateReport, PluginError> {
        TrainedBackbone::apply_gradient(self, states, batch, grad)
    }
    fn save(&self) -> Result<Vec<u8>, PluginError> {
        TrainedBackbone::save(self)
    }
    fn load(&mut self, bytes: &[u8]) -> Result<(), PluginError> {
        TrainedBackbone::load(self, bytes)
    }
}

impl<N: NetworkPlugin> BackbonePlugin for TrainedBackbone<N> {
    fn manifest() -> Manifest {
        N::manifest()
    }
    fn create(spec: &EnvSpec, input: &BackboneSpec, config: &str, seed: u64) -> Result<Self, PluginError> {
        N::build(spec, input, config, seed)
    }
}

/// Which optimiser steps the backbone.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum OptimizerChoice {
    Adam,
    /// TF1 RMSProp, as the authors' estimator code (algorithms.md §3.5).
    RmspropTf1,
}

/// The optimiser settings every backbone config carries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OptimSettings {
    pub optimizer: OptimizerChoice,
    pub lr: f64,
    pub epsilon: f64,
    pub rmsp_alpha: f64,
    pub max_grad_norm: f64,
}

impl OptimSettings {
    pub fn check(&self) -> Result<(), PluginError> {
        let bad = |what: &str| Err(PluginError::config(what.to_string()));
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad(&format!("lr must be positive, got {}", self.lr));
        }
        let (eps_ok, clip_ok) = (
            self.epsilon > 0.0 && self.epsilon.is_finite(),
            self.max_grad_norm > 0.0 && self.max_grad_norm.is_finite(),
        );
        if !eps_ok {
            return bad(&format!("epsilon must be positive, got {}", self.epsilon));
        }
        if !(0.0..1.0).contains(&self.rmsp_alpha) {
            return bad(&format!("rmsp_alpha must be in [0, 1), got {}", self.rmsp_alpha));
        }
        if !clip_ok {
            return bad(&format!("max_grad_norm must be positive, got {}", self.max_grad_norm));
        }
        Ok(())
    }
}

enum Optimizer {
    Adam(AdamTf1),
    RmsProp(RmsPropTf1),
}

/// Glorot-uniform values for a weight of `shape` with the given fans (TF1 `tf.layers` default).
pub fn glorot(shape: &[i64], fan_in: i64, fan_out: i64, rng: &mut ChaCha8Rng, device: Device) -> Tensor {
    let limit = (6.0 / (fan_in + fan_out) as f64).sqrt();
    let n: i64 = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| ((rng.random::<f64>() * 2.0 - 1.0) * limit) as f32).collect();
    Tensor::from_slice(&v).reshape(shape).to_device(device)
}

/// A backbone network with its parameters and optimiser.
pub struct TrainedBackbone<N: Network> {
    pub net: N,
    pub params: Params,
    opt: Optimizer,
    settings: OptimSettings,
    name: &'static str,
    nodes: i64,
    features: i64,
    outputs: i64,
    device: Device,
    updates: u64,
}

impl<N: Network> TrainedBackbone<N> {
    pub fn new(
        name: &'static str,
        spec: &EnvSpec,
        input: &BackboneSpec,
        net: N,
        params: Params,
        settings: OptimSettings,
        device: Device,
    ) -> Self {
        let opt = match settings.optimizer {
            OptimizerChoice::Adam => Optimizer::Adam(AdamTf1::new(&params.tensors, settings.lr, settings.epsilon)),
            OptimizerChoice::RmspropTf1 => {
                Optimizer::RmsProp(RmsPropTf1::new(&params.tensors, settings.lr, settings.rmsp_alpha, settings.epsilon))
            }
        };
        TrainedBackbone {
            net,
            params,
            opt,
            settings,
            name,
            nodes: spec.agents.len() as i64,
            features: i64::from(input.features_per_node),
            outputs: i64::from(input.outputs),
            device,
            updates: 0,
        }
    }

    fn input(&self, states: &[f32], batch: usize) -> Result<Tensor, PluginError> {
        let expect = batch as i64 * self.nodes * self.features;
        if states.len() as i64 != expect || batch == 0 {
            return Err(PluginError::incompatible(format!(
                "a batch of {batch} states needs {expect} numbers ({} nodes x {} features each), got {}",
                self.nodes,
                self.features,
                states.len()
            )));
        }
        Ok(Tensor::from_slice(states).reshape([batch as i64, self.nodes, self.features]).to_device(self.device))
    }

    pub fn forward(&mut self, states: &[f32], batch: usize) -> Result<Vec<f32>, PluginError> {
        let x = self.input(states, batch)?;
        let logits = tch::no_grad(|| self.net.forward(&x)).to_device(Device::Cpu).to_kind(Kind::Float);
        Vec::<f32>::try_from(logits.flatten(0, -1)).map_err(|e| PluginError::other(format!("reading logits: {e}")))
    }

    pub fn apply_gradient(&mut self, states: &[f32], batch: usize, grad: &[f32]) -> Result<UpdateReport, PluginError> {
        let x = self.input(states, batch)?;
        if grad.len() as i64 != batch as i64 * self.outputs {
            return Err(PluginError::incompatible(format!(
                "the gradient of a batch of {batch} needs {} numbers, got {}",
                batch as i64 * self.outputs,
                grad.len()
            )));
        }
        let g = Tensor::from_slice(grad).reshape([batch as i64, self.outputs]).to_device(self.device);
        let logits = self.net.forward(&x);
        // d/dθ Σ(logits · g) = Σ g · d logits/dθ: the chain rule with the host's gradient.
        let surrogate = (logits * g).sum(Kind::Float);
        let mut grads = Tensor::run_backward(&[surrogate], &self.params.tensors, false, false);
        let norm = clip_global_norm(&mut grads, self.settings.max_grad_norm);
        match &mut self.opt {
            Optimizer::Adam(o) => o.step(&self.params.tensors, &grads),
            Optimizer::RmsProp(o) => o.step(&self.params.tensors, &grads),
        }
        self.updates += 1;
        Ok(UpdateReport { updated: true, stats: vec![Stat { name: "grad_norm".into(), value: norm }].into() })
    }

    fn meta(&self) -> serde_json::Value {
        serde_json::json!({
            "plugin": self.name,
            "nodes": self.nodes,
            "features": self.features,
            "outputs": self.outputs,
            "optimizer": format!("{:?}", self.settings.optimizer),
        })
    }

    pub fn save(&self) -> Result<Vec<u8>, PluginError> {
        let mut tensors = self.params.named();
        match &self.opt {
            Optimizer::Adam(o) => tensors.extend(o.state("opt")),
            Optimizer::RmsProp(o) => tensors.extend(o.state("opt")),
        }
        tensors.push(("updates".into(), Tensor::from_slice(&[self.updates as i64])));
        checkpoint::to_bytes(&self.meta(), &tensors)
    }

    pub fn load(&mut self, bytes: &[u8]) -> Result<(), PluginError> {
        let (meta, named) = checkpoint::from_bytes(bytes)?;
        let want = self.meta();
        for key in ["plugin", "nodes", "features", "outputs", "optimizer"] {
            checkpoint::expect_meta(&meta, key, &want[key])?;
        }
        let named: Vec<(String, Tensor)> = named.into_iter().map(|(n, t)| (n, t.to_device(self.device))).collect();
        self.params.load(&named).map_err(PluginError::checkpoint)?;
        match &mut self.opt {
            Optimizer::Adam(o) => o.load_state("opt", &named),
            Optimizer::RmsProp(o) => o.load_state("opt", &named),
        }
        .map_err(PluginError::checkpoint)?;
        self.updates = checkpoint::tensor(&named, "updates")?.int64_value(&[0]) as u64;
        Ok(())
    }
}

/// Scales all gradients so their joint L2 norm is at most `max_norm`; returns the norm before.
pub fn clip_global_norm(grads: &mut [Tensor], max_norm: f64) -> f64 {
    tch::no_grad(|| {
        let sq: f64 =
            grads.iter().filter(|g| g.defined()).map(|g| g.square().sum(Kind::Double).double_value(&[])).sum();
        let norm = sq.sqrt();
        if norm > max_norm {
            for g in grads.iter_mut().filter(|g| g.defined()) {
                let _ = g.g_mul_scalar_(max_norm / norm);
            }
        }
        norm
    })
}

/// The row-major grid cell of every node, or why the network is not a grid.
pub fn grid_cells(spec: &EnvSpec) -> Result<(i64, i64, Vec<i64>), PluginError> {
    let plugin_api::Layout::Grid { rows, cols } = spec.layout else {
        return Err(PluginError::incompatible(format!(
            "network `{}` is not a grid; the cnn backbone needs one (use gcn)",
            spec.network
        )));
    };
    let mut cells = Vec::with_capacity(spec.agents.len());
    let mut seen = vec![false; (rows * cols) as usize];
    for a in spec.agents.iter() {
        let pos = a
            .grid_pos
            .into_option()
            .ok_or_else(|| PluginError::incompatible(format!("agent {} has no grid position", a.id)))?;
        if pos.row >= rows || pos.col >= cols {
            return Err(PluginError::incompatible(format!("agent {} lies outside the {rows}x{cols} grid", a.id)));
        }
        let c = (pos.row * cols + pos.col) as usize;
        if seen[c] {
            return Err(PluginError::incompatible(format!("two agents share grid cell ({}, {})", pos.row, pos.col)));
        }
        seen[c] = true;
        cells.push(c as i64);
    }
    Ok((i64::from(rows), i64::from(cols), cells))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn global_norm_clipping_by_hand() {
        // Norm of (3, 4) and (12) is 13; clipped to 6.5 every entry halves.
        let mut g = vec![Tensor::from_slice(&[3.0f32, 4.0]), Tensor::from_slice(&[12.0f32])];
        let n = clip_global_norm(&mut g, 6.5);
        assert!((n - 13.0).abs() < 1e-6);
        assert_eq!(Vec::<f32>::try_from(&g[0]).unwrap(), [1.5, 2.0]);
        assert_eq!(Vec::<f32>::try_from(&g[1]).unwrap(), [6.0]);
        let n = clip_global_norm(&mut g, 100.0);
        assert!((n - 6.5).abs() < 1e-6);
        assert_eq!(Vec::<f32>::try_from(&g[1]).unwrap(), [6.0]);
    }

    #[test]
    fn glorot_stays_in_its_limit() {
        let mut rng = crate::nn::init_rng(1);
        let w = glorot(&[64, 32], 32, 64, &mut rng, Device::Cpu);
        let limit = (6.0f64 / 96.0).sqrt();
        let max = w.abs().max().double_value(&[]);
        assert!(max <= limit && max > 0.9 * limit, "{max} vs {limit}");
    }
}
