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

/// What distance the success radius measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DistanceUnit {
    /// Metres between the views' positions (a position is shared by all its headings).
    #[default]
    Metres,
    /// AVD's raw `world_pos` units between the images' own camera centres, as the
    /// paper's evaluation (`senv3.py`) measures it, `scale` unused. Needs scenes imported
    /// from AVD, which record every image's camera centre.
    AvdWorldPos,
}

/// Which shortest path SPL divides by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SplPath {
    /// The fewest actions from the start into the success region, plus the stop.
    #[default]
    ToRegion,
    /// The fewest actions from the start to the view where the agent stopped, plus the
    /// stop: the paper's evaluation code (`eva_checkpointd1.py`).
    ToStop,
}

/// When a stop counts as success: within `radius` (in `unit`s) of the target and with a
/// heading difference under `max_heading_deg`; and how SPL is measured. It belongs to the
/// dataset: the expert, the target checker's labels, task sampling and evaluation all read
/// the dataset's rule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SuccessCriterion {
    /// Datasets written before the unit existed call it `radius_m`.
    #[serde(alias = "radius_m")]
    pub radius: f64,
    #[serde(default)]
    pub unit: DistanceUnit,
    pub max_heading_deg: f64,
    #[serde(default)]
    pub spl: SplPath,
}

impl Default for SuccessCriterion {
    fn default() -> Self {
        Self {
            radius: 1.0,
            unit: DistanceUnit::Metres,
            max_heading_deg: 90.0,
            spl: SplPath::ToRegion,
        }
    }
}

/// The named rules a user can pick on the command line.
pub const RULE_NAMES: [&str; 2] = ["default", "paper"];

impl SuccessCriterion {
    /// The paper's test rule (`senv3.py`): squared distance between the camera centres
    /// at most 1.0 in raw `world_pos` units and a heading difference under 61°, with SPL
    /// over the path to where the agent stopped.
    pub fn paper() -> Self {
        Self {
            radius: 1.0,
            unit: DistanceUnit::AvdWorldPos,
            max_heading_deg: 61.0,
            spl: SplPath::ToStop,
        }
    }

    /// A rule by name: `default` (1 m, under 90°) or `paper`.
    pub fn named(name: &str) -> Option<Self> {
        match name {
            "default" => Some(Self::default()),
            "paper" => Some(Self::paper()),
            _ => None,
        }
    }

    /// Refuses a rule that cannot be applied: a radius that is not a positive finite
    /// number, a heading limit outside (0, 180], or camera-centre distances on a scene
    /// whose views do not record camera centres.
    pub fn check(&self, scene: &Scene) -> Result<(), String> {
        if !(self.radius.is_finite() && self.radius > 0.0) {
            return Err(format!("radius {} is not a positive number", self.radius));
        }
        if !(self.max_heading_deg > 0.0 && self.max_heading_deg <= 180.0) {
            return Err(format!(
                "max_heading_deg {} is outside (0, 180]",
                self.max_heading_deg
            ));
        }
        if self.unit == DistanceUnit::AvdWorldPos
            && let Some(v) = scene.meta.views.iter().find(|v| v.camera_world.is_none())
        {
            return Err(format!(
                "the rule measures AVD camera centres, but view {} of scene {} records none \
                 (only scenes imported from AVD do)",
                v.id,
                scene.name()
            ));
        }
        Ok(())
    }

    pub fn contains(&self, scene: &Scene, target_view: u32, view: u32) -> bool {
        let (t, v) = (scene.view(target_view), scene.view(view));
        let d = match self.unit {
            DistanceUnit::Metres => distance(t.position, v.position),
            DistanceUnit::AvdWorldPos => match (t.camera_world, v.camera_world) {
                (Some(a), Some(b)) => distance(a, b),
                // `check` refuses such scenes; a view without a centre is never close.
                _ => f64::INFINITY,
            },
        };
        d <= self.radius + 1e-9 && yaw_difference_deg(t.yaw_deg, v.yaw_deg) < self.max_heading_deg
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
    /// Which shortest path the episode's SPL divides by.
    pub spl: SplPath,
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
            spl: criterion.spl,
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
        let pred = graph::predecessors(&scene.transition_table());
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
