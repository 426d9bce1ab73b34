//! The trained network in episodes: the agent that acts (`agent`), its packed CPU decision
//! path (`decision`), success rate and SPL over tasks (`evaluate`), and probes of what a
//! network has learned when the success rate says nothing yet (`diagnose`).

pub mod agent;
pub mod decision;
pub mod diagnose;
pub mod evaluate;
