//! Seeded Kinect-like depth noise: Gaussian error growing with depth, returns dropping out
//! toward the maximum range, and holes where a surface is seen at a grazing angle.

use serde::{Deserialize, Serialize};

use super::Surface;
use crate::rng::Rng;

/// Seeded Kinect-like sensor noise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseConfig {
    pub seed: u64,
    /// Gaussian depth noise σ = sigma_base_m + sigma_quadratic · (z − 0.4 m)².
    pub sigma_base_m: f64,
    pub sigma_quadratic: f64,
    /// Beyond this depth returns start to drop out, reaching none at the max range.
    pub far_dropout_start_m: f64,
    /// Surfaces seen at a grazing angle steeper than this (from the normal) give no return.
    pub grazing_max_deg: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            sigma_base_m: 0.0012,
            sigma_quadratic: 0.0019,
            far_dropout_start_m: 6.0,
            grazing_max_deg: 80.0,
        }
    }
}

#[allow(clippy::too_many_arguments)]
pub(super) fn apply_noise(
    z: f32,
    surface: Surface,
    d: [f32; 2],
    dxy: f32,
    v: f32,
    max_s: f32,
    cfg: &NoiseConfig,
    rng: &mut Rng,
) -> f32 {
    if z <= 0.0 {
        return 0.0;
    }
    // Angle between the ray and the surface normal decides grazing holes.
    let norm = (dxy * dxy + v * v).sqrt();
    let cos_incidence = match surface {
        Surface::Side { axis, .. } => d[axis as usize].abs() / norm,
        _ => v.abs() / norm,
    };
    if cos_incidence < (cfg.grazing_max_deg.to_radians().cos() as f32) {
        return 0.0;
    }
    let start = cfg.far_dropout_start_m as f32;
    if z > start {
        let p = ((z - start) / (max_s - start).max(1e-3)).clamp(0.0, 1.0);
        if rng.chance(p as f64) {
            return 0.0;
        }
    }
    let sigma = cfg.sigma_base_m as f32 + cfg.sigma_quadratic as f32 * (z - 0.4).powi(2);
    (z + sigma * rng.normal() as f32).max(0.001)
}
