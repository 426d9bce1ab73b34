//! The seven discrete actions and their fixed ids.
//!
//! The ids are part of every file and wire format (task files, shards, model outputs), so
//! they never change: forward 0, backward 1, left 2, right 3, rotate_ccw 4, rotate_cw 5,
//! stop 6. The first six are moves with a transition in the scene graph.

use serde::{Deserialize, Serialize};

/// A discrete action of the agent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Action {
    Forward = 0,
    Backward = 1,
    Left = 2,
    Right = 3,
    RotateCcw = 4,
    RotateCw = 5,
    Stop = 6,
}

/// Number of actions, stop included.
pub const NUM_ACTIONS: usize = 7;
/// Number of moves (every action but stop).
pub const NUM_MOVES: usize = 6;

impl Action {
    pub const ALL: [Action; NUM_ACTIONS] = [
        Action::Forward,
        Action::Backward,
        Action::Left,
        Action::Right,
        Action::RotateCcw,
        Action::RotateCw,
        Action::Stop,
    ];
    pub const MOVES: [Action; NUM_MOVES] = [
        Action::Forward,
        Action::Backward,
        Action::Left,
        Action::Right,
        Action::RotateCcw,
        Action::RotateCw,
    ];

    pub fn id(self) -> usize {
        self as usize
    }

    pub fn from_id(id: usize) -> Option<Action> {
        Self::ALL.get(id).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            Action::Forward => "forward",
            Action::Backward => "backward",
            Action::Left => "left",
            Action::Right => "right",
            Action::RotateCcw => "rotate_ccw",
            Action::RotateCw => "rotate_cw",
            Action::Stop => "stop",
        }
    }

    pub fn from_name(name: &str) -> Option<Action> {
        Self::ALL.into_iter().find(|a| a.name() == name)
    }

    pub fn is_move(self) -> bool {
        self != Action::Stop
    }
}

impl std::fmt::Display for Action {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A set of actions as a bit mask (bit i = action id i); the expert's optimal actions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct ActionSet(pub u8);

impl ActionSet {
    pub fn insert(&mut self, a: Action) {
        self.0 |= 1 << a.id();
    }
    pub fn contains(self, a: Action) -> bool {
        self.0 & (1 << a.id()) != 0
    }
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }
    pub fn len(self) -> usize {
        self.0.count_ones() as usize
    }
    pub fn iter(self) -> impl Iterator<Item = Action> {
        Action::ALL.into_iter().filter(move |a| self.contains(*a))
    }
    pub fn first(self) -> Option<Action> {
        self.iter().next()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_and_names_round_trip() {
        for a in Action::ALL {
            assert_eq!(Action::from_id(a.id()), Some(a));
            assert_eq!(Action::from_name(a.name()), Some(a));
        }
        assert_eq!(Action::from_id(7), None);
        assert_eq!(Action::Stop.id(), 6);
        let mut s = ActionSet::default();
        s.insert(Action::Left);
        s.insert(Action::Stop);
        assert_eq!(s.len(), 2);
        assert_eq!(
            s.iter().collect::<Vec<_>>(),
            vec![Action::Left, Action::Stop]
        );
        assert!(!s.contains(Action::Forward));
    }
}
