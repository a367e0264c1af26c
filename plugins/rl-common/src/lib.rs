//! What the learning controllers share (design.md: "a small shared crate for plugin math").
//! The algorithms themselves stay one file each in their plugins.
//!
//! - [`returns`]: n-step returns, GAE, normalisation, reward scaling (pure functions)
//! - [`inputs`]: from an observation to each agent's input vector, in the authors' order
//! - [`nn`]: per-agent layers stacked on an agent axis, the authors' LSTM, orthogonal init
//! - [`lstm_kernel`], [`act_kernel`]: the LSTM recurrence of an update, and a decision, by hand on the CPU
//! - [`actor_critic`]: the policy + value networks of IA2C, MA2C and PPO, and their rollout
//! - [`agent`]: the controller protocol of those three, with the update left to a `Learner`
//! - [`a2c`]: the advantage actor-critic update IA2C and MA2C share
//! - [`optim`]: TF1-faithful RMSProp and Adam, per-agent gradient clipping
//! - [`backbone`]: what the estimator backbones (cnn, gcn) share: init, optimiser step, checkpoints
//! - [`checkpoint`], [`sampling`], [`device`]
pub mod a2c;
pub mod act_kernel;
pub mod actor_critic;
pub mod agent;
pub mod backbone;
pub mod checkpoint;
pub mod checks;
pub mod device;
pub mod inputs;
pub mod lstm_kernel;
pub mod nn;
pub mod optim;
pub mod returns;
pub mod sampling;
