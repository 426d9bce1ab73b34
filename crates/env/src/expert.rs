//! The expert: shortest distances (in actions) from every view to a target's success
//! region, and the *set* of all optimal actions at every view.
//!
//! Keeping every optimal action, not just one, is what makes the imitation problem
//! multi-modal: at a doorway both "forward" and "rotate then strafe" may be shortest, and
//! the generative model is meant to capture that.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::action::{Action, ActionSet};
use crate::geometry::distance;
use crate::graph::{self, UNREACHABLE};
use crate::scene::{Scene, yaw_difference_deg};

/// When a stop counts as success: within `radius_m` of the target's position and with a
/// heading difference under `max_heading_deg`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SuccessCriterion {
    pub radius_m: f64,
    pub max_heading_deg: f64,
}

impl Default for SuccessCriterion {
    fn default() -> Self {
        Self {
            radius_m: 1.0,
            max_heading_deg: 90.0,
        }
    }
}

impl SuccessCriterion {
    pub fn contains(&self, scene: &Scene, target_view: u32, view: u32) -> bool {
        let (t, v) = (scene.view(target_view), scene.view(view));
        distance(t.position, v.position) <= self.radius_m + 1e-9
            && yaw_difference_deg(t.yaw_deg, v.yaw_deg) < self.max_heading_deg
    }
}

/// The expert for one target of one scene.
#[derive(Debug, Clone)]
pub struct Expert {
    pub target: u32,
    /// Actions to reach the success region (0 inside it), `graph::UNREACHABLE` if none.
    pub distance: Vec<u16>,
    /// All optimal actions per view: stop inside the success region, else every move that
    /// lowers the distance by one.
    pub optimal: Vec<ActionSet>,
}

impl Expert {
    pub fn new(
        scene: &Scene,
        predecessors: &[Vec<u32>],
        target: u32,
        criterion: &SuccessCriterion,
    ) -> Expert {
        let target_view = scene.target(target).view;
        let sources: Vec<u32> = (0..scene.num_views() as u32)
            .filter(|&v| criterion.contains(scene, target_view, v))
            .collect();
        let dist = graph::bfs_distances(predecessors, &sources);
        let optimal = (0..scene.num_views() as u32)
            .map(|v| {
                let d = dist[v as usize];
                let mut set = ActionSet::default();
                if d == 0 {
                    set.insert(Action::Stop);
                } else if d != UNREACHABLE {
                    for a in Action::MOVES {
                        if let Some(w) = scene.next(v, a)
                            && dist[w as usize] == d - 1
                        {
                            set.insert(a);
                        }
                    }
                }
                set
            })
            .collect();
        Expert {
            target,
            distance: dist,
            optimal,
        }
    }

    /// Distance in actions to the success region (stop not counted); `None` if unreachable.
    pub fn distance(&self, view: u32) -> Option<u32> {
        let d = self.distance[view as usize];
        (d != UNREACHABLE).then_some(d as u32)
    }

    pub fn in_success_region(&self, view: u32) -> bool {
        self.distance[view as usize] == 0
    }

    pub fn optimal_actions(&self, view: u32) -> ActionSet {
        self.optimal[view as usize]
    }

    /// The expert's first optimal action (a fixed order: the action ids), used as the label
    /// when relabelling and by the deterministic oracle.
    pub fn first_action(&self, view: u32) -> Option<Action> {
        self.optimal[view as usize].first()
    }
}

/// Experts for every target of a scene.
#[derive(Debug, Clone)]
pub struct SceneExperts {
    pub criterion: SuccessCriterion,
    pub experts: Vec<Expert>,
}

impl SceneExperts {
    pub fn new(scene: &Scene, criterion: SuccessCriterion) -> SceneExperts {
        let transitions: Vec<_> = scene
            .meta
            .views
            .iter()
            .map(|v| v.transitions.to_array())
            .collect();
        let pred = graph::predecessors(&transitions);
        let experts = (0..scene.meta.targets.len() as u32)
            .into_par_iter()
            .map(|t| Expert::new(scene, &pred, t, &criterion))
            .collect();
        SceneExperts { criterion, experts }
    }

    pub fn target(&self, target: u32) -> &Expert {
        &self.experts[target as usize]
    }
}
