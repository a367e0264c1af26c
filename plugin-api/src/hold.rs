//! Helpers for rule-based controllers: holding a phase for a minimum green, and choosing the
//! best-scoring phase with a stable tie rule.

/// Picks the action with the highest score. Ties keep `current` when it is among the best,
/// otherwise the lowest index wins, so a controller does not flip between equal phases.
pub fn best_action(scores: &[f32], current: u32) -> u32 {
    let best = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    if scores.get(current as usize).is_some_and(|v| *v >= best) {
        return current;
    }
    scores.iter().position(|v| *v >= best).unwrap_or(0) as u32
}

/// Per agent: the running action and for how many decisions it has run, enforcing a minimum
/// number of decisions before the next choice.
#[derive(Debug, Clone)]
pub struct PhaseHold {
    min_decisions: u32,
    current: Vec<u32>,
    held: Vec<u32>,
}

impl PhaseHold {
    /// `min_green_s` is rounded up to whole decision intervals (at least one).
    pub fn new(n_agents: usize, min_green_s: f64, decision_interval_s: f64) -> Self {
        PhaseHold {
            min_decisions: ((min_green_s / decision_interval_s).ceil() as u32).max(1),
            current: vec![0; n_agents],
            held: vec![0; n_agents],
        }
    }

    /// Back to action 0, held for no decision (episode start).
    pub fn reset(&mut self) {
        self.current.iter_mut().for_each(|c| *c = 0);
        self.held.iter_mut().for_each(|h| *h = 0);
    }

    /// The running action of agent `a`.
    pub fn current(&self, a: usize) -> u32 {
        self.current[a]
    }

    /// The action of agent `a` for this decision: the running one while its minimum green lasts,
    /// otherwise `choose(current)`.
    pub fn next(&mut self, a: usize, choose: impl FnOnce(u32) -> u32) -> u32 {
        let locked = self.held[a] > 0 && self.held[a] < self.min_decisions;
        let action = if locked { self.current[a] } else { choose(self.current[a]) };
        if action == self.current[a] {
            self.held[a] += 1;
        } else {
            self.current[a] = action;
            self.held[a] = 1;
        }
        action
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ties_keep_the_running_action_else_the_lowest_index() {
        assert_eq!(best_action(&[1.0, 3.0, 3.0], 2), 2);
        assert_eq!(best_action(&[1.0, 3.0, 3.0], 0), 1);
        assert_eq!(best_action(&[5.0, 1.0], 9), 0);
    }

    #[test]
    fn the_minimum_green_locks_the_choice() {
        // 12 s at 5 s decisions: 3 decisions.
        let mut h = PhaseHold::new(1, 12.0, 5.0);
        assert_eq!(h.next(0, |_| 1), 1);
        assert_eq!(h.next(0, |_| 0), 1);
        assert_eq!(h.next(0, |_| 0), 1);
        assert_eq!(h.next(0, |_| 0), 0);
        h.reset();
        assert_eq!(h.current(0), 0);
        // Right after a reset the first choice is free.
        assert_eq!(h.next(0, |_| 2), 2);
    }
}
