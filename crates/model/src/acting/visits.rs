//! What an agent remembers of an episode without a map: which moves it took from each
//! panorama it has seen, so that a revisit penalty can push it towards what it has not
//! tried.
//!
//! A panorama is known by what the agent sees: the digests of its four views' features, in
//! order, so two places that look exactly alike are one (the price of remembering only what
//! was seen). The same spot a quarter turn further round shows the same views in another
//! order; counting its translations as the same directions there changed SR on the
//! validation homes by one episode in 500 (0.614 against 0.616), so the panorama as seen
//! is the key.

use std::collections::HashMap;

use neonav_env::{Action, NUM_MOVES};

/// The digests of a panorama's four views, in the panorama's order.
pub type PanoramaDigests = [u64; 4];

#[derive(Debug, Clone, Default)]
pub struct VisitMemory {
    panoramas: HashMap<PanoramaDigests, [u16; NUM_MOVES]>,
}

impl VisitMemory {
    /// Forgets every panorama: a new episode.
    pub fn clear(&mut self) {
        self.panoramas.clear();
    }

    /// Times each move (by `Action::id`) was taken before from this panorama.
    pub fn counts(&self, panorama: PanoramaDigests) -> [u16; NUM_MOVES] {
        self.panoramas.get(&panorama).copied().unwrap_or_default()
    }

    /// Counts `action` taken from this panorama (stop is not a move and is not counted).
    pub fn record(&mut self, panorama: PanoramaDigests, action: Action) {
        if action.id() < NUM_MOVES {
            let times = &mut self.panoramas.entry(panorama).or_default()[action.id()];
            *times = times.saturating_add(1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moves_count_per_panorama_until_cleared() {
        let here = [4, 1, 3, 2];
        let mut memory = VisitMemory::default();
        memory.record(here, Action::Forward);
        memory.record(here, Action::Forward);
        memory.record(here, Action::RotateCw);
        memory.record(here, Action::Stop);
        let mut expected = [0; NUM_MOVES];
        expected[Action::Forward.id()] = 2;
        expected[Action::RotateCw.id()] = 1;
        assert_eq!(memory.counts(here), expected);
        // The same views in another order are another panorama.
        assert_eq!(memory.counts([1, 3, 2, 4]), [0; NUM_MOVES]);
        memory.clear();
        assert_eq!(memory.counts(here), [0; NUM_MOVES]);
    }
}
