//! The trained network in episodes: the agent that acts (`agent`), its packed CPU decision
//! path (`decision`), success rate and SPL over tasks (`evaluate`), and probes of what a
//! network has learned when the success rate says nothing yet (`diagnose`), and what an
//! agent remembers of the places it has seen in an episode (`visits`).

pub mod agent;
pub mod decision;
pub mod diagnose;
pub mod evaluate;
pub mod visits;
