//! Parameters of the procedural home generator, stored in `dataset.json` so that a
//! benchmark records how it was made.

use serde::{Deserialize, Serialize};

use crate::error::{EnvError, Result};
use crate::render::NoiseConfig;
use crate::scene::Camera;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GeneratorConfig {
    pub rooms_min: usize,
    pub rooms_max: usize,
    /// Each side of the home lies in [size_min_m, size_max_m].
    pub size_min_m: f64,
    pub size_max_m: f64,
    /// Smallest side a room may have.
    pub room_min_side_m: f64,
    /// Lattice step of reachable positions, and the length of a translation move.
    pub step_m: f64,
    pub robot_radius_m: f64,
    /// A move at a heading that is no multiple of 90° goes to the neighbouring position
    /// nearest to the intended end point, and is blocked when that is farther than this.
    pub snap_tolerance_m: f64,
    pub resolution: u32,
    pub camera: Camera,
    pub ceiling_m: f64,
    pub wall_thickness_m: f64,
    pub door_width_m: f64,
    /// Share of a room's floor that furniture may cover at most.
    pub furniture_density: f64,
    pub store_rgb: bool,
    pub store_class: bool,
    pub targets_min: usize,
    pub targets_max: usize,
    /// A target's object class must cover at least this share of the central region.
    pub target_coverage: f64,
    pub noise: Option<NoiseConfig>,
}

impl Default for GeneratorConfig {
    fn default() -> Self {
        Self {
            rooms_min: 3,
            rooms_max: 7,
            size_min_m: 6.0,
            size_max_m: 16.0,
            room_min_side_m: 2.4,
            step_m: 0.5,
            robot_radius_m: 0.18,
            snap_tolerance_m: 0.3,
            resolution: 64,
            camera: Camera::default(),
            ceiling_m: 2.6,
            wall_thickness_m: 0.1,
            door_width_m: 0.9,
            furniture_density: 0.3,
            store_rgb: true,
            store_class: true,
            targets_min: 15,
            targets_max: 20,
            target_coverage: 0.1,
            noise: None,
        }
    }
}

impl GeneratorConfig {
    /// Small homes at a low resolution, for tests: same rules, a fraction of the work.
    pub fn tiny() -> Self {
        Self {
            rooms_min: 2,
            rooms_max: 3,
            size_min_m: 5.0,
            size_max_m: 6.0,
            resolution: 16,
            targets_min: 4,
            targets_max: 6,
            ..Self::default()
        }
    }

    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "default" => Ok(Self::default()),
            "tiny" => Ok(Self::tiny()),
            other => Err(EnvError::Unknown {
                kind: "generator preset (expected default or tiny)",
                name: other.to_string(),
            }),
        }
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |reason: &str| Err(EnvError::config("generator config", reason.to_string()));
        if self.rooms_min == 0 || self.rooms_min > self.rooms_max || self.rooms_max > 16 {
            return bad("rooms_min must be in 1..=rooms_max and rooms_max at most 16");
        }
        if !(self.size_min_m >= 3.0
            && self.size_min_m <= self.size_max_m
            && self.size_max_m <= 60.0)
        {
            return bad("size_min_m must be at least 3 and at most size_max_m (at most 60)");
        }
        if !(self.step_m >= 0.1 && self.step_m <= 2.0) {
            return bad("step_m must be in [0.1, 2]");
        }
        if !(self.robot_radius_m > 0.0 && self.robot_radius_m < self.door_width_m / 2.0) {
            return bad("robot_radius_m must be positive and fit through a door");
        }
        if !(self.snap_tolerance_m > 0.0 && self.snap_tolerance_m < self.step_m) {
            return bad("snap_tolerance_m must be in (0, step_m)");
        }
        if self.resolution < 4 || self.resolution > 1024 || !self.resolution.is_multiple_of(2) {
            return bad("resolution must be even and in [4, 1024]");
        }
        if !(self.camera.height_m > 0.0 && self.camera.height_m < self.ceiling_m) {
            return bad("camera height must be above the floor and below the ceiling");
        }
        if !(self.camera.hfov_deg > 1.0
            && self.camera.hfov_deg < 179.0
            && self.camera.vfov_deg > 1.0
            && self.camera.vfov_deg < 179.0)
        {
            return bad("fields of view must be in (1°, 179°)");
        }
        if !(self.camera.max_depth_m > 0.5 && self.camera.max_depth_m <= 65.0) {
            return bad("max_depth_m must be in (0.5, 65] (depth is stored as u16 millimetres)");
        }
        if self.targets_min == 0 || self.targets_min > self.targets_max {
            return bad("targets_min must be in 1..=targets_max");
        }
        if !(self.target_coverage > 0.0 && self.target_coverage < 1.0) {
            return bad("target_coverage must be in (0, 1)");
        }
        if !(self.furniture_density >= 0.0 && self.furniture_density < 0.8) {
            return bad("furniture_density must be in [0, 0.8)");
        }
        Ok(())
    }
}
