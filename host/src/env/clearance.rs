//! The clearance rule applied when an agent changes phase (environment.md §1.6).
//!
//! For 2 s, every movement that was green (`G`/`g`) and loses its green in the new phase shows
//! yellow; movements that turn green keep their old state (red, or `s` where a right turn on red
//! is allowed); every other movement already shows its new state. Then the new phase runs for the
//! rest of the 5 s interval. A green that turns into `s` (stop, then go: netconvert's right on
//! red) is cleared like one that turns red, as the network's own programs do (`GGggs…` →
//! `yyyys…` → `srrr…`). If no movement loses its green, there is
//! nothing to clear and the new phase starts at once (as in the authors' code). An unchanged
//! phase stays green for the whole interval.

fn is_green(c: u8) -> bool {
    c == b'G' || c == b'g'
}

/// The state shown during clearance between `old` and `new`, or `None` when none is needed.
/// Both strings have one character per controlled link.
pub fn clearance_state(old: &str, new: &str) -> Option<String> {
    let (o, n) = (old.as_bytes(), new.as_bytes());
    let mut any_yellow = false;
    let state: Vec<u8> = o
        .iter()
        .zip(n)
        .map(|(&a, &b)| {
            if is_green(a) && !is_green(b) {
                any_yellow = true;
                b'y'
            } else if !is_green(a) && is_green(b) {
                a
            } else {
                b
            }
        })
        .collect();
    any_yellow.then(|| String::from_utf8_lossy(&state).into_owned())
}

#[cfg(test)]
mod tests {
    use super::*;
    use networks::grid5x5::PHASES;

    #[test]
    fn grid_phase_0_to_1_by_hand() {
        // old GGgrrrGGgrrr, new rrrGrGrrrGrG: N/S movements (0-2, 6-8) go yellow, E/W right and
        // left (3, 5, 9, 11) stay red until the clearance ends, the rest are red in both.
        assert_eq!(clearance_state(PHASES[0], PHASES[1]).as_deref(), Some("yyyrrryyyrrr"));
    }

    #[test]
    fn shared_greens_stay_green_during_clearance() {
        // 2 -> 3: E right/through (3, 4) are green in both; W right/through (9, 10) go yellow;
        // E left (5) waits red.
        assert_eq!(clearance_state(PHASES[2], PHASES[3]).as_deref(), Some("rrrGGrrrryyr"));
    }

    #[test]
    fn permissive_to_protected_green_is_not_cleared() {
        assert_eq!(clearance_state("gG", "GG"), None);
        assert_eq!(clearance_state("Gr", "GG"), None, "only gaining greens needs no clearance");
        assert_eq!(clearance_state("gr", "rG").as_deref(), Some("yr"));
    }

    #[test]
    fn right_on_red_is_cleared_like_red() {
        // netconvert's right-on-red program (3x3 grid, B1): GGggsrrrGGggsrrr, its yellow
        // yyyysrrryyyysrrr, then srrrGGggsrrrGGgg. Link 0 (right turn) goes from G to s, so it
        // shows yellow; link 4 goes from s to G, so it stays s until the clearance ends.
        assert_eq!(clearance_state("GGggsrrrGGggsrrr", "srrrGGggsrrrGGgg").as_deref(), Some("yyyysrrryyyysrrr"));
        assert_eq!(clearance_state("Gs", "Gs"), None);
        assert_eq!(clearance_state("sG", "GG"), None, "only gaining greens needs no clearance");
    }

    #[test]
    fn every_change_between_grid_phases_needs_clearance() {
        for (i, a) in PHASES.iter().enumerate() {
            for (j, b) in PHASES.iter().enumerate() {
                assert_eq!(clearance_state(a, b).is_some(), i != j, "{i} -> {j}");
            }
        }
    }
}
