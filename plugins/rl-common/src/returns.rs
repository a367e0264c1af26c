//! Returns and advantages over one rollout of one agent (pure functions).

/// n-step returns, backwards from the bootstrap value:
/// R_t = r_t + γ · R_{t+1} · (1 − done_t), with R_T = `bootstrap`. `done_t` is the flag after step t.
pub fn n_step_returns(rewards: &[f32], dones: &[bool], bootstrap: f32, gamma: f32) -> Vec<f32> {
    let mut out = vec![0.0; rewards.len()];
    let mut r = bootstrap;
    for t in (0..rewards.len()).rev() {
        let keep = if dones[t] { 0.0 } else { 1.0 };
        r = rewards[t] + gamma * r * keep;
        out[t] = r;
    }
    out
}

/// Generalised advantage estimation: δ_t = r_t + γ V_{t+1} (1 − done_t) − V_t,
/// A_t = δ_t + γ λ (1 − done_t) A_{t+1}; returns (advantages, A + V).
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    dones: &[bool],
    bootstrap: f32,
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = rewards.len();
    let mut adv = vec![0.0; n];
    let mut next_value = bootstrap;
    let mut next_adv = 0.0;
    for t in (0..n).rev() {
        let keep = if dones[t] { 0.0 } else { 1.0 };
        let delta = rewards[t] + gamma * next_value * keep - values[t];
        next_adv = delta + gamma * lambda * keep * next_adv;
        adv[t] = next_adv;
        next_value = values[t];
    }
    let ret = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, ret)
}

/// (x − mean) / (std + 1e-8), in place; population standard deviation.
pub fn normalize(x: &mut [f32]) {
    if x.is_empty() {
        return;
    }
    let n = x.len() as f32;
    let mean = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / n;
    let std = var.sqrt();
    x.iter_mut().for_each(|v| *v = (*v - mean) / (std + 1e-8));
}

/// r / norm, clipped to ±clip (the authors' reward preprocessing).
pub fn scale_reward(r: f32, norm: f32, clip: f32) -> f32 {
    (r / norm).clamp(-clip, clip)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &[f32], b: &[f32]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-5, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn n_step_returns_by_hand() {
        // γ = 0.5, bootstrap 8: R2 = 3 + 0.5*8 = 7, R1 = 2 + 0.5*7 = 5.5, R0 = 1 + 0.5*5.5 = 3.75.
        close(&n_step_returns(&[1.0, 2.0, 3.0], &[false; 3], 8.0, 0.5), &[3.75, 5.5, 7.0]);
        // A done after step 1 cuts the bootstrap and everything behind it:
        // R2 = 3 + 4 = 7, R1 = 2 (done), R0 = 1 + 0.5*2 = 2.
        close(&n_step_returns(&[1.0, 2.0, 3.0], &[false, true, false], 8.0, 0.5), &[2.0, 2.0, 7.0]);
    }

    #[test]
    fn gae_by_hand() {
        // γ = 0.5, λ = 0.5, V = [1, 2], bootstrap 4, r = [1, 1]:
        // δ1 = 1 + 0.5*4 - 2 = 1, A1 = 1; δ0 = 1 + 0.5*2 - 1 = 1, A0 = 1 + 0.25*1 = 1.25.
        let (adv, ret) = gae(&[1.0, 1.0], &[1.0, 2.0], &[false, false], 4.0, 0.5, 0.5);
        close(&adv, &[1.25, 1.0]);
        close(&ret, &[2.25, 3.0]);
        // λ = 1 gives the n-step return minus the value.
        let (adv, _) = gae(&[1.0, 2.0, 3.0], &[0.5, 0.5, 0.5], &[false; 3], 8.0, 0.5, 1.0);
        close(&adv, &[3.25, 5.0, 6.5]);
    }

    #[test]
    fn normalisation_and_reward_scaling() {
        let mut x = [1.0, 2.0, 3.0];
        normalize(&mut x);
        // mean 2, population std sqrt(2/3) = 0.8165.
        close(&x, &[-1.224_744_8, 0.0, 1.224_744_8]);
        assert_eq!(scale_reward(-9000.0, 3000.0, 2.0), -2.0);
        assert_eq!(scale_reward(-300.0, 3000.0, 2.0), -0.1);
    }
}
