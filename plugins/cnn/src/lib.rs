//! cnn: the CB-WCE backbone of grid networks. The window observation becomes an image with one
//! channel per node feature (the paper: average speed and density, 2×5×5 on the 5x5 grid), then
//! conv 32 (3×3, same) → conv 64 (3×3, valid) → FC 128 → K logits, ReLU between, Glorot-uniform
//! weights and zero biases (the authors' GaussianCNNACPolicy trunk and mean head). See README.md.
use plugin_api::{export_backbone, parse_config, BackboneSpec, EnvSpec, Manifest, PluginError};
use rl_common::backbone::{
    glorot, grid_cells, Network, NetworkPlugin, OptimSettings, OptimizerChoice, TrainedBackbone,
};
use rl_common::device::{self, DeviceChoice};
use rl_common::nn::{init_rng, Params};
use serde::Deserialize;
use tch::Tensor;

pub const CONFIG_SCHEMA: &str = include_str!("../config.toml");

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub conv1: usize,
    pub conv2: usize,
    pub fc: usize,
    pub optimizer: OptimizerChoice,
    pub lr: f64,
    pub rmsp_alpha: f64,
    pub epsilon: f64,
    pub max_grad_norm: f64,
    pub device: DeviceChoice,
    pub threads: usize,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            conv1: 32,
            conv2: 64,
            fc: 128,
            optimizer: OptimizerChoice::RmspropTf1,
            lr: 5e-4,
            rmsp_alpha: 0.99,
            epsilon: 1e-5,
            max_grad_norm: 40.0,
            device: DeviceChoice::Cpu,
            threads: 1,
        }
    }
}

impl Config {
    fn optim(&self) -> OptimSettings {
        OptimSettings {
            optimizer: self.optimizer,
            lr: self.lr,
            epsilon: self.epsilon,
            rmsp_alpha: self.rmsp_alpha,
            max_grad_norm: self.max_grad_norm,
        }
    }
}

pub struct CnnNet {
    /// Grid cell (row-major) of each node.
    cells: Tensor,
    rows: i64,
    cols: i64,
    w1: Tensor,
    b1: Tensor,
    w2: Tensor,
    b2: Tensor,
    w3: Tensor,
    b3: Tensor,
    w4: Tensor,
    b4: Tensor,
}

impl Network for CnnNet {
    fn forward(&self, x: &Tensor) -> Tensor {
        let (b, _, f) = x.size3().unwrap_or((1, 1, 1));
        // Scatter the nodes into their cells (empty cells stay 0), channels first.
        let img = Tensor::zeros([b, self.rows * self.cols, f], (x.kind(), x.device())).index_copy(1, &self.cells, x);
        let img = img.permute([0, 2, 1]).reshape([b, f, self.rows, self.cols]);
        let h = img.conv2d(&self.w1, Some(&self.b1), [1, 1], [1, 1], [1, 1], 1).relu();
        let h = h.conv2d(&self.w2, Some(&self.b2), [1, 1], [0, 0], [1, 1], 1).relu();
        let h = h.flatten(1, -1).linear(&self.w3, Some(&self.b3)).relu();
        h.linear(&self.w4, Some(&self.b4))
    }
}

impl NetworkPlugin for CnnNet {
    fn manifest() -> Manifest {
        plugin_api::backbone_manifest(
            "cnn",
            env!("CARGO_PKG_VERSION"),
            "CB-WCE backbone for grid networks: conv 32 (same) -> conv 64 (valid) -> FC 128 -> K logits",
            CONFIG_SCHEMA,
        )
    }

    fn build(
        spec: &EnvSpec,
        input: &BackboneSpec,
        config: &str,
        seed: u64,
    ) -> Result<TrainedBackbone<Self>, PluginError> {
        let cfg: Config = parse_config(config)?;
        cfg.optim().check()?;
        for (name, v) in [("conv1", cfg.conv1), ("conv2", cfg.conv2), ("fc", cfg.fc), ("threads", cfg.threads)] {
            if !(1..=rl_common::checks::MAX_SIZE).contains(&v) {
                return Err(PluginError::config(format!(
                    "{name} = {v} must be in 1..={}",
                    rl_common::checks::MAX_SIZE
                )));
            }
        }
        let (rows, cols, cells) = grid_cells(spec)?;
        if rows < 3 || cols < 3 {
            return Err(PluginError::incompatible(format!(
                "a {rows}x{cols} grid is too small for the valid 3x3 convolution (needs 3x3)"
            )));
        }
        if input.features_per_node == 0 || input.outputs == 0 {
            return Err(PluginError::incompatible("needs at least one feature per node and one output"));
        }
        let device = device::select(cfg.device, cfg.threads, "cnn");
        let mut rng = init_rng(seed);
        let f = i64::from(input.features_per_node);
        let k = i64::from(input.outputs);
        let (c1, c2, fc) = (cfg.conv1 as i64, cfg.conv2 as i64, cfg.fc as i64);
        let flat = c2 * (rows - 2) * (cols - 2);
        let mut params = Params::default();
        let zeros = |n: i64| Tensor::zeros([n], (tch::Kind::Float, device));
        let net = CnnNet {
            cells: Tensor::from_slice(&cells).to_device(device),
            rows,
            cols,
            w1: params.add("conv1.w", glorot(&[c1, f, 3, 3], f * 9, c1 * 9, &mut rng, device)),
            b1: params.add("conv1.b", zeros(c1)),
            w2: params.add("conv2.w", glorot(&[c2, c1, 3, 3], c1 * 9, c2 * 9, &mut rng, device)),
            b2: params.add("conv2.b", zeros(c2)),
            w3: params.add("fc.w", glorot(&[fc, flat], flat, fc, &mut rng, device)),
            b3: params.add("fc.b", zeros(fc)),
            w4: params.add("logits.w", glorot(&[k, fc], fc, k, &mut rng, device)),
            b4: params.add("logits.b", zeros(k)),
        };
        Ok(TrainedBackbone::new("cnn", spec, input, net, params, cfg.optim(), device))
    }
}

export_backbone!(TrainedBackbone<CnnNet>);

#[cfg(test)]
mod tests {
    use super::*;
    use plugin_api::testing::grid_spec;

    fn input(k: u32) -> BackboneSpec {
        BackboneSpec { features_per_node: 2, feature_names: vec!["speed".into(), "density".into()].into(), outputs: k }
    }

    #[test]
    fn shapes_and_placement() {
        let spec = grid_spec(5, 5);
        let mut b = CnnNet::build(&spec, &input(11), "", 1).unwrap();
        let states: Vec<f32> = (0..3 * 25 * 2).map(|i| (i % 7) as f32 / 7.0).collect();
        let out = b.forward(&states, 3).unwrap();
        assert_eq!(out.len(), 33);
        // The image really is laid out by grid position: moving one node's features to another
        // node changes the logits.
        let mut moved = states.clone();
        moved.swap(0, 2);
        assert_ne!(b.forward(&moved, 3).unwrap()[..11], out[..11]);
        assert!(b.forward(&states[..10], 1).is_err());
        assert!(CnnNet::build(&grid_spec(2, 5), &input(11), "", 1).is_err());
        assert!(CnnNet::build(&spec, &input(11), "conv1 = 0", 1).is_err());
        assert!(CnnNet::build(&spec, &input(11), "kernel = 5", 1).is_err());
    }

    #[test]
    fn a_gradient_step_lowers_the_loss_and_save_load_round_trips() {
        let spec = grid_spec(5, 5);
        let mut b = CnnNet::build(&spec, &input(4), "optimizer = \"adam\"\nlr = 1e-2", 3).unwrap();
        let s: Vec<f32> = (0..25 * 2).map(|i| (i % 5) as f32 / 5.0).collect();
        // Loss = logit 0: its gradient is (1, 0, 0, 0); a step must lower logit 0.
        let before = b.forward(&s, 1).unwrap();
        b.apply_gradient(&s, 1, &[1.0, 0.0, 0.0, 0.0]).unwrap();
        let after = b.forward(&s, 1).unwrap();
        assert!(after[0] < before[0], "{before:?} -> {after:?}");
        let bytes = b.save().unwrap();
        let mut c = CnnNet::build(&spec, &input(4), "optimizer = \"adam\"\nlr = 1e-2", 99).unwrap();
        assert_ne!(c.forward(&s, 1).unwrap(), after);
        c.load(&bytes).unwrap();
        assert_eq!(c.forward(&s, 1).unwrap(), after);
        // Optimiser state came along: the next step is the same in both.
        b.apply_gradient(&s, 1, &[0.0, 1.0, 0.0, 0.0]).unwrap();
        c.apply_gradient(&s, 1, &[0.0, 1.0, 0.0, 0.0]).unwrap();
        assert_eq!(b.forward(&s, 1).unwrap(), c.forward(&s, 1).unwrap());
        // Another output count is refused.
        let mut d = CnnNet::build(&spec, &input(5), "optimizer = \"adam\"", 1).unwrap();
        assert!(d.load(&bytes).unwrap_err().message.contains("outputs"));
    }
}
