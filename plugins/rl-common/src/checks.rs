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

/// The largest layer width, epoch count, minibatch count or update count a config may give:
/// far above the authors' values (64–128), low enough that nothing absurd is allocated.
pub const MAX_SIZE: usize = 4096;
/// The most intra-op threads a plugin may ask libtorch for.
pub const MAX_THREADS: usize = 64;

/// A positive, finite number.
pub fn check_positive(name: &str, x: f64) -> Result<(), PluginError> {
    check(x > 0.0 && x.is_finite(), || format!("{name} = {x} must be a positive finite number"))
}

/// `n_step`, when set: at least one decision per update.
pub fn check_n_step(n_step: Option<usize>) -> Result<(), PluginError> {
    check(n_step.is_none_or(|n| n >= 1), || "n_step must be at least 1 (leave it out for one update per window)".into())
}

pub fn check_common(c: &CommonSettings) -> Result<(), PluginError> {
    check(c.gamma > 0.0 && c.gamma <= 1.0, || format!("gamma = {} must be in (0, 1]", c.gamma))?;
    check_positive("lr", c.lr)?;
    check_positive("max_grad_norm", c.max_grad_norm)?;
    check_positive("reward_norm", f64::from(c.reward_norm))?;
    check_positive("reward_clip", f64::from(c.reward_clip))?;
    check((1..=MAX_THREADS).contains(&c.threads), || format!("threads = {} must be in 1..={MAX_THREADS}", c.threads))?;
    for (name, size) in c.layers {
        check((1..=MAX_SIZE).contains(size), || format!("{name} = {size} must be in 1..={MAX_SIZE}"))?;
    }
    Ok(())
}

/// The loss weights of the actor-critics.
pub fn check_loss_weights(value_coef: f64, entropy_coef: f64) -> Result<(), PluginError> {
    check(value_coef >= 0.0 && value_coef.is_finite(), || {
        format!("value_coef = {value_coef} must be finite and >= 0")
    })?;
    check(entropy_coef >= 0.0 && entropy_coef.is_finite(), || {
        format!("entropy_coef = {entropy_coef} must be finite and >= 0")
    })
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
        assert!(check_loss_weights(0.5, f64::INFINITY).unwrap_err().message.contains("entropy_coef"));
        let e = check_common(&CommonSettings { layers: &[("lstm", 100_000_000)], ..ok }).unwrap_err();
        assert!(e.message.contains("lstm = 100000000") && e.message.contains("4096"), "{e}");
        assert!(check_common(&CommonSettings { lr: f64::NAN, ..ok }).unwrap_err().message.contains("lr"));
        assert!(check_common(&CommonSettings { reward_norm: f32::INFINITY, ..ok }).is_err());
    }
}
