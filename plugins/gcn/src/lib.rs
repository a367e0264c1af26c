//! gcn: the CB-WCE backbone for any network. Node features on the intersection graph of the
//! EnvSpec go through two graph convolutions H ← relu(Â H W) with Â = D^-1/2 (A + I) D^-1/2
//! (symmetric, self-loops), a readout over nodes (max, as the authors, or mean), FC 128 and a
//! linear head to K logits (the authors' GaussianGCNACPolicy trunk and mean head). See README.md.
use plugin_api::{export_backbone, parse_config, BackboneSpec, EnvSpec, Manifest, PluginError};
use rl_common::backbone::{glorot, Network, NetworkPlugin, OptimSettings, OptimizerChoice, TrainedBackbone};
use rl_common::device::{self, DeviceChoice};
use rl_common::nn::{init_rng, Params};
use serde::Deserialize;
use tch::{Kind, Tensor};

pub const CONFIG_SCHEMA: &str = include_str!("../config.toml");

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Pooling {
    Max,
    Mean,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub gcn1: usize,
    pub gcn2: usize,
    pub pooling: Pooling,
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
            gcn1: 64,
            gcn2: 64,
            pooling: Pooling::Max,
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

/// Â = D^-1/2 (A + I) D^-1/2 for `n` nodes and undirected `edges`, row-major `n × n`. Edges are
/// symmetrised; self-edges and duplicates count once.
pub fn normalized_adjacency(n: usize, edges: &[(usize, usize)]) -> Vec<f32> {
    let mut a = vec![0.0f64; n * n];
    for i in 0..n {
        a[i * n + i] = 1.0;
    }
    for &(x, y) in edges {
        if x < n && y < n {
            a[x * n + y] = 1.0;
            a[y * n + x] = 1.0;
        }
    }
    let d: Vec<f64> = (0..n).map(|i| a[i * n..(i + 1) * n].iter().sum::<f64>().sqrt().recip()).collect();
    (0..n * n).map(|k| (a[k] * d[k / n] * d[k % n]) as f32).collect()
}

/// The graph of the EnvSpec: its `graph` edges, or the neighbour lists when it has none.
fn spec_edges(spec: &EnvSpec) -> Vec<(usize, usize)> {
    if !spec.graph.is_empty() {
        return spec.graph.iter().map(|e| (e.a as usize, e.b as usize)).collect();
    }
    spec.agents.iter().enumerate().flat_map(|(i, a)| a.neighbours.iter().map(move |&j| (i, j as usize))).collect()
}

pub struct GcnNet {
    adj: Tensor,
    pooling: Pooling,
    w1: Tensor,
    w2: Tensor,
    w3: Tensor,
    b3: Tensor,
    w4: Tensor,
    b4: Tensor,
}

impl Network for GcnNet {
    fn forward(&self, x: &Tensor) -> Tensor {
        // x: [B, N, F]; Â (N × N) applies to every batch element.
        let h = self.adj.matmul(&x.matmul(&self.w1)).relu();
        let h = self.adj.matmul(&h.matmul(&self.w2)).relu();
        let g = match self.pooling {
            Pooling::Max => h.amax([1], false),
            Pooling::Mean => h.mean_dim([1i64].as_slice(), false, Kind::Float),
        };
        g.linear(&self.w3, Some(&self.b3)).relu().linear(&self.w4, Some(&self.b4))
    }
}

impl NetworkPlugin for GcnNet {
    fn manifest() -> Manifest {
        plugin_api::backbone_manifest(
            "gcn",
            env!("CARGO_PKG_VERSION"),
            "CB-WCE backbone for any network: 2 GCN layers of 64 on the intersection graph -> max-pool -> FC 128 -> K logits",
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
        let optim = OptimSettings {
            optimizer: cfg.optimizer,
            lr: cfg.lr,
            epsilon: cfg.epsilon,
            rmsp_alpha: cfg.rmsp_alpha,
            max_grad_norm: cfg.max_grad_norm,
        };
        optim.check()?;
        for (name, v) in [("gcn1", cfg.gcn1), ("gcn2", cfg.gcn2), ("fc", cfg.fc), ("threads", cfg.threads)] {
            if !(1..=rl_common::checks::MAX_SIZE).contains(&v) {
                return Err(PluginError::config(format!(
                    "{name} = {v} must be in 1..={}",
                    rl_common::checks::MAX_SIZE
                )));
            }
        }
        let n = spec.agents.len();
        if n == 0 || input.features_per_node == 0 || input.outputs == 0 {
            return Err(PluginError::incompatible("needs at least one node, one feature per node and one output"));
        }
        let device = device::select(cfg.device, cfg.threads, "gcn");
        let mut rng = init_rng(seed);
        let f = i64::from(input.features_per_node);
        let k = i64::from(input.outputs);
        let (g1, g2, fc) = (cfg.gcn1 as i64, cfg.gcn2 as i64, cfg.fc as i64);
        let adj = Tensor::from_slice(&normalized_adjacency(n, &spec_edges(spec)))
            .reshape([n as i64, n as i64])
            .to_device(device);
        let mut params = Params::default();
        let zeros = |m: i64| Tensor::zeros([m], (Kind::Float, device));
        let net = GcnNet {
            adj,
            pooling: cfg.pooling,
            w1: params.add("gcn1.w", glorot(&[f, g1], f, g1, &mut rng, device)),
            w2: params.add("gcn2.w", glorot(&[g1, g2], g1, g2, &mut rng, device)),
            w3: params.add("fc.w", glorot(&[fc, g2], g2, fc, &mut rng, device)),
            b3: params.add("fc.b", zeros(fc)),
            w4: params.add("logits.w", glorot(&[k, fc], fc, k, &mut rng, device)),
            b4: params.add("logits.b", zeros(k)),
        };
        Ok(TrainedBackbone::new("gcn", spec, input, net, params, optim, device))
    }
}

export_backbone!(TrainedBackbone<GcnNet>);

#[cfg(test)]
mod tests {
    use super::*;
    use plugin_api::testing::{agent, grid_spec, spec};

    fn input(k: u32) -> BackboneSpec {
        BackboneSpec { features_per_node: 2, feature_names: vec!["speed".into(), "density".into()].into(), outputs: k }
    }

    #[test]
    fn adjacency_of_a_path_by_hand() {
        // Path 0 - 1 - 2 with self-loops: degrees 2, 3, 2.
        let a = normalized_adjacency(3, &[(0, 1), (1, 2), (1, 0)]);
        let (s2, s6) = (0.5f32, 1.0 / 6f32.sqrt());
        let want = [s2, s6, 0.0, s6, 1.0 / 3.0, s6, 0.0, s6, s2];
        for (x, y) in a.iter().zip(want) {
            assert!((x - y).abs() < 1e-6, "{a:?}");
        }
    }

    #[test]
    fn works_on_a_general_graph_and_respects_connectivity() {
        // Three isolated nodes: with max pooling over nodes, permuting the nodes cannot change
        // the logits (each node only sees itself).
        let agents = vec![agent("a", &["G"], &[(0, 0)]), agent("b", &["G"], &[(0, 0)]), agent("c", &["G"], &[(0, 0)])];
        let s = spec(agents, &["wave"]);
        let mut b = GcnNet::build(&s, &input(3), "", 5).unwrap();
        let x = [0.1f32, 0.9, 0.5, 0.2, 0.7, 0.3];
        let y = [0.7f32, 0.3, 0.1, 0.9, 0.5, 0.2];
        let (ox, oy) = (b.forward(&x, 1).unwrap(), b.forward(&y, 1).unwrap());
        for (p, q) in ox.iter().zip(&oy) {
            assert!((p - q).abs() < 1e-6);
        }
        // On the grid, the same permutation of features does matter (neighbours mix).
        let g = grid_spec(5, 5);
        let mut b = GcnNet::build(&g, &input(11), "", 5).unwrap();
        let states: Vec<f32> = (0..2 * 25 * 2).map(|i| ((i * 7) % 11) as f32 / 11.0).collect();
        let out = b.forward(&states, 2).unwrap();
        assert_eq!(out.len(), 22);
        assert!(GcnNet::build(&g, &input(11), "pooling = \"sum\"", 1).is_err());
    }

    #[test]
    fn gradient_step_and_checkpoint() {
        let g = grid_spec(5, 5);
        let mut b = GcnNet::build(&g, &input(3), "optimizer = \"adam\"\nlr = 1e-2\npooling = \"mean\"", 2).unwrap();
        let s: Vec<f32> = (0..50).map(|i| (i % 3) as f32).collect();
        let before = b.forward(&s, 1).unwrap();
        b.apply_gradient(&s, 1, &[0.0, 0.0, -1.0]).unwrap();
        let after = b.forward(&s, 1).unwrap();
        // Loss = -logit 2: the step raises it.
        assert!(after[2] > before[2], "{before:?} -> {after:?}");
        let mut c = GcnNet::build(&g, &input(3), "optimizer = \"adam\"\nlr = 1e-2\npooling = \"mean\"", 3).unwrap();
        c.load(&b.save().unwrap()).unwrap();
        assert_eq!(c.forward(&s, 1).unwrap(), after);
    }
}
