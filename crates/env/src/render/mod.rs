//! Exact renderer for scenes made of vertical prisms.
//!
//! Every solid (wall, furniture) is a vertical prism over an axis-aligned rectangle with a
//! flat top and bottom, and the camera never tilts. So one horizontal ray per image column,
//! walked through a uniform grid of the floor plan, finds every prism the column can see;
//! each pixel of the column then only tests the rows' heights against those few intervals,
//! the floor and the ceiling. The result is exact for the geometry and costs a few
//! nanoseconds per pixel. Depth is the pinhole z-depth (distance along the optical axis),
//! as a Kinect or AVD depth image stores it.
//!
//! This file holds the world and the per-pixel output; `column` finds what one column
//! sees, `shading` colours it, `noise` is the sensor model.

mod column;
mod noise;
mod shading;

use column::Span;
pub use noise::NoiseConfig;
use shading::RoomPaint;

use crate::error::{EnvError, Result};
use crate::rng::{Rng, mix_seed};
use crate::scene::{CLASS_CEILING, CLASS_FLOOR, CLASS_NONE, Camera, Resolution, SceneMeta, View};

/// A solid as the renderer sees it.
#[derive(Debug, Clone, Copy)]
struct Prism {
    min: [f32; 2],
    max: [f32; 2],
    bottom: f32,
    top: f32,
    class: u8,
    /// Object id + 1 (0 is reserved for "no object").
    instance: u32,
    color: [f32; 3],
    /// Floor-to-ceiling: it hides everything behind it at every row.
    occludes_column: bool,
    is_wall: bool,
}

/// The geometry of a scene, prepared for rendering.
#[derive(Debug, Clone)]
pub struct World {
    prisms: Vec<Prism>,
    rooms: Vec<RoomPaint>,
    camera: Camera,
    ceiling: f32,
    grid_origin: [f32; 2],
    cell: f32,
    grid_size: [usize; 2],
    /// Prism indices per grid cell, row-major over `grid_size`.
    cells: Vec<Vec<u32>>,
}

/// Output buffers for one view; `rgb`, `class` and `instance` are skipped when `None`.
pub struct Frame<'a> {
    pub depth: &'a mut [u16],
    pub rgb: Option<&'a mut [u8]>,
    pub class: Option<&'a mut [u8]>,
    pub instance: Option<&'a mut [u32]>,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
enum Surface {
    #[default]
    Nothing,
    Floor,
    Ceiling,
    /// Side face of a prism; `axis` 0 = face normal along x, 1 = along y; `sign` of the normal.
    Side {
        prism: u32,
        axis: u8,
        sign: i8,
    },
    Top {
        prism: u32,
    },
    Bottom {
        prism: u32,
    },
}

/// Per-thread scratch space, reused across views.
#[derive(Debug, Default)]
pub struct RenderScratch {
    stamp: Vec<u32>,
    counter: u32,
    spans: Vec<Span>,
    /// Per row of the current column: nearest depth so far and what it hit.
    best: Vec<f32>,
    surface: Vec<Surface>,
}

const WALL_CLASS_NAME: &str = "wall";

impl World {
    /// Builds the renderer's view of a scene from its metadata. Scenes without geometry
    /// (imported AVD scenes) cannot be rendered.
    pub fn from_meta(meta: &SceneMeta) -> Result<World> {
        let ceiling = meta.ceiling_m.ok_or_else(|| {
            EnvError::config(
                "scene",
                format!(
                    "{} has no geometry to render (ceiling_m is null)",
                    meta.name
                ),
            )
        })?;
        let prisms = prisms_of(meta, ceiling)?;
        let rooms = meta
            .rooms
            .iter()
            .map(|r| RoomPaint {
                min: [r.min[0] as f32, r.min[1] as f32],
                max: [r.max[0] as f32, r.max[1] as f32],
                wall: r.wall_color.map(|c| c as f32),
                floor: r.floor_color.map(|c| c as f32),
            })
            .collect::<Vec<_>>();

        let grid = PrismGrid::over(&prisms, &meta.views);
        Ok(World {
            prisms,
            rooms,
            camera: meta.camera,
            ceiling: ceiling as f32,
            grid_origin: grid.origin,
            cell: grid.cell,
            grid_size: grid.size,
            cells: grid.cells,
        })
    }

    pub fn scratch(&self) -> RenderScratch {
        RenderScratch {
            stamp: vec![0; self.prisms.len()],
            counter: 0,
            spans: Vec::with_capacity(16),
            best: Vec::new(),
            surface: Vec::new(),
        }
    }

    /// Renders one view at `position` looking along `yaw_deg` (counter-clockwise from +x).
    /// `noise_key` selects the noise stream (the view id) when `noise` is on.
    pub fn render(
        &self,
        resolution: Resolution,
        position: [f64; 2],
        yaw_deg: f64,
        noise: Option<(&NoiseConfig, u64)>,
        scratch: &mut RenderScratch,
        frame: Frame<'_>,
    ) {
        let w = resolution.width as usize;
        let h = resolution.height as usize;
        let Frame {
            depth,
            mut rgb,
            mut class,
            mut instance,
        } = frame;
        let cam_h = self.camera.height_m as f32;
        let max_s = self.camera.max_depth_m as f32;
        let fx = (w as f32 / 2.0) / (self.camera.hfov_deg.to_radians() as f32 / 2.0).tan();
        let fy = (h as f32 / 2.0) / (self.camera.vfov_deg.to_radians() as f32 / 2.0).tan();
        let yaw = yaw_deg.to_radians();
        let forward = [yaw.cos() as f32, yaw.sin() as f32];
        let right = [forward[1], -forward[0]];
        let o = [position[0] as f32, position[1] as f32];
        let mut rng = noise.map(|(cfg, key)| (cfg, Rng::new(mix_seed(&[cfg.seed, key]))));
        let want_color = rgb.is_some();
        let want_labels = want_color || class.is_some() || instance.is_some();

        let (row_v, base_s, base_surface) = self.row_rays(h, fy, cam_h);
        scratch.best.resize(h, 0.0);
        scratch.surface.resize(h, Surface::Nothing);
        for c in 0..w {
            let u = ((c as f32 + 0.5) - w as f32 / 2.0) / fx;
            let d = [forward[0] + u * right[0], forward[1] + u * right[1]];
            self.column_spans(o, d, max_s, scratch);
            let dxy = (d[0] * d[0] + d[1] * d[1]).sqrt();
            self.nearest_in_column(&row_v, fy, &base_s, &base_surface, scratch);
            for (r, &v) in row_v.iter().enumerate() {
                let best = scratch.best[r];
                let mut surface = scratch.surface[r];
                if best > max_s {
                    surface = Surface::Nothing;
                }
                let idx = r * w + c;
                let mut z = if surface == Surface::Nothing {
                    0.0
                } else {
                    best
                };
                if let Some((cfg, rng)) = rng.as_mut() {
                    z = noise::apply_noise(z, surface, d, dxy, v, max_s, cfg, rng);
                }
                // Saturating cast; z ≥ 0, so adding a half rounds to the nearest millimetre.
                depth[idx] = (z * 1000.0 + 0.5) as u16;
                if !want_labels {
                    continue;
                }
                let (cls, inst) = self.labels(surface);
                if let Some(cm) = class.as_deref_mut() {
                    cm[idx] = cls;
                }
                if let Some(im) = instance.as_deref_mut() {
                    im[idx] = inst;
                }
                if want_color {
                    let hit = [o[0] + best * d[0], o[1] + best * d[1]];
                    let color = self.shade(
                        surface,
                        hit,
                        [o[0] + (best - 0.02) * d[0], o[1] + (best - 0.02) * d[1]],
                        cam_h + best * v,
                        best,
                    );
                    if let Some(out) = rgb.as_deref_mut() {
                        out[idx * 3..idx * 3 + 3].copy_from_slice(&color);
                    }
                }
            }
        }
    }

    /// Per row: the ray's slope, and the depth and surface where it meets the floor or the
    /// ceiling (z-depth does not depend on the column).
    fn row_rays(&self, h: usize, fy: f32, cam_h: f32) -> (Vec<f32>, Vec<f32>, Vec<Surface>) {
        let row_v: Vec<f32> = (0..h)
            .map(|r| (h as f32 / 2.0 - (r as f32 + 0.5)) / fy)
            .collect();
        let (base_s, base_surface): (Vec<f32>, Vec<Surface>) = row_v
            .iter()
            .map(|&v| {
                if v < 0.0 {
                    (-cam_h / v, Surface::Floor)
                } else if v > 0.0 {
                    ((self.ceiling - cam_h) / v, Surface::Ceiling)
                } else {
                    (f32::INFINITY, Surface::Nothing)
                }
            })
            .unzip();
        (row_v, base_s, base_surface)
    }

    /// The class and instance labels of what a pixel shows.
    fn labels(&self, surface: Surface) -> (u8, u32) {
        match surface {
            Surface::Nothing => (CLASS_NONE, 0),
            Surface::Floor => (CLASS_FLOOR, 0),
            Surface::Ceiling => (CLASS_CEILING, 0),
            Surface::Side { prism, .. } | Surface::Top { prism } | Surface::Bottom { prism } => {
                let p = &self.prisms[prism as usize];
                (p.class, p.instance)
            }
        }
    }
}

/// The scene's objects as prisms, with their class index; `full` ones (floor to ceiling)
/// hide everything behind them in a column.
fn prisms_of(meta: &SceneMeta, ceiling: f64) -> Result<Vec<Prism>> {
    let mut prisms = Vec::with_capacity(meta.objects.len());
    for obj in &meta.objects {
        let class = meta
            .classes
            .iter()
            .position(|c| *c == obj.class)
            .ok_or_else(|| {
                EnvError::config(
                    "scene",
                    format!("object {} has unknown class {}", obj.id, obj.class),
                )
            })?;
        let full = obj.bottom_m <= 0.0 && obj.top_m >= ceiling;
        prisms.push(Prism {
            min: [obj.min[0] as f32, obj.min[1] as f32],
            max: [obj.max[0] as f32, obj.max[1] as f32],
            bottom: obj.bottom_m as f32,
            top: obj.top_m as f32,
            class: class as u8,
            instance: obj.id + 1,
            color: obj.color.map(|c| c as f32),
            occludes_column: full,
            is_wall: obj.class == WALL_CLASS_NAME,
        });
    }
    Ok(prisms)
}

/// A uniform grid over the scene's extent (its prisms and views), each cell listing the
/// prisms that overlap it, so that a ray visits only the prisms of the cells it crosses.
struct PrismGrid {
    origin: [f32; 2],
    cell: f32,
    size: [usize; 2],
    cells: Vec<Vec<u32>>,
}

impl PrismGrid {
    fn over(prisms: &[Prism], views: &[View]) -> Self {
        let mut lo = [f32::INFINITY; 2];
        let mut hi = [f32::NEG_INFINITY; 2];
        for p in prisms {
            for a in 0..2 {
                lo[a] = lo[a].min(p.min[a]);
                hi[a] = hi[a].max(p.max[a]);
            }
        }
        for v in views {
            for a in 0..2 {
                lo[a] = lo[a].min(v.position[a] as f32);
                hi[a] = hi[a].max(v.position[a] as f32);
            }
        }
        if !lo[0].is_finite() {
            lo = [0.0; 2];
            hi = [1.0; 2];
        }
        let cell = 0.5f32;
        let grid_origin = [lo[0] - cell, lo[1] - cell];
        let grid_size = [
            (((hi[0] - grid_origin[0]) / cell).ceil() as usize + 2).max(1),
            (((hi[1] - grid_origin[1]) / cell).ceil() as usize + 2).max(1),
        ];
        let mut cells = vec![Vec::new(); grid_size[0] * grid_size[1]];
        for (i, p) in prisms.iter().enumerate() {
            let cx0 = ((p.min[0] - grid_origin[0]) / cell).floor().max(0.0) as usize;
            let cy0 = ((p.min[1] - grid_origin[1]) / cell).floor().max(0.0) as usize;
            let cx1 = (((p.max[0] - grid_origin[0]) / cell).floor() as usize).min(grid_size[0] - 1);
            let cy1 = (((p.max[1] - grid_origin[1]) / cell).floor() as usize).min(grid_size[1] - 1);
            for cy in cy0..=cy1 {
                for cx in cx0..=cx1 {
                    cells[cy * grid_size[0] + cx].push(i as u32);
                }
            }
        }
        Self {
            origin: grid_origin,
            cell,
            size: grid_size,
            cells,
        }
    }
}
