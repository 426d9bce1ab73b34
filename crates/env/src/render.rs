//! Exact renderer for scenes made of vertical prisms.
//!
//! Every solid (wall, furniture) is a vertical prism over an axis-aligned rectangle with a
//! flat top and bottom, and the camera never tilts. So one horizontal ray per image column,
//! walked through a uniform grid of the floor plan, finds every prism the column can see;
//! each pixel of the column then only tests the rows' heights against those few intervals,
//! the floor and the ceiling. The result is exact for the geometry and costs a few
//! nanoseconds per pixel. Depth is the pinhole z-depth (distance along the optical axis),
//! as a Kinect or AVD depth image stores it.

use serde::{Deserialize, Serialize};

use crate::error::{EnvError, Result};
use crate::rng::{Rng, mix_seed};
use crate::scene::{CLASS_CEILING, CLASS_FLOOR, CLASS_NONE, Camera, Resolution, SceneMeta};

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

#[derive(Debug, Clone, Copy)]
struct RoomPaint {
    min: [f32; 2],
    max: [f32; 2],
    wall: [f32; 3],
    floor: [f32; 3],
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

/// One prism a column's ray passes through, as depth interval.
#[derive(Debug, Clone, Copy)]
struct Span {
    s_in: f32,
    s_out: f32,
    prism: u32,
    axis: u8,
    sign: i8,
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

        let mut lo = [f32::INFINITY; 2];
        let mut hi = [f32::NEG_INFINITY; 2];
        for p in &prisms {
            for a in 0..2 {
                lo[a] = lo[a].min(p.min[a]);
                hi[a] = hi[a].max(p.max[a]);
            }
        }
        for v in &meta.views {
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
        Ok(World {
            prisms,
            rooms,
            camera: meta.camera,
            ceiling: ceiling as f32,
            grid_origin,
            cell,
            grid_size,
            cells,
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

    /// Collects, sorted by entry depth, every prism the column ray (origin `o`, horizontal
    /// direction `d` scaled so that the parameter is z-depth) enters before it is fully
    /// occluded or leaves the range.
    fn column_spans(&self, o: [f32; 2], d: [f32; 2], max_s: f32, scratch: &mut RenderScratch) {
        scratch.spans.clear();
        scratch.counter = scratch.counter.wrapping_add(1);
        if scratch.counter == 0 {
            scratch.stamp.iter_mut().for_each(|s| *s = 0);
            scratch.counter = 1;
        }
        let stamp_id = scratch.counter;
        let cell = self.cell;
        let gx = (o[0] - self.grid_origin[0]) / cell;
        let gy = (o[1] - self.grid_origin[1]) / cell;
        let mut ix = gx.floor() as i64;
        let mut iy = gy.floor() as i64;
        let step_x: i64 = if d[0] >= 0.0 { 1 } else { -1 };
        let step_y: i64 = if d[1] >= 0.0 { 1 } else { -1 };
        let inv = |x: f32| {
            if x.abs() > 1e-12 {
                1.0 / x.abs()
            } else {
                f32::INFINITY
            }
        };
        let t_delta_x = cell * inv(d[0]);
        let t_delta_y = cell * inv(d[1]);
        let frac_x = if step_x > 0 {
            ix as f32 + 1.0 - gx
        } else {
            gx - ix as f32
        };
        let frac_y = if step_y > 0 {
            iy as f32 + 1.0 - gy
        } else {
            gy - iy as f32
        };
        let mut t_max_x = frac_x * t_delta_x;
        let mut t_max_y = frac_y * t_delta_y;
        let mut t_cell_entry = 0.0f32;
        let mut occluded_at = f32::INFINITY;
        loop {
            if ix < 0
                || iy < 0
                || ix as usize >= self.grid_size[0]
                || iy as usize >= self.grid_size[1]
            {
                break;
            }
            if t_cell_entry > occluded_at || t_cell_entry > max_s {
                break;
            }
            for &pi in &self.cells[iy as usize * self.grid_size[0] + ix as usize] {
                let slot = &mut scratch.stamp[pi as usize];
                if *slot == stamp_id {
                    continue;
                }
                *slot = stamp_id;
                let p = &self.prisms[pi as usize];
                if let Some(span) = slab(o, d, p, pi) {
                    if p.occludes_column {
                        occluded_at = occluded_at.min(span.s_in);
                    }
                    scratch.spans.push(span);
                }
            }
            if t_max_x < t_max_y {
                t_cell_entry = t_max_x;
                t_max_x += t_delta_x;
                ix += step_x;
            } else {
                t_cell_entry = t_max_y;
                t_max_y += t_delta_y;
                iy += step_y;
            }
        }
        scratch.spans.retain(|s| s.s_in <= occluded_at);
        scratch
            .spans
            .sort_unstable_by(|a, b| a.s_in.total_cmp(&b.s_in));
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

        // Per row: the ray's slope, and the floor or ceiling depth (z-depth does not depend
        // on the column).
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
        scratch.best.resize(h, 0.0);
        scratch.surface.resize(h, Surface::Nothing);
        let last_row = (h - 1) as f32;
        for c in 0..w {
            let u = ((c as f32 + 0.5) - w as f32 / 2.0) / fx;
            let d = [forward[0] + u * right[0], forward[1] + u * right[1]];
            self.column_spans(o, d, max_s, scratch);
            let dxy = (d[0] * d[0] + d[1] * d[1]).sqrt();
            // Every span touches a contiguous band of rows (its front face, its top seen
            // from above, its bottom seen from below); only those rows are tested, each with
            // the exact per-pixel predicate, and the nearest surface wins.
            let RenderScratch {
                spans,
                best,
                surface: surf,
                ..
            } = &mut *scratch;
            best.copy_from_slice(&base_s);
            surf.copy_from_slice(&base_surface);
            // Truncating casts instead of floor/ceil (library calls without SSE4.1); the
            // margin of two rows covers the rounding and the exact test decides.
            let rows = |v_lo: f32, v_hi: f32| {
                let a = (h as f32 / 2.0 - 0.5 - v_hi * fy) - 2.0;
                let b = (h as f32 / 2.0 - 0.5 - v_lo * fy) + 2.0;
                a.clamp(0.0, last_row) as usize..=b.clamp(0.0, last_row) as usize
            };
            for span in spans.iter() {
                let p = &self.prisms[span.prism as usize];
                let s_in = span.s_in;
                for r in rows((p.bottom - cam_h) / s_in, (p.top - cam_h) / s_in) {
                    let z = cam_h + s_in * row_v[r];
                    if z >= p.bottom && z <= p.top && s_in < best[r] {
                        best[r] = s_in;
                        surf[r] = Surface::Side {
                            prism: span.prism,
                            axis: span.axis,
                            sign: span.sign,
                        };
                    }
                }
                if p.top < cam_h {
                    let k = p.top - cam_h;
                    for r in rows(k / s_in, k / span.s_out) {
                        let v = row_v[r];
                        let s = k / v;
                        if v < 0.0 && s >= s_in && s <= span.s_out && s < best[r] {
                            best[r] = s;
                            surf[r] = Surface::Top { prism: span.prism };
                        }
                    }
                }
                if p.bottom > cam_h {
                    let k = p.bottom - cam_h;
                    for r in rows(k / span.s_out, k / s_in) {
                        let v = row_v[r];
                        let s = k / v;
                        if v > 0.0 && s >= s_in && s <= span.s_out && s < best[r] {
                            best[r] = s;
                            surf[r] = Surface::Bottom { prism: span.prism };
                        }
                    }
                }
            }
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
                    z = apply_noise(z, surface, d, dxy, v, max_s, cfg, rng);
                }
                // Saturating cast; z ≥ 0, so adding a half rounds to the nearest millimetre.
                depth[idx] = (z * 1000.0 + 0.5) as u16;
                if !want_labels {
                    continue;
                }
                let (cls, inst) = match surface {
                    Surface::Nothing => (CLASS_NONE, 0),
                    Surface::Floor => (CLASS_FLOOR, 0),
                    Surface::Ceiling => (CLASS_CEILING, 0),
                    Surface::Side { prism, .. }
                    | Surface::Top { prism }
                    | Surface::Bottom { prism } => {
                        let p = &self.prisms[prism as usize];
                        (p.class, p.instance)
                    }
                };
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

    fn room_at(&self, p: [f32; 2]) -> Option<&RoomPaint> {
        self.rooms
            .iter()
            .find(|r| p[0] >= r.min[0] && p[0] <= r.max[0] && p[1] >= r.min[1] && p[1] <= r.max[1])
    }

    /// Flat colours with a fixed light, a floor checker and a little distance fall-off: cheap,
    /// and enough to tell rooms, objects and faces apart.
    fn shade(
        &self,
        surface: Surface,
        hit: [f32; 2],
        near_side: [f32; 2],
        z: f32,
        s: f32,
    ) -> [u8; 3] {
        let (base, light) = match surface {
            Surface::Nothing => return [0, 0, 0],
            Surface::Ceiling => ([235.0, 235.0, 228.0], 0.95),
            Surface::Floor => {
                let floor = self
                    .room_at(hit)
                    .map(|r| r.floor)
                    .unwrap_or([150.0, 140.0, 130.0]);
                let checker = ((hit[0] * 2.0).floor() as i64 + (hit[1] * 2.0).floor() as i64) & 1;
                (floor, if checker == 0 { 0.92 } else { 0.84 })
            }
            Surface::Side { prism, axis, sign } => {
                let p = &self.prisms[prism as usize];
                let base = if p.is_wall {
                    let wall = self.room_at(near_side).map(|r| r.wall).unwrap_or(p.color);
                    // A darker skirting board along the floor.
                    if z < 0.1 { scale(wall, 0.6) } else { wall }
                } else {
                    p.color
                };
                let light = match (axis, sign > 0) {
                    (0, true) => 0.95,
                    (0, false) => 0.7,
                    (_, true) => 0.85,
                    (_, false) => 0.6,
                };
                (base, light)
            }
            Surface::Top { prism } => (self.prisms[prism as usize].color, 1.05),
            Surface::Bottom { prism } => (self.prisms[prism as usize].color, 0.45),
        };
        let fall_off = (1.0 - 0.035 * s).max(0.6);
        scale(base, light * fall_off).map(|c| c as u8)
    }
}

fn scale(c: [f32; 3], k: f32) -> [f32; 3] {
    c.map(|x| (x * k).clamp(0.0, 255.0))
}

/// Ray–rectangle slab test in the floor plane; the parameter is z-depth.
#[inline]
fn slab(o: [f32; 2], d: [f32; 2], p: &Prism, index: u32) -> Option<Span> {
    let mut s_in = f32::NEG_INFINITY;
    let mut s_out = f32::INFINITY;
    let mut axis = 0u8;
    let mut sign = 0i8;
    for a in 0..2 {
        if d[a].abs() < 1e-12 {
            if o[a] < p.min[a] || o[a] > p.max[a] {
                return None;
            }
            continue;
        }
        let inv = 1.0 / d[a];
        let (t0, t1) = ((p.min[a] - o[a]) * inv, (p.max[a] - o[a]) * inv);
        let (near, far, near_sign) = if t0 < t1 { (t0, t1, -1) } else { (t1, t0, 1) };
        if near > s_in {
            s_in = near;
            axis = a as u8;
            sign = near_sign;
        }
        s_out = s_out.min(far);
    }
    if s_in > s_out || s_out <= 0.0 {
        return None;
    }
    Some(Span {
        // Never exactly 0: row bands divide by it.
        s_in: s_in.max(1e-4),
        s_out,
        prism: index,
        axis,
        sign,
    })
}

#[allow(clippy::too_many_arguments)]
fn apply_noise(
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
