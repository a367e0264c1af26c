//! The advantage actor-critic update of IA2C and MA2C (algorithms.md §2.2), once per rollout:
//!
//! ```text
//! R_t    = n-step return to the bootstrap value (no GAE), per agent
//! A_t    = R_t − V_t                          (V_t as recorded when acting)
//! policy = −mean_t log π(a_t | s_t) · A_t     (log of π clipped to [1e-10, 1])
//! value  = ½ · value_coef · mean_t (R_t − V(s_t))²
//! entropy= −entropy_coef · mean_t H(π(· | s_t))
//! ```
//! summed over agents (each agent's loss touches only its own parameters), gradients clipped to a
//! global norm per agent, then one TF1 RMSProp step. The LSTMs are unrolled over the rollout from
//! the state it started in.
use plugin_api::{PluginError, Stat, UpdateReport};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use tch::{Kind, Tensor};

use crate::actor_critic::{agent_time, agent_time_actions, ActorCritic, Rollout, StepInputs};
use crate::agent::Learner;
use crate::optim::{clip_grad_norm_per_agent, RmsPropTf1};
use crate::returns::n_step_returns;

/// The A2C hyperparameters (the authors' ia2c/ma2c configs).
#[derive(Debug, Clone, Deserialize, PartialEq)]
pub struct A2cParams {
    pub gamma: f32,
    pub lr: f64,
    pub rmsp_alpha: f64,
    pub rmsp_epsilon: f64,
    pub value_coef: f64,
    pub entropy_coef: f64,
    pub max_grad_norm: f64,
}

pub struct A2cLearner {
    pub p: A2cParams,
    opt: RmsPropTf1,
}

impl A2cParams {
    /// Checks the RMSProp and loss settings (the rest goes through `checks::check_common`).
    pub fn check(&self) -> Result<(), PluginError> {
        plugin_api::config::check(self.rmsp_alpha > 0.0 && self.rmsp_alpha < 1.0, || {
            format!("rmsp_alpha = {} must be in (0, 1)", self.rmsp_alpha)
        })?;
        plugin_api::config::check(self.rmsp_epsilon > 0.0 && self.rmsp_epsilon.is_finite(), || {
            format!("rmsp_epsilon = {} must be positive", self.rmsp_epsilon)
        })?;
        crate::checks::check_loss_weights(self.value_coef, self.entropy_coef)
    }
}

impl A2cLearner {
    pub fn new(p: A2cParams, model: &ActorCritic) -> Self {
        let opt = RmsPropTf1::new(&model.params.tensors, p.lr, p.rmsp_alpha, p.rmsp_epsilon);
        A2cLearner { p, opt }
    }
}

/// n-step returns of every agent, `[A, T]`.
pub fn returns_tensor(rollout: &Rollout, bootstrap: &[f32], gamma: f32, device: tch::Device) -> Tensor {
    let rows: Vec<Vec<f32>> = (0..bootstrap.len())
        .map(|a| n_step_returns(&rollout.agent_rewards(a), &rollout.dones, bootstrap[a], gamma))
        .collect();
    let t = rollout.len() as i64;
    let flat: Vec<f32> = rows.into_iter().flatten().collect();
    Tensor::from_slice(&flat).reshape([bootstrap.len() as i64, t]).to_device(device)
}

/// Per-agent A2C loss terms, each `[A]`: (policy, value, entropy bonus), from masked logits
/// `[A, T, K]`, values `[A, T]`, actions `[A, T]`, returns and advantages `[A, T]`.
pub fn a2c_terms(
    logits: &Tensor,
    values: &Tensor,
    actions: &Tensor,
    returns: &Tensor,
    adv: &Tensor,
    p: &A2cParams,
) -> (Tensor, Tensor, Tensor) {
    let probs = logits.softmax(2, Kind::Float);
    let log_pi = probs.clamp(1e-10, 1.0).log();
    let lp_a = log_pi.gather(2, &actions.unsqueeze(2), false).squeeze_dim(2);
    let policy = -(lp_a * adv).mean_dim(1, false, Kind::Float);
    let value = (returns - values).square().mean_dim(1, false, Kind::Float) * (0.5 * p.value_coef);
    let entropy = -(&probs * &log_pi).sum_dim_intlist(2, false, Kind::Float);
    let bonus = -entropy.mean_dim(1, false, Kind::Float) * p.entropy_coef;
    (policy, value, bonus)
}

impl A2cLearner {
    /// The gradients of the mean of the rollouts' losses (one per environment, `--envs`), and
    /// the (policy, value, entropy bonus) terms. N rollouts of equal length are unrolled side by
    /// side, so the terms' means over axis 1 cover all N·T steps: the mean of the N losses.
    fn gradients(
        &self,
        model: &ActorCritic,
        rollouts: &[Rollout],
        bootstraps: &[Vec<f32>],
    ) -> Result<(Vec<Tensor>, [Tensor; 3]), PluginError> {
        let mut starts = Vec::with_capacity(rollouts.len());
        for r in rollouts {
            let (Some(s_pi), Some(s_v)) = (&r.start_pi, &r.start_v) else {
                return Err(PluginError::other("rollout without its starting LSTM state"));
            };
            starts.push((s_pi, s_v));
        }
        if rollouts.iter().any(|r| r.len() != rollouts[0].len()) {
            return Err(PluginError::other("the rollouts of one update differ in length"));
        }
        let device = model.device;
        let (mut returns, mut adv, mut actions) = (Vec::new(), Vec::new(), Vec::new());
        for (r, b) in rollouts.iter().zip(bootstraps) {
            let ret = returns_tensor(r, b, self.p.gamma, device);
            adv.push(&ret - agent_time(&r.values, device));
            returns.push(ret);
            actions.push(agent_time_actions(&r.actions, device));
        }
        let (logits, values, tape) = if let [r] = rollouts {
            // One environment: the sequence alone (the paper's protocol, unchanged).
            let xs: Vec<_> = r.inputs.iter().collect();
            model.unroll_taped(&xs, starts[0].0, starts[0].1)
        } else {
            let seqs: Vec<&[StepInputs]> = rollouts.iter().map(|r| r.inputs.as_slice()).collect();
            let (sp, sv): (Vec<_>, Vec<_>) = starts.into_iter().unzip();
            model.unroll_taped_batch(&seqs, &sp, &sv)
        };
        let (returns, adv, actions) = (Tensor::cat(&returns, 1), Tensor::cat(&adv, 1), Tensor::cat(&actions, 1));
        let (policy, value, bonus) = a2c_terms(&logits, &values, &actions, &returns, &adv, &self.p);
        let loss = (&policy + &value + &bonus).sum(Kind::Float);
        let grads = model.gradients(&loss, &tape);
        Ok((grads, [policy.detach(), value.detach(), bonus.detach()]))
    }

    /// Clips and applies `grads`; the report from the loss terms.
    fn step(&mut self, model: &mut ActorCritic, mut grads: Vec<Tensor>, terms: &[Tensor; 3]) -> UpdateReport {
        let norms = clip_grad_norm_per_agent(&mut grads, self.p.max_grad_norm);
        self.opt.step(&model.params.tensors, &grads);
        let mean = |i: usize| terms[i].mean(Kind::Float).double_value(&[]);
        UpdateReport {
            updated: true,
            stats: vec![
                Stat { name: "loss/policy".into(), value: mean(0) },
                Stat { name: "loss/value".into(), value: mean(1) },
                Stat { name: "loss/entropy_bonus".into(), value: mean(2) },
                Stat { name: "train/grad_norm".into(), value: norms.mean(Kind::Float).double_value(&[]) },
            ]
            .into(),
        }
    }
}

impl Learner for A2cLearner {
    fn update(
        &mut self,
        model: &mut ActorCritic,
        rollout: &Rollout,
        bootstrap: &[f32],
        _rng: &mut ChaCha8Rng,
    ) -> Result<UpdateReport, PluginError> {
        let (grads, terms) = self.gradients(model, std::slice::from_ref(rollout), &[bootstrap.to_vec()])?;
        Ok(self.step(model, grads, &terms))
    }

    fn update_batch(
        &mut self,
        model: &mut ActorCritic,
        rollouts: &[Rollout],
        bootstraps: &[Vec<f32>],
        _rng: &mut ChaCha8Rng,
    ) -> Result<UpdateReport, PluginError> {
        let (grads, terms) = self.gradients(model, rollouts, bootstraps)?;
        Ok(self.step(model, grads, &terms))
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        self.opt.state("rmsprop")
    }

    fn load_state(&mut self, named: &[(String, Tensor)]) -> Result<(), PluginError> {
        self.opt.load_state("rmsprop", named).map_err(PluginError::checkpoint)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a2c_loss_terms_by_hand() {
        // One agent, T = 2, two actions. Logits give π = (0.5, 0.5) at t0 and (e/(e+1), 1/(e+1)) at t1.
        let logits = Tensor::from_slice(&[0.0f32, 0.0, 1.0, 0.0]).reshape([1, 2, 2]);
        let values = Tensor::from_slice(&[1.0f32, 2.0]).reshape([1, 2]);
        let actions = Tensor::from_slice(&[0i64, 1]).reshape([1, 2]);
        let returns = Tensor::from_slice(&[3.0f32, 2.0]).reshape([1, 2]);
        let adv = Tensor::from_slice(&[2.0f32, -1.0]).reshape([1, 2]);
        let p = A2cParams {
            gamma: 0.99,
            lr: 0.0,
            rmsp_alpha: 0.99,
            rmsp_epsilon: 1e-5,
            value_coef: 0.5,
            entropy_coef: 0.01,
            max_grad_norm: 40.0,
        };
        let (pol, val, bonus) = a2c_terms(&logits, &values, &actions, &returns, &adv, &p);
        let e = std::f64::consts::E;
        let (p1a, p1b) = (e / (e + 1.0), 1.0 / (e + 1.0));
        // policy = −mean(log 0.5 · 2, log p1b · (−1))
        let want_pol = -((0.5f64).ln() * 2.0 - p1b.ln()) / 2.0;
        // value = 0.25 · mean((3−1)², (2−2)²) = 0.25 · 2 = 0.5
        let want_val = 0.5;
        let h0 = 2.0f64.ln();
        let h1 = -(p1a * p1a.ln() + p1b * p1b.ln());
        let want_bonus = -0.01 * (h0 + h1) / 2.0;
        assert!((pol.double_value(&[0]) - want_pol).abs() < 1e-5);
        assert!((val.double_value(&[0]) - want_val).abs() < 1e-6);
        assert!((bonus.double_value(&[0]) - want_bonus).abs() < 1e-6);
    }
}
