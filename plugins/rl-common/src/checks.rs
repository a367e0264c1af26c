//! Validation shared by the learning plugins' configurations: each rule names the field.
use plugin_api::{config::check, PluginError};

/// Settings every learner has.
pub struct CommonSettings<'a> {
    pub gamma: f32,
    pub lr: f64,
    pub max_grad_norm: f64,
    pub reward_norm: f32,
    pub reward_clip: f32,
    pub threads: usize,
    /// (name, size) of each layer.
    pub layers: &'a [(&'a str, usize)],
}

pub fn check_common(c: &CommonSettings) -> Result<(), PluginError> {
    check(c.gamma > 0.0 && c.gamma <= 1.0, || format!("gamma = {} must be in (0, 1]", c.gamma))?;
    check(c.lr > 0.0 && c.lr.is_finite(), || format!("lr = {} must be positive", c.lr))?;
    check(c.max_grad_norm > 0.0, || format!("max_grad_norm = {} must be positive", c.max_grad_norm))?;
    check(c.reward_norm > 0.0, || format!("reward_norm = {} must be positive", c.reward_norm))?;
    check(c.reward_clip > 0.0, || format!("reward_clip = {} must be positive", c.reward_clip))?;
    check(c.threads > 0, || "threads must be at least 1".into())?;
    for (name, size) in c.layers {
        check(*size > 0, || format!("{name} must be positive"))?;
    }
    Ok(())
}

/// The loss weights of the actor-critics.
pub fn check_loss_weights(value_coef: f64, entropy_coef: f64) -> Result<(), PluginError> {
    check(value_coef >= 0.0, || format!("value_coef = {value_coef} must be >= 0"))?;
    check(entropy_coef >= 0.0, || format!("entropy_coef = {entropy_coef} must be >= 0"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_rule_names_its_field() {
        let ok = CommonSettings {
            gamma: 0.99,
            lr: 1e-3,
            max_grad_norm: 40.0,
            reward_norm: 1.0,
            reward_clip: 2.0,
            threads: 1,
            layers: &[("lstm", 64)],
        };
        assert!(check_common(&ok).is_ok());
        let e = check_common(&CommonSettings { gamma: 1.5, ..ok }).unwrap_err();
        assert!(e.message.contains("gamma"));
        let e = check_common(&CommonSettings { layers: &[("fc_wave", 0)], ..ok }).unwrap_err();
        assert!(e.message.contains("fc_wave"));
        assert!(check_loss_weights(-1.0, 0.0).unwrap_err().message.contains("value_coef"));
    }
}
