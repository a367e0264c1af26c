//! PPO: proximal policy optimisation with the clipped surrogate (Schulman et al. 2017), one per
//! intersection, on IA2C's networks (algorithms.md §2.4). See README.md for the configuration.
//!
//! Once per 600 s window, on the window's rollout:
//! ```text
//! R_t, A_t   n-step returns and A = R − V (or GAE(λ) with `gae_lambda`), A normalised per agent
//! ratio_t    = π(a_t|s_t) / π_old(a_t|s_t)          (π_old recorded when acting)
//! policy     = −mean_t min(ratio_t A_t, clip(ratio_t, 1 ± ε) A_t)
//! value      = ½ · value_coef · mean_t (R_t − V(s_t))²
//! entropy    = −entropy_coef · mean_t H(π(·|s_t))
//! ```
//! `epochs` passes of TF1 Adam, each unrolling the LSTMs from the rollout's starting state (the
//! authors' code started epochs 2–4 from the end-of-rollout state, bug B3). With `minibatches` > 1
//! each pass goes over contiguous chunks of the rollout in a shuffled order, each chunk unrolled
//! from the LSTM state recorded before its first step.
use plugin_api::{config, parse_config, EnvSpec, Manifest, PluginError, PluginKind, Stat, UpdateReport};
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rl_common::actor_critic::{agent_time, agent_time_actions, ActorCritic, Rollout, StepInputs};
use rl_common::agent::{ActorCriticAgent, AgentSettings, EvalPolicy, Learner, RewardMode, Shaping};
use rl_common::checks::{check_common, check_loss_weights, CommonSettings};
use rl_common::device::{self, DeviceChoice};
use rl_common::nn::{LstmState, NetSizes};
use rl_common::optim::{clip_grad_norm_per_agent, AdamTf1};
use rl_common::returns::{gae, n_step_returns, normalize};
use serde::Deserialize;
use tch::{Kind, Tensor};

pub const CONFIG_SCHEMA: &str = include_str!("../config.toml");

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub gamma: f32,
    pub lr: f64,
    pub adam_epsilon: f64,
    pub clip_ratio: f64,
    pub epochs: usize,
    pub minibatches: usize,
    pub adv_norm: bool,
    pub gae_lambda: Option<f32>,
    pub value_coef: f64,
    pub entropy_coef: f64,
    pub max_grad_norm: f64,
    pub reward: RewardMode,
    pub reward_norm: f32,
    pub reward_clip: f32,
    pub fc_wave: usize,
    pub fc_wait: usize,
    pub lstm: usize,
    pub eval_policy: EvalPolicy,
    pub device: DeviceChoice,
    pub threads: usize,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            gamma: 0.99,
            lr: 3e-4,
            adam_epsilon: 1e-5,
            clip_ratio: 0.2,
            epochs: 4,
            minibatches: 1,
            adv_norm: true,
            gae_lambda: None,
            value_coef: 0.5,
            entropy_coef: 0.01,
            max_grad_norm: 40.0,
            reward: RewardMode::Local,
            reward_norm: 3000.0,
            reward_clip: 2.0,
            fc_wave: 128,
            fc_wait: 32,
            lstm: 64,
            eval_policy: EvalPolicy::Sample,
            device: DeviceChoice::Cpu,
            threads: 1,
        }
    }
}

impl Config {
    pub fn check(&self) -> Result<(), PluginError> {
        check_common(&CommonSettings {
            gamma: self.gamma,
            lr: self.lr,
            max_grad_norm: self.max_grad_norm,
            reward_norm: self.reward_norm,
            reward_clip: self.reward_clip,
            threads: self.threads,
            layers: &[
                ("fc_wave", self.fc_wave),
                ("fc_wait", self.fc_wait),
                ("lstm", self.lstm),
                ("epochs", self.epochs),
                ("minibatches", self.minibatches),
            ],
        })?;
        check_loss_weights(self.value_coef, self.entropy_coef)?;
        rl_common::checks::check_positive("adam_epsilon", self.adam_epsilon)?;
        config::check(self.clip_ratio > 0.0 && self.clip_ratio < 1.0, || {
            format!("clip_ratio = {} must be in (0, 1)", self.clip_ratio)
        })?;
        config::check(self.clip_ratio.is_finite(), || "clip_ratio must be finite".into())?;
        match self.gae_lambda {
            Some(l) => config::check((0.0..=1.0).contains(&l), || format!("gae_lambda = {l} must be in [0, 1]")),
            None => Ok(()),
        }
    }
}

pub struct PpoLearner {
    cfg: Config,
    opt: AdamTf1,
}

/// Returns and advantages `[A][T]` of a rollout: n-step (A = R − V) or GAE(λ).
pub fn targets(
    rollout: &Rollout,
    bootstrap: &[f32],
    gamma: f32,
    lambda: Option<f32>,
) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
    let (mut rets, mut advs) = (Vec::new(), Vec::new());
    for (a, &boot) in bootstrap.iter().enumerate() {
        let (r, v) = (rollout.agent_rewards(a), rollout.agent_values(a));
        match lambda {
            Some(l) => {
                let (adv, ret) = gae(&r, &v, &rollout.dones, boot, gamma, l);
                advs.push(adv);
                rets.push(ret);
            }
            None => {
                let ret = n_step_returns(&r, &rollout.dones, boot, gamma);
                advs.push(ret.iter().zip(&v).map(|(x, y)| x - y).collect());
                rets.push(ret);
            }
        }
    }
    (rets, advs)
}

/// Per-agent PPO loss terms `[A]` and diagnostics, from masked logits `[A, T, K]`, values, and
/// `[A, T]` actions, old log-probabilities, returns and advantages.
#[allow(clippy::too_many_arguments)]
pub fn ppo_terms(
    logits: &Tensor,
    values: &Tensor,
    actions: &Tensor,
    old_logp: &Tensor,
    returns: &Tensor,
    adv: &Tensor,
    clip_ratio: f64,
    value_coef: f64,
    entropy_coef: f64,
) -> (Tensor, Tensor, Tensor, Tensor, Tensor) {
    let probs = logits.softmax(2, Kind::Float);
    let log_pi = probs.clamp(1e-10, 1.0).log();
    let lp_a = log_pi.gather(2, &actions.unsqueeze(2), false).squeeze_dim(2);
    let ratio = (&lp_a - old_logp).exp();
    let clipped = ratio.clamp(1.0 - clip_ratio, 1.0 + clip_ratio);
    let surrogate = (&ratio * adv).minimum(&(&clipped * adv));
    let policy = -surrogate.mean_dim(1, false, Kind::Float);
    let value = (returns - values).square().mean_dim(1, false, Kind::Float) * (0.5 * value_coef);
    let entropy = -(&probs * &log_pi).sum_dim_intlist(2, false, Kind::Float);
    let bonus = -entropy.mean_dim(1, false, Kind::Float) * entropy_coef;
    let approx_kl = (old_logp - &lp_a).mean(Kind::Float).detach();
    let clip_frac = (ratio.detach() - 1.0).abs().gt(clip_ratio).to_kind(Kind::Float).mean(Kind::Float);
    (policy, value, bonus, approx_kl, clip_frac)
}

/// What the update needs of one rollout, computed once before the epochs.
struct Prepared<'r> {
    rollout: &'r Rollout,
    returns: Tensor,
    adv: Tensor,
    old_logp: Tensor,
    actions: Tensor,
}

impl PpoLearner {
    fn prepare<'r>(
        &self,
        model: &ActorCritic,
        rollout: &'r Rollout,
        bootstrap: &[f32],
    ) -> Result<Prepared<'r>, PluginError> {
        if rollout.start_pi.is_none() || rollout.start_v.is_none() {
            return Err(PluginError::other("rollout without its starting LSTM state"));
        }
        let c = &self.cfg;
        let device = model.device;
        let (rets, mut advs) = targets(rollout, bootstrap, c.gamma, c.gae_lambda);
        if c.adv_norm {
            advs.iter_mut().for_each(|a| normalize(a));
        }
        let to_tensor = |rows: &[Vec<f32>]| {
            let flat: Vec<f32> = rows.iter().flatten().copied().collect();
            Tensor::from_slice(&flat).reshape([rows.len() as i64, rollout.len() as i64]).to_device(device)
        };
        Ok(Prepared {
            rollout,
            returns: to_tensor(&rets),
            adv: to_tensor(&advs),
            old_logp: agent_time(&rollout.logp, device),
            actions: agent_time_actions(&rollout.actions, device),
        })
    }

    /// Gradients of the mean of the rollouts' losses on their chunk [a, b), and the diagnostics,
    /// in one pass: N rollouts (`--envs`) are unrolled side by side, so the loss's means over
    /// axis 1 run over all N·(b − a) steps, which is the mean of the N rollouts' losses.
    fn chunk_gradients(
        &self,
        model: &ActorCritic,
        prepared: &[Prepared],
        (a, b): (usize, usize),
    ) -> (Vec<Tensor>, [Tensor; 5]) {
        let c = &self.cfg;
        fn start(r: &Rollout, a: usize) -> (&LstmState, &LstmState) {
            match (a, &r.start_pi, &r.start_v) {
                (0, Some(sp), Some(sv)) => (sp, sv),
                _ => (&r.step_states[a].0, &r.step_states[a].1),
            }
        }
        let (logits, values, tape) = if let [p] = prepared {
            // One environment: the sequence alone (the paper's protocol, unchanged).
            let (sp, sv) = start(p.rollout, a);
            let xs: Vec<_> = p.rollout.inputs[a..b].iter().collect();
            model.unroll_taped(&xs, sp, sv)
        } else {
            let seqs: Vec<&[StepInputs]> = prepared.iter().map(|p| &p.rollout.inputs[a..b]).collect();
            let (sp, sv): (Vec<_>, Vec<_>) = prepared.iter().map(|p| start(p.rollout, a)).unzip();
            model.unroll_taped_batch(&seqs, &sp, &sv)
        };
        // The chunk of every rollout's [A, T] tensor, side by side.
        let sl = |whole: Vec<&Tensor>| {
            let parts: Vec<Tensor> = whole.iter().map(|t| t.narrow(1, a as i64, (b - a) as i64)).collect();
            Tensor::cat(&parts, 1)
        };
        let (policy, value, bonus, kl, cf) = ppo_terms(
            &logits,
            &values,
            &sl(prepared.iter().map(|p| &p.actions).collect()),
            &sl(prepared.iter().map(|p| &p.old_logp).collect()),
            &sl(prepared.iter().map(|p| &p.returns).collect()),
            &sl(prepared.iter().map(|p| &p.adv).collect()),
            c.clip_ratio,
            c.value_coef,
            c.entropy_coef,
        );
        let loss = (&policy + &value + &bonus).sum(Kind::Float);
        let grads = model.gradients(&loss, &tape);
        (grads, [policy.mean(Kind::Float), value.mean(Kind::Float), bonus.mean(Kind::Float), kl, cf])
    }

    /// `epochs` passes over the rollouts' chunks (the same chunks in every rollout, one shuffled
    /// order per pass); each step follows the mean gradient of the rollouts' losses on a chunk.
    fn optimise(
        &mut self,
        model: &mut ActorCritic,
        prepared: &[Prepared],
        rng: &mut ChaCha8Rng,
    ) -> Result<UpdateReport, PluginError> {
        let c = &self.cfg;
        let t = prepared[0].rollout.len();
        if prepared.iter().any(|p| p.rollout.len() != t) {
            return Err(PluginError::other("the rollouts of one update differ in length"));
        }
        // Contiguous chunks [start, end) of the rollout.
        let n_chunks = c.minibatches.min(t).max(1);
        let chunks: Vec<(usize, usize)> = (0..n_chunks).map(|k| (k * t / n_chunks, (k + 1) * t / n_chunks)).collect();
        if n_chunks > 1 && prepared.iter().any(|p| p.rollout.step_states.len() != t) {
            return Err(PluginError::other("minibatches need the LSTM state of every step"));
        }
        let mut last = Vec::new();
        for _ in 0..c.epochs {
            let mut order: Vec<usize> = (0..n_chunks).collect();
            if n_chunks > 1 {
                order.shuffle(rng);
            }
            for &k in &order {
                let (mut grads, terms) = self.chunk_gradients(model, prepared, chunks[k]);
                let norms = clip_grad_norm_per_agent(&mut grads, self.cfg.max_grad_norm);
                self.opt.step(&model.params.tensors, &grads);
                last = terms.iter().map(|t| t.double_value(&[])).collect();
                last.push(norms.mean(Kind::Float).double_value(&[]));
            }
        }
        let names = [
            "loss/policy",
            "loss/value",
            "loss/entropy_bonus",
            "train/approx_kl",
            "train/clip_frac",
            "train/grad_norm",
        ];
        Ok(UpdateReport {
            updated: true,
            stats: names
                .iter()
                .zip(&last)
                .map(|(n, v)| Stat { name: (*n).into(), value: *v })
                .collect::<Vec<_>>()
                .into(),
        })
    }
}

impl Learner for PpoLearner {
    fn update(
        &mut self,
        model: &mut ActorCritic,
        rollout: &Rollout,
        bootstrap: &[f32],
        rng: &mut ChaCha8Rng,
    ) -> Result<UpdateReport, PluginError> {
        let prepared = [self.prepare(model, rollout, bootstrap)?];
        self.optimise(model, &prepared, rng)
    }

    fn update_batch(
        &mut self,
        model: &mut ActorCritic,
        rollouts: &[Rollout],
        bootstraps: &[Vec<f32>],
        rng: &mut ChaCha8Rng,
    ) -> Result<UpdateReport, PluginError> {
        let prepared =
            rollouts.iter().zip(bootstraps).map(|(r, b)| self.prepare(model, r, b)).collect::<Result<Vec<_>, _>>()?;
        self.optimise(model, &prepared, rng)
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        self.opt.state("adam")
    }

    fn load_state(&mut self, named: &[(String, Tensor)]) -> Result<(), PluginError> {
        self.opt.load_state("adam", named).map_err(PluginError::checkpoint)
    }
}

pub fn manifest() -> Manifest {
    Manifest {
        name: "ppo".into(),
        kind: PluginKind::Controller,
        version: env!("CARGO_PKG_VERSION").into(),
        description: "PPO (clipped surrogate) with per-agent LSTM policy and value networks".into(),
        learns: true,
        needs: vec!["lane feature: wave".into(), "lane feature: wait (optional)".into()],
        config_schema: CONFIG_SCHEMA.into(),
        max_envs: rl_common::agent::MAX_ENVS,
    }
}

pub fn create(spec: &EnvSpec, text: &str, seed: u64) -> Result<ActorCriticAgent<PpoLearner>, PluginError> {
    let cfg: Config = parse_config(text)?;
    cfg.check()?;
    let device = device::select(cfg.device, cfg.threads, "ppo");
    let sizes = NetSizes { fc_wave: cfg.fc_wave, fc_fp: 0, fc_wait: cfg.fc_wait, lstm: cfg.lstm };
    let model = ActorCritic::new(spec, sizes, 1.0, false, seed, device)?;
    let opt = AdamTf1::new(&model.params.tensors, cfg.lr, cfg.adam_epsilon);
    let settings = AgentSettings {
        plugin: "ppo",
        shaping: match cfg.reward {
            RewardMode::Local => Shaping::Local,
            RewardMode::Global => Shaping::Global,
        },
        reward_norm: cfg.reward_norm,
        reward_clip: cfg.reward_clip,
        eval_policy: cfg.eval_policy,
        record_states: cfg.minibatches > 1,
        n_step: None,
    };
    Ok(ActorCriticAgent::new(settings, model, PpoLearner { cfg, opt }, spec, seed ^ 0x0990))
}

rl_common::export_actor_critic!(PpoPlugin, PpoLearner, manifest, create);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipped_surrogate_by_hand() {
        // One agent, T = 2, two actions, π uniform now; old π(a) was 0.25 at t0 and 0.8 at t1.
        // ratios 2.0 and 0.625; ε = 0.2 clips them to 1.2 and 0.8.
        // A = (1, −1): min(2·1, 1.2·1) = 1.2; min(0.625·−1, 0.8·−1) = −0.8; policy = −(1.2 − 0.8)/2 = −0.2.
        let logits = Tensor::zeros([1, 2, 2], (Kind::Float, tch::Device::Cpu));
        let values = Tensor::from_slice(&[0.0f32, 0.0]).reshape([1, 2]);
        let actions = Tensor::from_slice(&[0i64, 1]).reshape([1, 2]);
        let old = Tensor::from_slice(&[0.25f32.ln(), 0.8f32.ln()]).reshape([1, 2]);
        let ret = Tensor::from_slice(&[1.0f32, -1.0]).reshape([1, 2]);
        let adv = Tensor::from_slice(&[1.0f32, -1.0]).reshape([1, 2]);
        let (policy, value, bonus, _kl, clip_frac) =
            ppo_terms(&logits, &values, &actions, &old, &ret, &adv, 0.2, 0.5, 0.01);
        assert!((policy.double_value(&[0]) - -0.2).abs() < 1e-6);
        // value = 0.25 · mean(1, 1) = 0.25; entropy of uniform over 2 = ln 2.
        assert!((value.double_value(&[0]) - 0.25).abs() < 1e-6);
        assert!((bonus.double_value(&[0]) + 0.01 * 2f64.ln()).abs() < 1e-6);
        assert_eq!(clip_frac.double_value(&[]), 1.0);
    }
}
